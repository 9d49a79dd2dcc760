"""Your own arm, scene and recordings, from the command line alone (issue 20's findings, one test each).

The scene is the worked example's (a KUKA iiwa 14 on a plinth, ``examples/iiwa``),
copied into a folder of its own with its URDF beside it, and a small pool.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.envs import get_environment
from asqrl.envs.arm.scene import package_asset
from asqrl.study.protocol import default_protocol, load_protocol

ROOT = Path(__file__).parents[2]
EXAMPLE = ROOT / "examples" / "iiwa"
PAIRS = 60


def lab_scene(folder: Path, name: str = "scene.json", drop: tuple[str, ...] = (), **changes) -> Path:
    """The example's scene as JSON in ``folder``, its URDF beside it (a relative path); ``changes`` set keys
    (``table__top`` for table.top), ``drop`` removes top-level ones."""
    data = tomllib.loads((EXAMPLE / "scene.toml").read_text())
    for key in drop:
        del data[key]
    data["pool"]["pairs"] = PAIRS
    data["robot"]["urdf"] = "robot.urdf"
    for key, value in changes.items():
        *parents, last = key.split("__")
        target = data
        for part in parents:
            target = target[part]
        target[last] = value
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXAMPLE / "iiwa14.urdf", folder / "robot.urdf")
    path = folder / name
    path.write_text(json.dumps(data, indent=1))
    return path


def write_csv(path: Path, names, t, q) -> Path:
    lines = [",".join(["time", *names])] + [",".join([f"{a:.4f}", *(f"{v:.7f}" for v in row)]) for a, row in zip(t, q)]
    path.write_text("\n".join(lines) + "\n")
    return path


def recordings(folder: Path, env, rows, rate: float = 50.0, seconds: float = 2.0) -> list[str]:
    """CSV recordings of pool trajectories ``rows`` (linear between waypoints, so the waypoints come back)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, row in enumerate(rows):
        q = env.make_pool().info["q"][row]
        t = np.linspace(0, seconds, len(q))
        fine = np.arange(round(seconds * rate) + 1) / rate
        samples = np.column_stack([np.interp(fine, t, q[:, j]) for j in range(q.shape[1])])
        out.append(str(write_csv(folder / f"demo{i:02d}.csv", env.arm.chain.joint_names, fine, samples)))
    return out


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_an_unknown_option_names_the_subcommands_own_help(capsys):
    code, out, err = run(capsys, "demos", "import", "--env", "jaco", "--scene", "my_scene.json", "a.csv", "--out",
                         "d.npz")
    assert code == 2 and out == ""
    assert err == "asq: error: unrecognized arguments: --scene (see 'asq demos import --help')\n"
    code, _, err = run(capsys, "detect", "--demos", "d.csv", "--bogus")
    assert code == 2 and err.endswith("(see 'asq detect --help')\n")


def test_an_unknown_environment_says_a_scene_file_is_one(capsys):
    code, _, err = run(capsys, "demos", "import", "--env", "my_lab", "a.csv", "--out", "d.npz")
    assert code == 2 and "or a scene file (path/to/scene.json or .toml)" in err and err.count("\n") == 1
    code, _, err = run(capsys, "demos", "import", "--env", "missing/scene.json", "a.csv", "--out", "d.npz")
    assert code == 2 and "scene file 'missing/scene.json' does not exist" in err


