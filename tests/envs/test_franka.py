"""The study's Franka FR3: its URDF, its scene, and recorded demonstrations in and learned behaviour out."""

import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.demonstrators import SimulatedHuman
from asqrl.envs import get_environment
from asqrl.envs.arm.scene import package_asset
from asqrl.robots import Chain
from asqrl.rollout import read_trajectory

pybullet_data = pytest.importorskip("pybullet_data")
pytest.importorskip("rosbags")
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from test_recordings import write_bag  # noqa: E402

ROOT = Path(__file__).parents[2]
GUIDE = (ROOT / "docs" / "recordings.md").read_text()  # the guide to your own robot and recordings
README = (ROOT / "README.md").read_text()  # shows the same lines as its example of that job
PAIRS = "300"


def test_the_fr3_urdf_is_franka_dh_table_and_matches_pybullets_panda():
    fr3 = Chain.from_urdf(package_asset("franka", "fr3.urdf"), tip="fr3_hand")
    panda = Chain.from_urdf(f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf", tip="panda_hand")
    q = np.random.default_rng(0).uniform(-2.5, 2.5, size=(500, 7))
    (a, ra), (b, rb) = fr3.forward_kinematics(q), panda.forward_kinematics(q)
    assert np.abs(a - b).max() < 1e-6 and np.abs(ra - rb).max() < 1e-6  # same DH table; Panda's URDF rounds π/2
    # FR3 limits and velocities from Franka's documentation ("Limits for Franka Research 3")
    assert fr3.lower.tolist() == [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]
    assert fr3.upper.tolist() == [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]
    assert fr3.velocity.tolist() == [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]


@pytest.fixture(scope="module")
def franka():
    env = get_environment("franka", pairs=int(PAIRS))
    return env, env.make_pool()


def test_the_scene_has_the_studys_targets_and_features(franka):
    env, pool = franka
    assert env.names == ("laptop", "table", "human", "coffee")
    assert sorted(set(pool.info["target"])) == list("ABCDEFGH")
    assert len(pool) == int(PAIRS) * 10 and np.bincount(pool.split).tolist() == [1800, 600, 600]
    ends = env.arm.chain.forward_kinematics(pool.info["q"][:, -1])[0][:, -1]
    goals = np.array([env.arm.scene.endpoints.targets[t] for t in pool.info["target"]])
    assert np.all(np.linalg.norm(ends - goals, axis=1) < 0.03 + 0.011)  # within the jitter and the IK tolerance


def timed(q, seconds=2.0, rate=100.0, start=100.0):
    """A recording of the waypoints at ``rate`` Hz (linear in between): the waypoints are samples of it."""
    t = np.linspace(0, seconds, len(q))
    fine = np.arange(0, round(seconds * rate) + 1) / rate
    return start + fine, np.column_stack([np.interp(fine, t, q[:, j]) for j in range(q.shape[1])])


def recordings(folder, env, pool):
    """Initial demonstrations neglecting the laptop (three bags) and targeted ones in one MCAP recording."""
    human = SimulatedHuman(pool, env.theta_star, neglected=("laptop",), beta=80.0)
    rng = np.random.default_rng(0)
    initial = human.demonstrate(10, rng=rng)
    extra = human.demonstrate(3, ("laptop",), rng=rng, exclude_rows=initial)
    folder.mkdir()
    for i, row in enumerate(initial):
        storage = StoragePlugin.SQLITE3 if i % 2 else StoragePlugin.MCAP
        t, q = timed(pool.info["q"][row])
        write_bag(folder / f"demo{i + 1}", t, q, storage=storage)
    pieces = [timed(pool.info["q"][row], start=100.0 + 5 * k) for k, row in enumerate(extra)]
    t = np.concatenate([p[0] for p in pieces])
    q = np.concatenate([p[1] for p in pieces])
    rest_t = np.concatenate([np.arange(p[0][-1] + 0.01, p[0][-1] + 3.0, 0.01) for p in pieces[:-1]])
    rest_q = np.concatenate([np.repeat(p[1][-1:], len(np.arange(p[0][-1] + 0.01, p[0][-1] + 3.0, 0.01)), axis=0)
                             for p in pieces[:-1]])
    order = np.argsort(np.concatenate([t, rest_t]), kind="stable")
    write_bag(folder / "targeted", np.concatenate([t, rest_t])[order], np.concatenate([q, rest_q])[order],
              storage=StoragePlugin.MCAP)
    return initial, extra


def test_the_documented_example_runs_from_bags_to_a_rollout(franka, tmp_path, monkeypatch, capsys):
    env, pool = franka
    monkeypatch.chdir(tmp_path)
    initial, extra = recordings(tmp_path / "recordings", env, pool)
    pattern = r"```\n(asq demos import --env franka .*?)```"
    block = re.search(pattern, GUIDE, re.S).group(1)
    assert re.search(pattern, README, re.S).group(1) == block  # the README's copy is the lines this test runs
    commands = [line for line in block.splitlines() if line.startswith("asq ")]
    assert [c.split()[1] for c in commands] == ["demos", "detect", "demos", "learn", "rollout"]
    outputs = {}
    for line in commands:
        argv = shlex.split(line)[1:]
        argv += ["--pairs", PAIRS]
        code = main(argv)
        out, err = capsys.readouterr()
        assert code == 0, f"{line}: {err}"
        outputs[argv[0] if argv[0] != "demos" else argv[-1]] = out
    demos = np.load("demos.npz")
    assert demos["q"].shape == (10, 21, 7)
    assert np.allclose(demos["features"], pool.raw[initial], atol=1e-9)  # the waypoints came back exactly
    targeted = np.load("extra.npz")
    # cut at the pauses: each piece's ends are found within the rest tolerance, so its features are close, not exact
    assert len(targeted["q"]) == 3 and np.allclose(targeted["features"], pool.raw[extra], rtol=0.02)
    starts = [*targeted["raw_start"], len(targeted["raw_t"])]
    durations = [targeted["raw_t"][b - 1] - targeted["raw_t"][a] for a, b in zip(starts, starts[1:])]
    assert np.allclose(durations, 2.0, atol=0.15)
    assert "Underspecified: laptop" in outputs["detect"]
    theta = json.loads(Path("theta.json").read_text())
    assert theta["asked"] == ["laptop"] and theta["targeted_demonstrations"] == 3
    t, q, names = read_trajectory("rollout.mcap")
    assert names == env.arm.chain.joint_names and q.shape[1] == 7
    chain = env.arm.chain
    assert np.all(np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None] <= 0.5 * chain.velocity + 1e-6)  # ns stamps
    assert chain.within_limits(q).all()
    end = chain.forward_kinematics(q[-1:])[0][0, -1]
    assert np.linalg.norm(end - env.arm.scene.endpoints.targets["C"]) < 0.045


