"""The Python mixed model against R's lme4/lmerTest/emmeans, number for number."""

import csv
import json

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.errors import AsqError
from asqrl.stats.mixed import fit_lmm
from asqrl.stats.r_engine import fit_lmm_r, r_available

ORDERS = [("U", "R", "E"), ("U", "E", "R"), ("R", "U", "E"), ("R", "E", "U"), ("E", "U", "R"), ("E", "R", "U")]
EFFECT = {"U": 0.0, "R": 0.1, "E": 0.5}


def study_table(groups=12, group_sd=0.5, noise=0.3, seed=1, drop=(), repeat=1):
    """A within-subjects table like the paper's: each participant sees each condition at one position."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(groups):
        b = rng.normal(0, group_sd)
        for position, condition in enumerate(ORDERS[p % 6], 1):
            for _ in range(repeat):
                if (p, condition) in drop:
                    continue
                rows.append({"participant": f"P{p + 1}", "condition": condition, "position": position,
                             "y": EFFECT[condition] + b + 0.05 * position + rng.normal(0, noise)})
    return {k: [r[k] for r in rows] for k in rows[0]}


TABLES = {
    "balanced, 12 groups": study_table(),
    "6 groups": study_table(groups=6, seed=2),
    "24 groups": study_table(groups=24, seed=3),
    "unbalanced (two tasks for some)": study_table(seed=4, repeat=2, drop={(0, "U"), (3, "E"), (7, "R")}),
    "a missing cell": study_table(seed=5, drop={(2, "R")}),
    "large group variance": study_table(seed=6, group_sd=3.0),
    "small group variance": study_table(seed=7, group_sd=0.05),
}


def numbers(a, b, path=""):
    """Pairs (path, python, r) of every number in two results of the same shape."""
    if isinstance(a, dict):
        for k in a:
            yield from numbers(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            yield from numbers(x, y, f"{path}[{i}]")
    elif isinstance(a, str):
        assert a == b, (path, a, b)
    else:
        yield path, float(a), float(b)


@pytest.mark.slow
@pytest.mark.skipif(not r_available(), reason="R (Rscript with lme4, lmerTest, emmeans) is not installed")
@pytest.mark.parametrize("name", list(TABLES))
def test_python_agrees_with_r_to_one_in_a_million(name):
    table = TABLES[name]
    ours = fit_lmm(table, "y", levels=("U", "R", "E"))
    theirs = fit_lmm_r(table, "y", "participant", "condition", ("position",), ("U", "R", "E"))
    assert ours["n"] == theirs["n"] and ours["groups"] == theirs["groups"]
    off = [(path, x, y) for path, x, y in numbers(ours, theirs) if abs(x - y) > 1e-6 * max(abs(y), 1e-12)]
    assert off == [], off


def test_the_estimates_make_sense_without_r():
    result = fit_lmm(study_table(groups=24, seed=9, noise=0.1), "y", levels=("U", "R", "E"))
    means = {e["level"]: e["emmean"] for e in result["emmeans"]}
    assert means["E"] - means["U"] == pytest.approx(0.5, abs=0.1)
    assert result["anova"]["p"] < 1e-6 and result["anova"]["num_df"] == 2
    assert 40 < result["anova"]["den_df"] < 50  # 72 observations, 24 groups, 4 fixed effects
    assert [c["contrast"] for c in result["contrasts"]] == ["U - R", "U - E", "R - E"]
    assert result["variance"]["group"] > 0


BAD = {
    "one group": ({"participant": ["a"] * 4, "condition": ["x", "y"] * 2, "position": [1, 2, 1, 2],
                   "y": [1, 2, 3, 4]}, "one group"),
    "constant outcome": ({"participant": ["a", "a", "b", "b"], "condition": ["x", "y"] * 2, "position": [1, 2] * 2,
                          "y": [1.0] * 4}, "is constant"),
    "one level": ({"participant": ["a", "b", "c"], "condition": ["x"] * 3, "position": [1, 2, 3],
                   "y": [1, 2, 3]}, "has one level"),
    "non-numeric outcome": ({"participant": ["a", "b"], "condition": ["x", "y"], "position": [1, 2],
                             "y": ["high", "low"]}, "must be numeric"),
    "missing column": ({"participant": ["a", "b"], "condition": ["x", "y"], "y": [1, 2]}, "no column 'position'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_table_the_model_cannot_fit_is_a_one_line_error(case, tmp_path, capsys):
    table, message = BAD[case]
    with pytest.raises(AsqError, match=message):
        fit_lmm(table, "y")
    path = tmp_path / "t.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(table))
        writer.writerows(zip(*table.values()))
    assert main(["stats", "lmm", "--table", str(path), "--outcome", "y"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_the_command_prints_json_and_for_people(tmp_path, capsys):
    table = TABLES["balanced, 12 groups"]
    path = tmp_path / "t.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(table))
        writer.writerows(zip(*table.values()))
    assert main(["stats", "lmm", "--table", str(path), "--outcome", "y", "--levels", "U,R,E", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"outcome", "n", "groups", "variance", "anova", "emmeans", "contrasts"}
    assert main(["stats", "lmm", "--table", str(path), "--outcome", "y"]) == 0
    out = capsys.readouterr().out
    assert "type III F(2, " in out and "Tukey" in out


def singular_hessian_table():
    """A simulated study's reward improvements (asq study power) whose fit is singular and whose deviance is
    flat in θ at θ = 0: the Hessian in (θ, σ) has a zero eigenvalue, which lmerTest leaves out of its inverse."""
    from pathlib import Path

    with open(Path(__file__).with_name("singular_hessian.csv"), newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {k: [r[k] for r in rows] for k in rows[0]}


def test_a_flat_direction_of_the_deviance_is_left_out_as_lmertest_does():
    table = singular_hessian_table()
    ours = fit_lmm(table, "rule")
    assert ours["variance"]["group"] == 0.0 and np.isfinite(ours["anova"]["den_df"])
    assert ours["anova"]["den_df"] == pytest.approx(14.0, rel=1e-6)  # n − p at a singular fit
    if r_available():
        theirs = fit_lmm_r(table, "rule", "participant", "condition", ("position",),
                           tuple(dict.fromkeys(table["condition"])))
        # Tukey p-values of ~1e-14 are at both libraries' precision floor (1 − cdf near 1 here; R's ptukey has
        # its own): there they agree to 1e-12 absolute, not relative
        off = [(path, x, y) for path, x, y in numbers(ours, theirs) if abs(x - y) > 1e-6 * max(abs(y), 1e-12)
               and not (path.endswith(".p") and max(x, y) < 1e-12)]
        assert off == [], off


def test_a_table_the_model_explains_exactly_is_a_one_line_error():
    orders = ORDERS[:4]  # positions vary, so only the fit is exact, not the design singular
    table = {"participant": [str(i) for i, o in enumerate(orders) for _ in o],
             "condition": [c for o in orders for c in o], "position": [p for o in orders for p in (1, 2, 3)]}
    table["y"] = [{"U": 0.1, "R": 0.2, "E": 0.3}[c] for c in table["condition"]]
    with pytest.raises(AsqError, match="explain the outcome exactly"):
        fit_lmm(table, "y")