@pytest.mark.slow
def test_every_command_takes_a_scene_file_as_its_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scene = lab_scene(tmp_path / "lab")
    env = get_environment(str(scene))
    assert env.name == "iiwa-lab" and env.task == "carry the cup across the table" and env.beta_ref == 80
    assert env.arm.scene.urdf == tmp_path / "lab" / "robot.urdf"  # relative to the scene file, not to here
    code, out, err = run(capsys, "pool", "--env", scene, "--out", "pool", "--quiet")
    assert code == 0, err
    assert f"from {PAIRS} start-goal pairs" in out  # the scene's own pool.pairs
    code, out, err = run(capsys, "render", "--env", scene, "--pool", "pool", "--top-down", "paths.png")
    assert code == 0 and Path("paths.png").stat().st_size > 0, err
    pool = env.make_pool()
    careful = np.argsort(-(pool.phi_all[:, 1:] @ np.ones(3)))[:100]  # low, far from the person, upright ...
    by_laptop = careful[np.argsort(pool.phi_all[careful, 0])]
    human = np.concatenate([by_laptop[:2], by_laptop[-2:]])  # ... and anywhere near the laptop or far from it
    files = recordings(tmp_path / "rec", env, human)
    code, out, err = run(capsys, "demos", "import", "--env", scene, *files, "--out", "demos.npz")
    assert code == 0 and err == "", err
    assert np.allclose(np.load("demos.npz")["features"], pool.raw[human], atol=1e-6)
    code, out, err = run(capsys, "detect", "--env", scene, "--demos", "demos.npz", "--json", "--detector",
                         "independent")
    assert code == 0, err
    result = json.loads(out)
    assert result["beta"] == 80.0 and result["env"] == str(scene)  # the environment's β_ref, recorded
    assert result["underspecified"] == ["laptop"]
    assert "Show me how best to carry the cup across the table" in result["explanation"]  # the scene's phrase
    code, out, _ = run(capsys, "detect", "--env", scene, "--demos", "demos.npz", "--json", "--beta", "50")
    assert code == 0 and json.loads(out)["beta"] == 50.0
    code, out, err = run(capsys, "learn", "--env", scene, "--demos", "demos.npz", "--beta-high", "5", "--beta-low",
                         "0", "--out", "theta.json")
    assert code == 0, err
    record = json.loads(Path("theta.json").read_text())
    assert record["made_with"] == str(scene) and record["scene_key"] == env.arm.scene_key()
    goal = env.arm.ends(pool.info["q"][:1])[0, 1]
    code, out, err = run(capsys, "rollout", "--env", scene, "--theta", "theta.json", "--goal",
                         ",".join(f"{v:.4f}" for v in goal), "--out", "rollout.csv")
    assert code == 0, err
    from asqrl.rollout import read_trajectory

    _, q, _ = read_trajectory("rollout.csv")
    assert np.linalg.norm(env.arm.ends(q[None])[0, 1] - goal) <= 0.05
    code, out, err = run(capsys, "demo", "--env", scene, "--initial", "4", "--extra", "2", "--json")
    assert code == 0 and json.loads(out)["env"] == "iiwa-lab", err
    code, out, err = run(capsys, "experiment", "--env", scene, "--seeds", "1", "--jobs", "1", "--quiet")
    assert code == 0 and Path("runs/scene/results.csv").is_file(), err


def test_rollout_to_a_point_says_how_close_the_nearest_comes(tmp_path, capsys):
    scene = lab_scene(tmp_path / "lab")
    env = get_environment(str(scene))
    (tmp_path / "theta.json").write_text(json.dumps({"features": list(env.names), "theta": [1, 1, 1, 1],
                                                     "scene_key": env.arm.scene_key()}))
    code, _, err = run(capsys, "rollout", "--env", scene, "--theta", tmp_path / "theta.json", "--goal", "2,2,2",
                       "--out", tmp_path / "r.csv")
    assert code == 2 and err.count("\n") == 1 and not (tmp_path / "r.csv").exists()
    nearest = float(re.search(r"the nearest ends ([\d.]+) m away", err).group(1))
    ends = env.arm.ends(env.make_pool().info["q"])[:, 1]
    assert nearest == pytest.approx(np.linalg.norm(ends - 2.0, axis=1).min(), abs=1e-3)
    code, _, err = run(capsys, "rollout", "--env", scene, "--theta", tmp_path / "theta.json", "--target", "A",
                       "--out", tmp_path / "r.csv")
    assert code == 2 and "goals are sampled, not named: give --goal x,y,z" in err
    code, _, err = run(capsys, "rollout", "--env", scene, "--theta", tmp_path / "theta.json", "--goal", "1,2",
                       "--out", tmp_path / "r.csv")
    assert code == 2 and "must be three numbers x,y,z" in err and "asq rollout --help" in err