@pytest.mark.parametrize("suffix", [".csv", ".json", ".mcap"])
def test_rollouts_read_back_in_every_format(franka, tmp_path, capsys, suffix):
    env, _ = franka
    theta = {"env": "franka", "features": list(env.names), "theta": [1.0, 1.0, 1.0, 1.0]}
    (tmp_path / "theta.json").write_text(json.dumps(theta))
    out = tmp_path / f"r{suffix}"
    assert main(["rollout", "--env", "franka", "--pairs", PAIRS, "--theta", str(tmp_path / "theta.json"),
                 "--target", "A", "--out", str(out)]) == 0
    t, q, names = read_trajectory(out)
    assert len(t) == 21 and t[0] == 0 and np.all(np.diff(t) > 0)
    speed = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
    assert np.all(speed <= 0.5 * env.arm.chain.velocity + 1e-6)  # times are kept to the nanosecond
    assert env.arm.chain.within_limits(q).all()


def test_bad_inputs_name_the_problem_and_write_nothing(franka, tmp_path, capsys):
    env, pool = franka
    t, q = timed(pool.info["q"][0])
    q_bad = q.copy()
    q_bad[50, 3] = 0.2  # joint 4 of the FR3 must stay below −0.1518
    write_bag(tmp_path / "good", t, q)
    write_bag(tmp_path / "bad", t, q_bad)
    code = main(["demos", "import", "--env", "franka", str(tmp_path / "good"), str(tmp_path / "bad"),
                 "--out", str(tmp_path / "demos.npz")])
    err = capsys.readouterr().err
    assert code == 2 and "joint fr3_joint4 is at 0.2000 at 0.500 s, outside its limits" in err
    assert err.count("\n") == 1 and not (tmp_path / "demos.npz").exists()
    write_bag(tmp_path / "other", t, q, topic="/franka/joint_states")
    code = main(["demos", "import", "--env", "franka", str(tmp_path / "other"), "--out", str(tmp_path / "d.npz")])
    assert code == 2 and "its topics: /franka/joint_states" in capsys.readouterr().err
    code = main(["demos", "import", "--env", "grid", str(tmp_path / "good"), "--out", str(tmp_path / "d.npz")])
    assert code == 2 and "not an arm environment" in capsys.readouterr().err
    (tmp_path / "theta.json").write_text(json.dumps({"features": ["a"], "theta": [1]}))
    code = main(["rollout", "--env", "franka", "--pairs", PAIRS, "--theta", str(tmp_path / "theta.json"),
                 "--target", "A", "--out", str(tmp_path / "r.csv")])
    assert code == 2 and "was learned over the features a, not franka's (laptop, table, human, coffee)" in \
        capsys.readouterr().err
    (tmp_path / "theta.json").write_text(json.dumps({"features": list(env.names), "theta": [1, 1, 1, 1]}))
    code = main(["rollout", "--env", "franka", "--pairs", PAIRS, "--theta", str(tmp_path / "theta.json"),
                 "--target", "Z", "--out", str(tmp_path / "r.csv")])
    assert code == 2 and "unknown target 'Z'; franka's targets: A, B, C, D, E, F, G, H" in capsys.readouterr().err
    assert not (tmp_path / "r.csv").exists()


