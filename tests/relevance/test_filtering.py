import csv
import json

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.demonstrators import SimulatedHuman
from asqrl.envs.grid import make_pool
from asqrl.experiments.experiment import run_experiment


@pytest.fixture(scope="module")
def noisy_user_data(tmp_path_factory):
    """The grid pool plus an irrelevant, random third feature."""
    folder = tmp_path_factory.mktemp("noisy")
    pool = make_pool(n_configs=1500, per_config=10, seed=2)
    noise = np.random.default_rng(0).normal(size=len(pool))
    raw = np.column_stack([pool.raw, noise])
    human = SimulatedHuman(pool, np.ones(2), neglected=("obstacle",), beta=50.0)
    demos = raw[human.demonstrate(10, rng=np.random.default_rng(0))]

    def write(name, rows):
        path = folder / name
        path.write_text("goal,obstacle,noise\n" + "".join(",".join(f"{v:.10g}" for v in r) + "\n" for r in rows))
        return path

    task = folder / "task.toml"
    task.write_text('instruction = "Navigate to the goal."\n'
                    '[features.goal]\ndescription = "distance to the goal"\nlabel = 1\n'
                    '[features.obstacle]\ndescription = "distance to the obstacle"\nlabel = 1\n'
                    '[features.noise]\ndescription = "a random number"\nlabel = 0\n')
    return write("pool.csv", raw), write("demos.csv", demos), task


def test_detect_filters_irrelevant_features(capsys, noisy_user_data):
    pool_csv, demos_csv, task = noisy_user_data
    base = ["detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--json"]
    assert main(base) == 0
    unfiltered = json.loads(capsys.readouterr().out)
    assert "noise" in unfiltered["underspecified"] and len(unfiltered["posterior"]) == 8
    assert main(base + ["--relevance", "static", "--task-file", str(task)]) == 0
    filtered = json.loads(capsys.readouterr().out)
    assert filtered["underspecified"] == ["obstacle"]
    assert set(filtered["marginals"]) == {"goal", "obstacle"} and len(filtered["posterior"]) == 4
    assert filtered["relevance"]["source"] == "static"
    # the old spelling still works, with a note on stderr
    assert main(base + ["--relevance", str(task)]) == 0
    old = capsys.readouterr()
    assert json.loads(old.out) == filtered
    assert old.err == f"asq: note: --relevance FILE is deprecated; write --relevance static --task-file {task}\n"


def test_detect_with_the_language_model(capsys, noisy_user_data, llm_server):
    pool_csv, demos_csv, task = noisy_user_data
    argv = ["detect", "--pool", str(pool_csv), "--demos", str(demos_csv), "--json", "--relevance", "llm",
            "--task-file", str(task), "--base-url", llm_server.url, "--model", "m", "--api-key", "k"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["relevance"]["labels"] == {"goal": 1, "obstacle": 1, "noise": 0}
    assert out["underspecified"] == ["obstacle"] and set(out["marginals"]) == {"goal", "obstacle"}
    assert main(argv[:-8] + ["--relevance", "llm"]) == 2
    assert "--task-file" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("configured", [False, True])
def test_eight_feature_jaco_experiment_filters_and_says_which_source(tmp_path, monkeypatch, configured, llm_server):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("ASQ_LLM_MODEL", raising=False)
    if configured:
        monkeypatch.setenv("OPENAI_BASE_URL", llm_server.url)
        monkeypatch.setenv("ASQ_LLM_MODEL", "test-model")
        monkeypatch.setenv("OPENAI_API_KEY", "k")
    result = run_experiment("jaco8", tmp_path, seeds=1, n_extra=1, progress=False, options={"pairs": 300})
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["relevance_source"] for r in rows} == {"llm" if configured else "static"}
    assert {r["underspecified"] for r in rows} == {"laptop", "table", "human", "coffee"}
    asq = [r["detected"] for r in rows if r["method"] == "ASQ"]
    assert asq and all(r["asked"] == r["detected"] for r in rows if r["method"] == "ASQ")
    assert not any(d in r for r in asq for d in ("apple", "bowl", "fork", "marker"))
    summary = (tmp_path / "summary.md").read_text()
    assert "Relevance source: " + ("llm" if configured else "static") in summary
    assert result.rows and llm_server.total() == (8 if configured else 0)
