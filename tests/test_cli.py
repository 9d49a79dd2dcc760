import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.demonstrators import SimulatedHuman
from asqrl.envs.grid import make_pool


def write_csv(path, names, rows):
    path.write_text(",".join(names) + "\n" + "".join(",".join(f"{v:.10g}" for v in r) + "\n" for r in rows))
    return path


@pytest.fixture(scope="module")
def user_data(tmp_path_factory):
    """A user's own data: a pool CSV and demonstrations that neglect the obstacle."""
    folder = tmp_path_factory.mktemp("user")
    pool = make_pool(n_configs=1500, per_config=10, seed=2)
    human = SimulatedHuman(pool, np.ones(2), neglected=("obstacle",), beta=50.0)
    demos = pool.raw[human.demonstrate(10, rng=np.random.default_rng(0))]
    return (write_csv(folder / "pool.csv", pool.names, pool.raw),
            write_csv(folder / "demos.csv", pool.names, demos), pool, demos)


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_detect_json(capsys, user_data):
    pool_csv, demos_csv, _, _ = user_data
    code, out, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--json",
                         "--task", "navigate to the goal", "--detector", "independent")
    assert code == 0, err
    result = json.loads(out)
    assert set(result) == {"underspecified", "posterior", "marginals", "explanation", "variances", "floored",
                           "detector", "beta", "sensitivity"}
    assert result["sensitivity"]["betas"] == [25.0, 50.0, 100.0]
    assert result["floored"] == [] and result["detector"] == "independent" and result["beta"] == 50.0
    assert result["underspecified"] == ["obstacle"]
    assert len(result["posterior"]) == 4 and result["posterior"][0]["features"] == ["obstacle"]
    probs = [h["probability"] for h in result["posterior"]]
    assert probs == sorted(probs, reverse=True) and abs(sum(probs) - 1) < 1e-9
    assert result["marginals"]["obstacle"] > 0.9 > result["marginals"]["goal"]
    assert result["explanation"].startswith("I am uncertain how to handle obstacle. Show me how best to navigate")
    code, out, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--json",
                         "--task", "navigate to the goal")
    assert code == 0, err
    joint = json.loads(out)  # the joint detector is asq detect's default
    assert joint["detector"] == "joint" and joint["hypotheses_scored"] == 4
    assert joint["underspecified"] == ["obstacle"] and abs(sum(h["probability"] for h in joint["posterior"]) - 1) < 1e-9


def test_detect_columns_may_come_in_another_order(capsys, user_data, tmp_path):
    pool_csv, _, pool, demos = user_data
    swapped = write_csv(tmp_path / "d.csv", pool.names[::-1], demos[:, ::-1])
    code, out, _ = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(swapped), "--json")
    assert code == 0 and json.loads(out)["underspecified"] == ["obstacle"]


def test_detect_for_people(capsys, user_data):
    pool_csv, demos_csv, _, _ = user_data
    code, out, _ = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv))
    assert code == 0
    assert "Underspecified: obstacle" in out and "Robot says:" in out


BAD = {
    "missing file": (None, "does not exist"),
    "empty file": ("", "is empty"),
    "non-numeric cell": ("goal,obstacle\n-3,abc\n-4,5\n", "is not a number"),
    "nan": ("goal,obstacle\n-3,nan\n-4,5\n", "not a finite number"),
    "inf": ("goal,obstacle\n-3,5\n-4,inf\n", "not a finite number"),
    "columns differ": ("goal,laptop\n-3,5\n-4,6\n", "columns differ"),
    "one demonstration": ("goal,obstacle\n-3,5\n", "at least 2 demonstrations"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_detect_bad_demonstrations(capsys, user_data, tmp_path, case):
    pool_csv, _, _, _ = user_data
    text, message = BAD[case]
    demos = tmp_path / "demos.csv"
    if text is not None:
        demos.write_text(text)
    code, out, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos))
    assert code == 2 and out == ""
    assert err.startswith("asq: error: ") and message in err and err.count("\n") == 1