def test_the_study_files_environment_may_be_a_scene_file_beside_it(tmp_path):
    folder = tmp_path / "study"
    folder.mkdir()
    shutil.copy(package_asset("franka", "fr3.urdf"), folder / "fr3.urdf")
    data = json.loads(package_asset("franka", "scene.json").read_text())
    data["robot"]["urdf"] = "fr3.urdf"
    (folder / "lab.json").write_text(json.dumps(data))
    text = default_protocol().replace('environment = "franka"', 'environment = "lab.json"')
    (folder / "study.toml").write_text(text)
    protocol = load_protocol(folder / "study.toml")
    assert protocol.environment == str(folder / "lab.json")
    env, franka = get_environment(protocol.environment), get_environment("franka")
    assert env.names == franka.names and env.arm.scene.endpoints.targets.keys() == set("ABCDEFGH")
    assert env.arm.chain.joint_names == franka.arm.chain.joint_names


def test_task_phrase_and_labels_come_from_the_scene_or_a_task_file_beside_it(tmp_path, capsys):
    scene = lab_scene(tmp_path / "a")
    task = get_environment(str(scene)).relevance_task()
    assert task.instruction.startswith("A 7-DoF KUKA iiwa") and task.labels == dict.fromkeys(task.names, 1)
    assert task.descriptions[0] == "distance to the laptop"
    code, out, err = run(capsys, "relevance", "--env", scene, "--source", "static")
    assert code == 0 and "Detection will analyse 4 of 4 features" in out, err
    plain = lab_scene(tmp_path / "b", drop=("instruction",))
    (tmp_path / "b" / "task.toml").write_text(
        'instruction = "An arm carries a cup."\n'
        + "".join(f'[features.{n}]\ndescription = "{n} words"\nlabel = {int(n != "person")}\n'
                  for n in ("laptop", "table", "person", "cup")))
    task = get_environment(str(plain)).relevance_task()
    assert task.instruction == "An arm carries a cup." and task.labels["person"] == 0
    bare = lab_scene(tmp_path / "c", drop=("instruction",), task="wipe the table")
    env = get_environment(str(bare))
    assert env.task == "wipe the table"
    code, _, err = run(capsys, "relevance", "--env", bare, "--source", "static")
    assert code == 2 and "has no task description" in err


def test_a_file_made_in_one_scene_is_refused_in_another_naming_the_scene_it_was_made_in(tmp_path, capsys):
    here = lab_scene(tmp_path / "here")
    there = lab_scene(tmp_path / "there", objects__laptop__position=[0.62, 0.3, -0.1])  # the laptop elsewhere
    env = get_environment(str(here))
    files = recordings(tmp_path / "rec", env, [0, 10, 20])
    assert run(capsys, "demos", "import", "--env", here, *files, "--out", tmp_path / "d.npz")[0] == 0
    code, _, err = run(capsys, "detect", "--env", there, "--demos", tmp_path / "d.npz")
    assert code == 2 and err.count("\n") == 1
    assert f"was imported in the scene of --env {here} (scene key" in err
    assert f"use it with --env {here}, or import the recordings again with --env {there}" in err