def test_files_made_for_another_scene_or_malformed_are_refused(franka, tmp_path, capsys):
    """Jaco and Franka share feature names: a demos.npz or theta.json says which scene it belongs to."""
    env, pool = franka
    jaco = get_environment("jaco", pairs=60)
    jaco_pool = jaco.make_pool()
    t, q = timed(jaco_pool.info["q"][0])
    np.savez(tmp_path / "jaco_rec.npz", t=t, q=q)
    assert main(["demos", "import", "--env", "jaco", "--pairs", "60", str(tmp_path / "jaco_rec.npz"),
                 str(tmp_path / "jaco_rec.npz"), "--out", str(tmp_path / "jaco_demos.npz")]) == 0
    capsys.readouterr()
    code = main(["detect", "--env", "franka", "--pairs", PAIRS, "--demos", str(tmp_path / "jaco_demos.npz")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    # it names the scene the file was made in and the option that uses it, not the one that leads back here
    assert "was imported in the scene of --env jaco (scene key" in err and "not in franka's scene" in err
    assert "use it with --env jaco, or import the recordings again with --env franka" in err
    code = main(["detect", "--env", "franka", "--pool", "x.csv", "--demos", str(tmp_path / "jaco_demos.npz")])
    assert code == 2 and "not both" in capsys.readouterr().err
    (tmp_path / "theta.json").write_text(json.dumps({"features": list(env.names), "theta": "1, 1, 1, 1"}))
    code = main(["rollout", "--env", "franka", "--pairs", PAIRS, "--theta", str(tmp_path / "theta.json"),
                 "--target", "A", "--out", str(tmp_path / "r.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "theta must be 4 finite numbers" in err and err.count("\n") == 1
    (tmp_path / "theta.json").write_text(json.dumps({"features": list(env.names), "theta": [1, 1, 1, 1],
                                                     "scene_key": "another"}))
    code = main(["rollout", "--env", "franka", "--pairs", PAIRS, "--theta", str(tmp_path / "theta.json"),
                 "--target", "A", "--out", str(tmp_path / "r.csv")])
    assert code == 2 and "was learned in another scene or robot (scene key anothe" in capsys.readouterr().err


def test_a_rollout_ranks_in_the_units_the_reward_was_learned_in(franka, tmp_path, capsys):
    env, pool = franka
    rows = np.flatnonzero(np.asarray(pool.info["target"]) == "B")
    theta = np.array([1.0, 0.0, 0.0, 0.0])
    low, span = pool.low.copy(), pool.span.copy()
    low[0] -= 100.0  # another pool's normalisation: the ranking by laptop alone cannot change
    record = {"features": list(env.names), "theta": theta.tolist(), "normalisation": {"low": low.tolist(),
                                                                                       "span": span.tolist()}}
    (tmp_path / "theta.json").write_text(json.dumps(record))
    assert main(["rollout", "--env", "franka", "--pairs", PAIRS, "--theta", str(tmp_path / "theta.json"),
                 "--target", "B", "--out", str(tmp_path / "r.json")]) == 0
    best = rows[np.argmax(pool.raw[rows, 0])]
    assert f"pool trajectory {best} to target B" in capsys.readouterr().out