def test_detect_estimates_beta_from_the_demonstrations(capsys, user_data):
    pool_csv, demos_csv, _, _ = user_data
    code, out, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--json",
                         "--beta", "auto")
    assert code == 0, err
    result = json.loads(out)
    estimate = result["beta_estimate"]
    assert estimate["attended"] == ["goal"] and result["beta"] == estimate["beta"]  # used for the references
    assert 50 / 2 < estimate["beta"] < 50 * 2 and not estimate["at_bound"]  # the demonstrators' β was 50
    assert result["sensitivity"]["betas"] == pytest.approx([estimate["beta"] / 2, estimate["beta"],
                                                            2 * estimate["beta"]])
    code, out, _ = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--beta", "auto")
    assert f"(beta_ref {estimate['beta']:.3g}, estimated from the demonstrations: the most likely demonstrator " \
           "attends to goal)" in out
    code, _, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--beta", "often")
    assert code == 2 and "argument --beta: must be a number" in err


def test_detect_says_in_one_line_how_the_answer_moves_with_beta(capsys, user_data):
    pool_csv, demos_csv, _, _ = user_data
    code, out, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv))
    assert code == 0, err
    (line,) = [w for w in out.splitlines() if w.startswith("Sensitivity to beta: ")]
    assert "the answer is the same from β 25 to 100" in line or "the answer depends on β" in line
    assert "{obstacle} at β 50" in line


def test_detect_pool_too_small(capsys, tmp_path, user_data):
    _, demos_csv, pool, _ = user_data
    small = write_csv(tmp_path / "pool.csv", pool.names, pool.raw[:25])
    code, _, err = run(capsys, "detect", "--pool", str(small), "--demos", str(demos_csv))
    assert code == 2 and "too small" in err and err.count("\n") == 1


def test_detect_constant_feature(capsys, tmp_path, user_data):
    _, demos_csv, pool, _ = user_data
    raw = pool.raw.copy()
    raw[:, 1] = 7.0
    flat = write_csv(tmp_path / "pool.csv", pool.names, raw)
    code, _, err = run(capsys, "detect", "--pool", str(flat), "--demos", str(demos_csv))
    assert code == 2 and "'obstacle' is constant" in err


def test_detect_bad_beta(capsys, user_data):
    pool_csv, demos_csv, _, _ = user_data
    code, _, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--beta", "-1")
    assert code == 2 and "--beta" in err


def test_demo_unknown_feature_and_environment(capsys, monkeypatch):
    def prepare(*args, **kwargs):  # the pool, references and β: seconds to minutes, wasted on a misspelt feature
        raise AssertionError("asq demo prepared the setting before checking --neglect")

    monkeypatch.setattr("asqrl.experiments.demo.prepare_setting", prepare)
    code, _, err = run(capsys, "demo", "--neglect", "laptop")
    assert code == 2 and "unknown feature 'laptop'" in err
    code, _, err = run(capsys, "experiment", "--env", "mars")
    assert code == 2 and "unknown environment 'mars'" in err


def test_the_installed_command_reports_without_a_traceback(tmp_path):
    result = subprocess.run([sys.executable, "-m", "asqrl.cli", "detect", "--pool", str(tmp_path / "x.csv"),
                             "--demos", str(tmp_path / "y.csv")], capture_output=True, text=True)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and result.stderr.startswith("asq: error:")


@pytest.mark.slow
def test_demo_json(capsys):
    code, out, err = run(capsys, "demo", "--json", "--neglect", "goal", "--seed", "1")
    assert code == 0, err
    result = json.loads(out)
    for key in ("underspecified_true", "detected", "posterior", "explanation", "floored",
                "normalized_reward_before", "normalized_reward_after", "normalized_reward_uniform_before",
                "normalized_reward_uniform_after"):
        assert key in result
    assert result["underspecified_true"] == ["goal"] and result["detected"] == ["goal"]
    assert "distance to the goal" in result["explanation"]
    assert len(result["extra_demonstrations"]) == 5
    assert not set(result["extra_demonstrations"]) & set(result["initial_demonstrations"])