def test_readings_a_few_mrad_beyond_a_limit_are_clipped_with_one_warning(tmp_path, capsys):
    scene = lab_scene(tmp_path / "lab")
    env = get_environment(str(scene))
    chain = env.arm.chain
    t = np.linspace(0, 2, 101)
    q = np.tile(np.zeros(7), (101, 1))
    q[:, 1] = np.linspace(0.5, chain.upper[1], 101)  # up to joint 2's limit ...
    q[60, 1] = chain.upper[1] + 0.004  # ... and 4 mrad over it at 1.2 s
    over = write_csv(tmp_path / "over.csv", chain.joint_names, t, q)
    fine = write_csv(tmp_path / "fine.csv", chain.joint_names, t, np.minimum(q, chain.upper))
    code, out, err = run(capsys, "demos", "import", "--env", scene, fine, over, "--out", tmp_path / "d.npz")
    assert code == 0, err
    warnings = [line for line in err.splitlines() if "clipped" in line]
    assert len(warnings) == 1 and "clipped 1 recording(s)" in warnings[0]
    assert "joint iiwa_joint_2 by 0.0040 rad at 1.200 s in " in warnings[0] and "over.csv" in warnings[0]
    saved = np.load(tmp_path / "d.npz")
    assert saved["raw_q"][:, 1].max() <= chain.upper[1]
    code, _, err = run(capsys, "demos", "import", "--env", scene, over, "--out", tmp_path / "e.npz",
                       "--limit-tolerance", "0.001")
    assert code == 2 and "by 0.0040, more than --limit-tolerance 0.001" in err and not (tmp_path / "e.npz").exists()
    q[60, 1] = chain.upper[1] + 0.05
    far = write_csv(tmp_path / "far.csv", chain.joint_names, t, q)
    code, _, err = run(capsys, "demos", "import", "--env", scene, far, "--out", tmp_path / "e.npz")
    assert code == 2 and "joint iiwa_joint_2 is at" in err and "at 1.200 s, outside its limits" in err


def test_recordings_outside_what_the_pool_covers_are_flagged_in_one_line(tmp_path, capsys):
    """Recorded in a lab whose table is 15 cm lower and 20 cm further away, imported in the scene of the example."""
    here = lab_scene(tmp_path / "here")
    lower = lab_scene(tmp_path / "lower", table__top=-0.25, table__center=[0.8, 0.0],
                      endpoints__sample=[[0.75, 0.9], [-0.3, 0.3], [-0.22, -0.15]])
    files = recordings(tmp_path / "rec", get_environment(str(lower)), [0, 10, 20, 30])
    code, _, err = run(capsys, "demos", "import", "--env", here, *files, "--out", tmp_path / "d.npz")
    assert code == 0
    (line,) = [w for w in err.splitlines() if "outside what the pool covers" in w]
    assert line.startswith("asq: warning: the demonstrations lie outside what the pool covers")
    assert "4 of 4 recorded starts lie farther than 0.05 m from every pool trajectory's start, up to 0.29" in line
    assert "4 of 4 recorded ends lie farther than 0.05 m from every pool trajectory's end" in line
    code, _, err = run(capsys, "detect", "--env", here, "--demos", tmp_path / "d.npz")
    assert code == 0 and sum("outside what the pool covers" in w for w in err.splitlines()) == 1
    same = recordings(tmp_path / "same", get_environment(str(here)), [0, 10, 20, 30])
    code, _, err = run(capsys, "demos", "import", "--env", here, *same, "--out", tmp_path / "s.npz")
    assert code == 0 and err == ""


def test_a_table_below_the_base_and_endpoints_that_lean(tmp_path):
    env = get_environment(str(lab_scene(tmp_path / "lean")))
    pool = env.make_pool()
    _, _, tool, rot = env.arm.tool_frames(pool.info["q"])
    assert tool[..., 2].min() >= -0.1 and (tool[..., 2].min(axis=1) < 0).mean() > 0.05  # below the base, not the table
    assert np.allclose(pool.raw[:, 1], -(tool[..., 2] + 0.1).sum(axis=1))  # height above the table top
    tilt = np.degrees(np.arccos(np.clip(rot[:, [0, -1], 2, 2], -1, 1)))
    assert tilt.max() <= 25.5 and np.median(tilt) > 10  # spread over the 25° cone, as people hold a cup
    upright = get_environment(str(lab_scene(tmp_path / "upright", upright="z")))
    rot = upright.arm.tool_frames(upright.make_pool().info["q"][:, [0, -1]])[3]
    assert np.degrees(np.arccos(np.clip(rot[..., 2, 2], -1, 1))).max() < 3
    free = get_environment(str(lab_scene(tmp_path / "free", upright="any")))
    rot = free.arm.tool_frames(free.make_pool().info["q"][:, [0, -1]])[3]
    assert np.degrees(np.arccos(np.clip(rot[..., 2, 2], -1, 1))).max() > 45


