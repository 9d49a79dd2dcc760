import csv

import pytest

from asqrl.cli import main


@pytest.mark.slow
def test_quick_reproduction_writes_every_output(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("ASQ_LLM_MODEL", raising=False)
    out = tmp_path / "r"
    assert main(["reproduce", "--quick", "--out", str(out), "--quiet", "--jobs", "2"]) == 0
    report = capsys.readouterr().out
    for name in ("results.csv", "summary.csv", "summary.md", "detection.csv", "detection.md", "report.md",
                 "grid_base.png", "jaco_base.png", "jaco_extra.png"):
        assert (out / name).exists(), name
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["env", "setting", "underspecified", "method", "n_extra", "seed", "normalized_reward",
                             "detected", "relevance_source"]
    conditions = {(r["setting"], r["underspecified"]) for r in rows}
    assert len(conditions) == 2 + 10 + 10  # grid singles; jaco 4 singles + 6 pairs, twice
    assert {r["relevance_source"] for r in rows if r["setting"] == "jaco-8"} == {"static"}
    assert {r["relevance_source"] for r in rows if r["setting"] != "jaco-8"} == {"none"}
    assert len(rows) == len(conditions) * 2 * 5 * 6  # seeds x methods x (0..5 extra)
    assert "beta_high" in report and "## jaco-8" in report
    first = (out / "results.csv").read_bytes()
    # a rerun with one worker resumes from the records and writes the same bytes
    assert main(["reproduce", "--quick", "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    assert (out / "results.csv").read_bytes() == first