@pytest.mark.slow
def test_demo_for_people(capsys, tmp_path):
    code, out, _ = run(capsys, "demo", "--neglect", "obstacle", "--plot", str(tmp_path / "demo.png"))
    assert code == 0
    assert (tmp_path / "demo.png").read_bytes()[:4] == b"\x89PNG"
    assert 'Robot says: "I am uncertain how to handle distance to the obstacle.' in out
    assert "before asking" in out and "after asking" in out
    assert "uniform learner:  10 demonstrations" in out and "15 demonstrations" in out


@pytest.mark.slow
def test_make_demo_runs_an_episode_where_asking_changes_the_outcome(capsys):
    """The README's first run: asking lifts ASQ, and leaves it ahead of the uniform learner."""
    makefile = (Path(__file__).parents[1] / "Makefile").read_text()
    args = re.search(r"^\t\$\(BIN\)/asq demo (.*)$", makefile, re.M).group(1).split()
    code, out, err = run(capsys, "demo", *args, "--json")
    assert code == 0, err
    result = json.loads(out)
    asked, before, uniform = (result[f"normalized_reward_{k}"] for k in ("after", "before", "uniform_after"))
    assert asked - before >= 0.02 and asked - uniform >= 0.02, (before, asked, uniform)


@pytest.mark.slow
def test_experiment_writes_results_figure_and_summary(capsys, tmp_path, grid_experiment):
    """The session's `asq experiment --env grid --seeds 1 --jobs 2` wrote every output; the same computed again from
    nothing (no records, no tuning) with one worker and the old spelling gives the same bytes."""
    out = grid_experiment.out
    assert {p.name for p in out.iterdir()} == {"results.csv", "figure.png", "summary.md", "references.json",
                                               "tuning.json", "episodes"}
    lines = grid_experiment.results.decode().splitlines()
    assert lines[0] == "env,setting,underspecified,method,n_extra,seed,normalized_reward,asked,detected"
    assert len(lines) == 1 + 2 * 1 * 5 * 6  # conditions x seeds x methods x (0..5 extra)
    assert "| ASQ |" in grid_experiment.stdout and "beta_high" in (out / "summary.md").read_text()
    again = tmp_path / "again"
    code, _, err = run(capsys, "experiment", "grid", "--seeds", "1", "--out", str(again), "--quiet", "--jobs", "1")
    assert code == 0 and err == "asq: note: `asq experiment grid` is deprecated; write `asq experiment --env grid`\n"
    assert (again / "results.csv").read_bytes() == grid_experiment.results