@pytest.mark.parametrize("key, value, message", [
    ("upright", {"axis": "z", "tolerance": 200}, "upright.tolerance must be degrees from 0 to 180"),
    ("upright", "w", "upright must be x, y, z or any, or { axis"),
    ("table__top", "low", "table.top must be a number, got 'low'"),
    ("pool__pairs", 0, "pool.pairs must be a whole number >= 1"),
    ("learning", {"beta": 3}, "learning has unknown keys beta"),
    ("task", "", "task must be the phrase"),
    ("table__tpo", 0.0, "unknown field table.'tpo' (table takes center, size, top, thickness, height_above_floor); "
                        "did you mean 'top'?"),
    ("safety_radiu", 0.3, "unknown field 'safety_radiu' (a scene file takes"),
    ("upright", {"axis": "z", "tolerence": 25}, "unknown field upright.'tolerence'"),
    ("pool__pair", 300, "unknown field pool.'pair' (pool takes pairs, candidates, amplitude); did you mean 'pairs'?"),
    ("objects__laptop__postion", [0, 0, 0], "unknown field laptop.'postion'"),
    ("table__top", 0.0, "the endpoints reach z = -0.05, below the table top (table.top = 0)"),
])
def test_scene_file_errors_name_the_field(tmp_path, capsys, key, value, message):
    """Every problem in one line that names the field, a misspelt field included (it would silently be a default)."""
    scene = lab_scene(tmp_path / "bad", **{key: value})
    code, _, err = run(capsys, "pool", "--env", scene, "--out", tmp_path / "p")
    assert code == 2 and message in err and err.count("\n") == 1


DOC = (ROOT / "docs" / "own-robot.md").read_text()


@pytest.mark.slow
def test_the_worked_example_runs_as_documented(tmp_path):
    """The documented lines, run exactly as a user would type them, in a fresh folder beside the examples."""
    block = re.search(r"<!-- worked-example -->\n```sh\n(.*?)```", DOC, re.S).group(1)
    lines = [line for line in block.splitlines() if line.strip() and not line.startswith("#")]
    assert [line.split()[1] for line in lines] == ["pool", "pool", "render", "demos", "demos", "detect", "learn",
                                                   "rollout"]
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    asq = Path(sys.executable).parent / "asq"
    environ = {**os.environ, "PATH": f"{asq.parent}{os.pathsep}{os.environ['PATH']}"}
    outputs = []
    for line in lines:
        result = subprocess.run(["bash", "-c", line], cwd=tmp_path, env=environ, capture_output=True, text=True,
                                timeout=600)
        assert result.returncode == 0, f"{line}\n{result.stderr}"
        outputs.append(result.stdout + result.stderr)
    joined = "\n".join(outputs)
    assert "clipped" in outputs[3] + outputs[4]  # the slight limit overshoot of the recordings
    # the recordings come from another pool of the scene (seed 1), so a recorded start or end can lie near the edge of
    # what the example's 1000-pair pool covers (0.05 m), by how much depends on the CPU (the pools' last bits follow
    # its BLAS kernels): no feature beyond the pool's range, and no endpoint more than a centimetre past the edge
    for warning in re.findall(r"outside what the pool covers[^\n]*", joined):
        assert "the pool's range" not in warning and "under the table top" not in warning, warning
        assert all(float(d) <= 0.06 for d in re.findall(r"up to ([0-9.]+) m", warning)), warning
    assert "Underspecified: laptop\n" in outputs[5]
    theta = json.loads((tmp_path / "runs/iiwa/theta.json").read_text())
    assert theta["asked"] == ["laptop"] and min(theta["theta"]) > 0.2  # the laptop is learned once asked about
    for doc_line in ("Underspecified: laptop", "beta_ref 80, the environment's"):
        assert doc_line in DOC and doc_line in joined
    assert (tmp_path / "runs/iiwa/rollout.csv").is_file() and (tmp_path / "runs/iiwa/scene.png").is_file()


def test_a_misspelt_feature_setting_is_refused(tmp_path, capsys):
    data = json.loads(lab_scene(tmp_path / "a").read_text())
    data["features"][2]["capp"] = 0.5
    (tmp_path / "a" / "scene.json").write_text(json.dumps(data))
    code, _, err = run(capsys, "pool", "--env", tmp_path / "a" / "scene.json", "--out", tmp_path / "p")
    assert code == 2 and "unknown field features[2].'capp'" in err and "did you mean 'cap'?" in err


