import csv
import io
import shutil

import pytest

from asqrl.cli import main
from asqrl.weighting import Rationality


@pytest.mark.slow
def test_quick_reproduction_writes_every_output_resumes_and_is_the_same_from_scratch_on_every_executor(
        quick_reproduction, tmp_path, monkeypatch):
    """Computed from nothing (fresh output folders: no references, tuning or episode records) with two processes
    (the session's run, which the Ray cluster's must match too), with one, and on Ray where it is installed: the same
    bytes each time, and a rerun resumes to the same bytes."""
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("ASQ_LLM_MODEL", raising=False)
    out, report = quick_reproduction.out, quick_reproduction.stdout
    for name in ("results.csv", "summary.csv", "summary.md", "detection.csv", "detection.md", "report.md",
                 "grid_base.png", "jaco_base.png", "jaco_extra.png", "jaco_plain.png"):
        assert (out / name).exists(), name
    rows = list(csv.DictReader(io.StringIO(quick_reproduction.results.decode())))
    assert list(rows[0]) == ["env", "setting", "underspecified", "method", "n_extra", "seed", "normalized_reward",
                             "asked", "detected", "relevance_source"]
    conditions = {(r["setting"], r["underspecified"]) for r in rows}
    assert len(conditions) == 2 + 10 + 10 + 10  # grid singles; jaco 4 singles + 6 pairs, three settings
    assert {r["relevance_source"] for r in rows if r["setting"] == "jaco-8"} == {"static"}
    assert {r["relevance_source"] for r in rows if r["setting"] != "jaco-8"} == {"none"}
    assert len(rows) == len(conditions) * 2 * 5 * 6  # seeds x methods x (0..5 extra)
    assert "beta_high" in report and "## jaco-8" in report and "## jaco-plain" in report
    assert "Detector: the paper's" in report and "Learning engine: float32" in report  # the command's default
    asked = {(r["setting"], r["method"]): r for r in rows if r["n_extra"] == "5"}
    assert all(asked["jaco-4", m]["detected"] == "" for m in ("Oracle", "Random-Demo", "Random-Feat"))
    assert asked["jaco-4", "ASQ"]["detected"] != ""
    first = quick_reproduction.results
    # a rerun resumes from the episode records and writes the same bytes (in a copy: the session's run stays as made)
    out = tmp_path / "jobs2"
    shutil.copytree(quick_reproduction.out, out)
    (out / "results.csv").unlink()
    assert main(["reproduce", "--quick", "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    assert (out / "results.csv").read_bytes() == first

    runs = {"jobs 1": ["--jobs", "1"]}
    try:
        import ray
    except ImportError:
        ray = None
    if ray is not None:
        runs["ray"] = ["--executor", "ray", "--jobs", "2"]
    written = {}
    try:
        for name, how in runs.items():
            fresh = tmp_path / name.replace(" ", "")
            assert main(["reproduce", "--quick", "--out", str(fresh), "--quiet", *how]) == 0
            written[name] = (fresh / "results.csv").read_bytes()
    finally:
        if ray is not None:
            ray.shutdown()
    assert len(written) == (2 if ray is not None else 1)
    assert all(b == first for b in written.values()), [name for name, b in written.items() if b != first]


def test_the_report_says_how_many_seeds_ran_and_bad_seeds_are_refused(tmp_path, capsys):
    from asqrl.errors import AsqError
    from asqrl.experiments.reproduce import _report, reproduce

    assert "Full-scale run: 20 seeds" in _report({}, [], 1.0, False, 20)
    with pytest.raises(AsqError, match="seeds must be at least 1"):
        reproduce(tmp_path / "r", seeds=0, progress=False)
    assert main(["reproduce", "--seeds", "0", "--out", str(tmp_path / "r")]) != 0
    assert "--seeds: must be at least 1" in capsys.readouterr().err


def test_the_experiments_learn_in_float32_unless_asked_for_float64(grid_experiment, tmp_path, monkeypatch):
    """float32 is the command line's default (a full-scale reproduction gave the same bytes); --precision float64
    runs the exact engine, which on the grid gives the same rows (as the session's default grid run)."""
    from asqrl.experiments import runner

    assert grid_experiment.precisions == {"float32"}  # asq experiment --env grid --seeds 1, no --precision
    asked, original = [], runner.learner
    monkeypatch.setattr(runner, "learner", lambda *a: asked.append(a[2]) or original(*a))
    out = tmp_path / "float64"
    assert main([*grid_experiment.argv, "--precision", "float64", "--out", str(out)]) == 0  # the same, but float64
    assert set(asked) == {"float64"}, asked
    assert (out / "results.csv").read_bytes() == grid_experiment.results


def test_samples_reach_the_learner_and_the_report(tmp_path, monkeypatch):
    """--samples N learns on N of the training split (a different learner, so nothing cached is reused) and the
    report says so; without it the report says log Z is on the whole training split."""
    from asqrl.experiments import runner
    from asqrl.experiments.reproduce import _report

    seen, original = [], runner.learner
    monkeypatch.setattr(runner, "learner", lambda *a: seen.append(original(*a)) or seen[-1])
    out = tmp_path / "few"
    assert main(["experiment", "--env", "grid", "--seeds", "1", "--quiet", "--jobs", "1", "--out", str(out),
                 "--samples", "40"]) == 0
    assert {irl.samples for irl in seen} == {40} and (out / "results.csv").exists()
    info = {"grid": {"pool": 10, "relevance": "none", "analysed": ("goal",), "levels": Rationality(), "seconds": 1.0,
                     "figure": "f.png", "caption": "c", "table": {"ASQ": {0: (0.5, 0.1)}}}}
    assert "log Z on at most 40 training trajectories" in _report(info, [], 1.0, True, 1, samples=40)
    assert "log Z on all of the training split" in _report(info, [], 1.0, True, 1)
    assert main(["reproduce", "--samples", "0", "--out", str(tmp_path / "r")]) != 0