@pytest.mark.parametrize("argv, message", [
    (["demo", "--initial", "1"], "argument --initial: must be at least 2, got 1 (see 'asq demo --help')"),
    (["demo", "--extra", "x"], "argument --extra: must be an integer, got 'x' (see 'asq demo --help')"),
    (["demo", "--pairs", "50"], "--pairs applies to an arm's pool (jaco, franka, a scene file), not to 'grid'"),
    (["experiment", "--seeds", "0"], "argument --seeds: must be at least 1, got 0 (see 'asq experiment --help')"),
    (["experiment", "--env", "grid", "--features", "8"], "--features applies to the jaco environment only"),
    (["experiment", "jaco", "--env", "grid"], "two environments given: jaco and --env grid"),
    (["reproduce", "--jobs", "0"], "argument --jobs: must be at least 1, got 0 (see 'asq reproduce --help')"),
    (["relevance", "--timeout", "-1"], "argument --timeout: must be a positive number, got -1"),
])
def test_usage_errors_are_one_line_naming_the_subcommand(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.startswith("asq: error: ") and message in err and err.count("\n") == 1


def test_detect_warns_about_a_variance_no_reference_explains(capsys, user_data, tmp_path):
    pool_csv, _, pool, demos = user_data
    wild = demos.copy()
    wild[:, 1] = np.where(np.arange(len(wild)) % 2, 1e7, -1e7)  # far outside anything the pool can produce
    path = write_csv(tmp_path / "wild.csv", pool.names, wild)
    code, out, err = run(capsys, "detect", "--pool", str(pool_csv), "--demos", str(path), "--json")
    assert code == 0
    assert json.loads(out)["floored"] == ["obstacle"]
    floored, outside = err.splitlines()
    assert floored.startswith("asq: warning: the variance of obstacle lies outside both reference distributions")
    # and the values themselves lie far outside the pool's range, which the second warning says
    assert outside.startswith("asq: warning: the demonstrations lie outside what the pool covers")
    assert "obstacle: 5 of 10 below the pool's range" in outside and "obstacle: 5 of 10 above" in outside


def test_jaco_pool_stats_and_render(capsys, tmp_path):
    pytest.importorskip("pybullet")
    code, out, err = run(capsys, "pool", "--out", str(tmp_path), "--pairs", "60", "--quiet")
    assert code == 0, err
    assert "600 trajectories" in out and (tmp_path / "pool.npz").exists()
    code, out, err = run(capsys, "pool", "jaco", "--stats", str(tmp_path))
    assert err == "asq: note: `asq pool jaco` is deprecated; write `asq pool --env jaco`\n"
    assert code == 0 and "Correlation:" in out and all(n in out for n in ("laptop", "coffee", "marker"))
    code, out, _ = run(capsys, "pool", "--env", "jaco", "--stats", str(tmp_path), "--json")
    stats = json.loads(out)
    assert stats["trajectories"] == 600 and np.array(stats["correlation"]).shape == (8, 8)
    code, out, err = run(capsys, "render", "--pool", str(tmp_path), "--index", "7",
                         "--out", str(tmp_path / "scene.png"), "--top-down", str(tmp_path / "top.png"))
    assert code == 0, err
    for name in ("scene.png", "top.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    code, _, err = run(capsys, "render", "--pool", str(tmp_path), "--index", "600", "--out", "x.png")
    assert code == 2 and "--index must be between 0 and 599" in err


def test_jaco_bad_scene_and_pool(capsys, tmp_path):
    from asqrl.envs.arm.scene import package_asset

    bad = tmp_path / "scene.json"
    data = json.loads(package_asset("jaco", "scene.json").read_text())
    del data["objects"]["fork"]
    bad.write_text(json.dumps(data))
    code, _, err = run(capsys, "pool", "--out", str(tmp_path), "--pairs", "5", "--scene", str(bad))
    assert code == 2 and "missing object 'fork'" in err and err.count("\n") == 1
    bad.write_text('{"table": {"center": [0, 0.5], "size": [1, 1]}, "objects": {}}')
    code, _, err = run(capsys, "pool", "--out", str(tmp_path), "--pairs", "5", "--scene", str(bad))
    assert code == 2 and "has no 'robot' section" in err and err.count("\n") == 1
    assert not (tmp_path / "pool.npz").exists()
    code, _, err = run(capsys, "render", "--pool", str(tmp_path), "--out", "x.png")
    assert code == 2 and "no pool" in err


def test_a_feature_added_to_a_copied_scene_file_is_in_the_pool(capsys, tmp_path):
    """A user's new object and feature, declared in the scene file alone, no Python."""
    pytest.importorskip("pybullet")
    from asqrl.envs.arm.scene import package_asset

    data = json.loads(package_asset("franka", "scene.json").read_text())
    data["objects"]["vase"] = {"position": [0.5, 0.3, 0.0], "size": [0.1, 0.1, 0.3], "shape": "cylinder"}
    data["features"].append({"name": "vase", "description": "distance to the vase", "kind": "distance",
                             "object": "vase", "plane": "xyz", "cap": 0.3})
    scene = tmp_path / "my_scene.json"
    scene.write_text(json.dumps(data))
    code, out, err = run(capsys, "pool", "--env", "franka", "--scene", str(scene), "--out", str(tmp_path),
                         "--pairs", "20", "--quiet")
    assert code == 0, err
    code, out, _ = run(capsys, "pool", "--env", "franka", "--stats", str(tmp_path), "--json")
    stats = json.loads(out)
    assert list(stats["features"]) == ["laptop", "table", "human", "coffee", "vase"]
    vase = stats["features"]["vase"]
    assert 0 < vase["min"] < vase["max"] <= 21 * 0.3 + 1e-9  # capped at 0.3 m on each of 21 waypoints
    code, out, err = run(capsys, "render", "--env", "franka", "--pool", str(tmp_path), "--index", "3",
                         "--out", str(tmp_path / "scene.png"), "--top-down", str(tmp_path / "top.png"))
    assert code == 0, err
    assert (tmp_path / "scene.png").read_bytes()[:4] == b"\x89PNG"


def test_render_needs_an_arm(capsys, tmp_path):
    code, _, err = run(capsys, "render", "--env", "grid", "--pool", str(tmp_path), "--out", "x.png")
    assert code == 2 and "needs an arm environment" in err and "asq demo --plot" in err


@pytest.mark.slow
def test_franka_demo(capsys, tmp_path):
    code, out, err = run(capsys, "demo", "--env", "franka", "--pairs", "300", "--neglect", "laptop", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["env"] == "franka" and set(result["marginals"]) == {"laptop", "table", "human", "coffee"}
    assert result["detected"] == ["laptop"]
    assert result["explanation"] == ("I am uncertain how to handle distance to the laptop. Show me how best to move "
                                     "the mug to the edge of the table, focusing on distance to the laptop.")


@pytest.mark.slow
def test_jaco_demo(capsys, tmp_path):
    code, out, err = run(capsys, "demo", "--env", "jaco", "--pairs", "500", "--neglect", "laptop", "--json",
                         "--plot", str(tmp_path / "demo.png"))
    assert code == 0, err
    result = json.loads(out)
    assert result["underspecified_true"] == ["laptop"]
    assert set(result["marginals"]) == {"laptop", "table", "human", "coffee"}
    descriptions = {"laptop": "distance to the laptop", "table": "the height above the table",
                    "human": "distance to the person", "coffee": "the orientation of the coffee cup"}
    assert result["detected"], "the neglected laptop left no trace"
    assert all(descriptions[f] in result["explanation"] for f in result["detected"])
    assert (tmp_path / "demo.png").exists()


@pytest.mark.slow
@pytest.mark.parametrize("how", ["ctrl-c", "sigkill"])
def test_interrupted_then_rerun_gives_the_uninterrupted_results(tmp_path, how, grid_experiment):
    """Ctrl-C (SIGINT to the process group) or SIGKILL (no chance to clean up) mid-run, then the same command: the
    results of the session's uninterrupted run of that command."""
    import os
    import signal
    import time

    command = [sys.executable, "-m", "asqrl.cli", *grid_experiment.argv]  # experiment --env grid --seeds 1 --jobs 2
    out = tmp_path / "cut"
    # a run started in the background by a shell without job control inherits SIGINT ignored (and so would
    # this child, and Python keeps an ignored SIGINT ignored): give it the default, as a terminal would
    proc = subprocess.Popen(command + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while time.time() < deadline and len(list(out.glob("episodes/*/*.json"))) < 10:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT if how == "ctrl-c" else signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    if how == "ctrl-c":
        assert proc.returncode == 130 and err == "asq: interrupted\n"
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not (out / "results.csv").exists()
    again = subprocess.run(command + ["--out", str(out)], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert (out / "results.csv").read_bytes() == grid_experiment.results