def test_what_a_file_belongs_to_is_what_its_features_mean(tmp_path, capsys):
    """Colours, words and endpoints can change under an imported file; the table top cannot, and the refusal says
    the scene file changed rather than sending the user back to the same --env."""
    scene = lab_scene(tmp_path / "lab")
    env = get_environment(str(scene))
    files = recordings(tmp_path / "rec", env, [0, 10, 20])
    assert run(capsys, "demos", "import", "--env", scene, *files, "--out", tmp_path / "d.npz")[0] == 0
    data = json.loads(scene.read_text())
    data["objects"]["laptop"]["color"] = [0.9, 0.1, 0.1]
    data["task"] = "bring the cup"
    data["endpoints"]["sample"][2] = [0.0, 0.2]
    scene.write_text(json.dumps(data))
    code, _, err = run(capsys, "detect", "--env", scene, "--demos", tmp_path / "d.npz", "--json")
    assert code == 0, err
    data["table"]["top"] = -0.12
    scene.write_text(json.dumps(data))
    code, _, err = run(capsys, "detect", "--env", scene, "--demos", tmp_path / "d.npz")
    assert code == 2 and err.count("\n") == 1
    assert f"was imported with --env {scene} when its scene was another" in err and "have changed since" in err
    assert f"import the recordings again with --env {scene}" in err


def test_relevance_from_the_scene_file_filters_detection(tmp_path, capsys):
    data = json.loads(lab_scene(tmp_path / "lab").read_text())
    data["features"][2]["label"] = 0  # the person does not matter to this task
    scene = tmp_path / "lab" / "scene.json"
    scene.write_text(json.dumps(data))
    env = get_environment(str(scene))
    files = recordings(tmp_path / "rec", env, [0, 10, 20, 30])
    assert run(capsys, "demos", "import", "--env", scene, *files, "--out", tmp_path / "d.npz")[0] == 0
    code, out, err = run(capsys, "detect", "--env", scene, "--demos", tmp_path / "d.npz", "--relevance", "static",
                         "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["relevance"]["labels"]["person"] == 0 and "person" not in result["marginals"]
    code, _, err = run(capsys, "detect", "--pool", "p.csv", "--demos", "d.csv", "--relevance", "static")
    assert code == 2 and "needs --task-file FILE or --env ENV" in err


def test_a_tool_under_the_table_top_points_at_table_top(tmp_path, capsys):
    """Recorded over a table 10 cm lower than the scene says: the warning names table.top."""
    here = lab_scene(tmp_path / "here", table__top=0.0, endpoints__sample=[[0.4, 0.75], [-0.4, 0.4], [0.0, 0.25]])
    files = recordings(tmp_path / "rec", get_environment(str(lab_scene(tmp_path / "lab"))), range(0, 200, 10))
    code, _, err = run(capsys, "demos", "import", "--env", here, *files, "--out", tmp_path / "d.npz")
    assert code == 0
    (line,) = [w for w in err.splitlines() if "outside what the pool covers" in w]
    assert re.search(r"in \d+ of 20 the tool passes under the table top \(table.top = 0\), by up to 0\.0\d\d m", line)
    assert "is the table where the scene file puts it?" in line


def test_a_theta_file_over_other_features_names_where_it_was_learned(tmp_path, capsys):
    scene = lab_scene(tmp_path / "lab")
    (tmp_path / "theta.json").write_text(json.dumps({"features": ["laptop", "human"], "theta": [1, 1],
                                                     "made_with": "franka"}))
    code, _, err = run(capsys, "rollout", "--env", scene, "--theta", tmp_path / "theta.json", "--goal", "0.6,0,0.1",
                       "--out", tmp_path / "r.csv")
    assert code == 2 and "was learned in the scene of --env franka over the features laptop, human, not iiwa-lab's" \
        in err and err.rstrip().endswith("use it with --env franka")
