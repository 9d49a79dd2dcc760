"""The Python mixed model against R's lme4/lmerTest/emmeans, number for number."""

import csv
import json

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.errors import AsqError
from asqrl.stats.mixed import design, f_denominator_df, fit_lmm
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


# position as a number (the default), as a factor (a nuisance term, treatment-coded) or left out
SPECS = {"position numeric": {"covariates": ("position",)},
         "position factor": {"covariates": (), "factor_covariates": ("position",)},
         "no position": {"covariates": ()}}
needs_r = pytest.mark.skipif(not r_available(), reason="R (Rscript with lme4, lmerTest, emmeans) is not installed")


#: R's fit of each (table, specification) made in this session: one Rscript each, about 1.5 s of it R loading its
#: packages, while this process waits and a core is idle. Some tests compare with the same fit (a rule's table that
#: is one of TABLES); R's answer to the same input is the same, so it is made once.
R_FITS: dict[tuple[str, str], dict] = {}
#: the (table, specification) of every R comparison selected in this session, filled in before the first is run
R_WANTED: list[tuple[dict, str]] = []


def r_key(table, spec) -> tuple[str, str]:
    return json.dumps(table, sort_keys=True), spec


def fit_in_r(table, spec):
    """R's fit (asqrl.stats.r_engine.fit_lmm_r, as the command runs it) of ``table`` under ``spec``. The first call
    fits every selected comparison's table (R_WANTED) not fitted yet, two Rscripts at a time on the two cores."""
    from concurrent.futures import ThreadPoolExecutor

    def fit(case):
        t, s = case
        return fit_lmm_r(t, "y", "participant", "condition", SPECS[s]["covariates"], ("U", "R", "E"),
                         SPECS[s].get("factor_covariates", ()))

    if r_key(table, spec) not in R_FITS:
        cases = {r_key(*c): c for c in [*R_WANTED, (table, spec)] if r_key(*c) not in R_FITS}
        with ThreadPoolExecutor(2) as pool:
            R_FITS.update(zip(cases, pool.map(fit, cases.values())))
    return R_FITS[r_key(table, spec)]


@pytest.fixture(scope="module", autouse=True)
def r_comparisons_selected(request):
    """R_WANTED: the table and specification of each R comparison among the session's selected tests."""
    cases = {"test_python_agrees_with_r_to_one_in_a_million": lambda p: (TABLES[p["name"]], p["spec"]),
             "test_r_takes_the_same_rule_for_the_denominator_df": lambda p: RULE_TABLES[p["name"]][:2],
             "test_r_gives_the_same_den_df_for_a_balanced_twelve_by_three_design":
                 lambda p: (BALANCED_TABLE, p["spec"])}
    R_WANTED[:] = [cases[item.originalname](item.callspec.params) for item in request.session.items
                   if getattr(item, "module", None) is request.module and getattr(item, "originalname", "") in cases]


def both_engines(table, spec):
    """This engine's result and R's for one specification, every number compared to one in a million."""
    ours = fit_lmm(table, "y", levels=("U", "R", "E"), **SPECS[spec])
    theirs = fit_in_r(table, spec)
    assert ours["n"] == theirs["n"] and ours["groups"] == theirs["groups"]
    off = [(path, x, y) for path, x, y in numbers(ours, theirs) if abs(x - y) > 1e-6 * max(abs(y), 1e-12)]
    assert off == [], off
    return ours, theirs


@pytest.mark.slow
@needs_r
@pytest.mark.parametrize("spec", ["position numeric", "position factor"])
@pytest.mark.parametrize("name", list(TABLES))
def test_python_agrees_with_r_to_one_in_a_million(name, spec):
    both_engines(TABLES[name], spec)


def rule(nu):
    """Which of lmerTest's rules for an F's denominator df the dfs ν of its eigen-directions fall under."""
    nu = np.asarray(nu)
    if nu.size == 1:
        return "one"
    if np.all(np.abs(np.diff(nu)) < 1e-8):
        return "equal: the mean"
    return "some ν ≤ 2: 2" if np.any(nu <= 2) else "general: 2E/(E − q)"


def test_each_rule_for_the_denominator_df():
    assert f_denominator_df([7.5]) == 7.5
    assert f_denominator_df([21.0, 21.0 + 5e-9]) == pytest.approx(21.0 + 2.5e-9, abs=1e-12)
    assert f_denominator_df([1.5, 1.5]) == 1.5  # equal ν come first, even at ν ≤ 2, as in lmerTest
    assert f_denominator_df([2.07, 1.97]) == 2.0 and f_denominator_df([0.9, 0.8]) == 2.0
    assert f_denominator_df([10.0, 20.0, 2.0]) == 2.0
    E = 10 / 8 + 20 / 18
    assert f_denominator_df([10.0, 20.0]) == pytest.approx(2 * E / (E - 2), rel=1e-15)


# small deterministic tables whose eigen-directions' dfs fall under each rule
RULE_TABLES = {
    "one ν below 2": (study_table(groups=3, seed=2, drop={(1, "E")}), "position numeric", "some ν ≤ 2: 2"),
    "every ν below 2": (study_table(groups=3, seed=3, drop={(0, "U")}), "position factor", "some ν ≤ 2: 2"),
    "balanced": (study_table(), "position numeric", "equal: the mean"),
    "balanced, position a factor": (study_table(), "position factor", "equal: the mean"),
    "a missing cell": (TABLES["a missing cell"], "position numeric", "general: 2E/(E − q)"),
    "a missing cell, position a factor": (TABLES["a missing cell"], "position factor", "general: 2E/(E − q)"),
}


@pytest.mark.parametrize("name", list(RULE_TABLES))
def test_the_denominator_df_follows_the_rule_its_eigen_directions_fall_under(name):
    table, spec, expected = RULE_TABLES[name]
    a = fit_lmm(table, "y", levels=("U", "R", "E"), **SPECS[spec])["anova"]
    nu = np.array(a["nu"])
    assert rule(nu) == expected, nu
    if expected.startswith("some"):
        assert a["den_df"] == 2.0 and 0 < a["p"] < 1  # was NaN before lmerTest's rule was followed
    elif expected.startswith("equal"):
        assert a["den_df"] == pytest.approx(nu.mean(), rel=1e-12)
    else:
        E = np.sum(nu / (nu - 2))
        assert a["den_df"] == pytest.approx(2 * E / (E - 2), rel=1e-12) and nu.min() > 2


@pytest.mark.slow
@needs_r
@pytest.mark.parametrize("name", list(RULE_TABLES))
def test_r_takes_the_same_rule_for_the_denominator_df(name):
    table, spec, expected = RULE_TABLES[name]
    ours, theirs = both_engines(table, spec)
    assert rule(theirs["anova"]["nu"]) == expected, theirs["anova"]["nu"]


# a Latin-square-balanced study: 12 participants, each of the 6 orders of 3 conditions twice, one task each
BALANCED_DEN_DF = {"position numeric": 21.0, "position factor": 20.0, "no position": 22.0}
BALANCED_TABLE = study_table(groups=12, seed=11)  # the first seed of the Python engine's test, for R's


@pytest.mark.parametrize("seed", [11, 12, 13])
@pytest.mark.parametrize("spec", list(BALANCED_DEN_DF))
def test_the_den_df_of_a_balanced_twelve_by_three_design(spec, seed):
    """F(2, 22) is the specification without position; position costs one df as a number, two as a factor."""
    a = fit_lmm(study_table(groups=12, seed=seed), "y", levels=("U", "R", "E"), **SPECS[spec])["anova"]
    assert a["num_df"] == 2 and a["den_df"] == pytest.approx(BALANCED_DEN_DF[spec], rel=1e-6)


@pytest.mark.slow
@needs_r
@pytest.mark.parametrize("spec", list(BALANCED_DEN_DF))
def test_r_gives_the_same_den_df_for_a_balanced_twelve_by_three_design(spec):
    ours, theirs = both_engines(BALANCED_TABLE, spec)
    assert theirs["anova"]["den_df"] == pytest.approx(BALANCED_DEN_DF[spec], rel=1e-6)


def test_a_factor_covariate_is_treatment_coded_and_averaged_with_equal_weights():
    d = design(TABLES["a missing cell"], "y", "participant", "condition", levels=("U", "R", "E"),
               factor_covariates=("position",))
    assert d.columns == ("(Intercept)", "conditionR", "conditionE", "position2", "position3")
    assert d.grid_base.tolist() == pytest.approx([1.0, 0.0, 0.0, 1 / 3, 1 / 3])


def test_a_factor_covariates_reference_level_does_not_change_the_results():
    table = TABLES["unbalanced (two tasks for some)"]
    relabelled = {**table, "position": [{1: "c", 2: "a", 3: "b"}[p] for p in table["position"]]}
    ours = fit_lmm(table, "y", covariates=(), factor_covariates=("position",))
    again = fit_lmm(relabelled, "y", covariates=(), factor_covariates=("position",))
    off = [(path, x, y) for path, x, y in numbers(ours, again) if abs(x - y) > 1e-6 * max(abs(y), 1e-12)]
    assert off == [], off
    # with position as a number instead, the means differ: the specification matters
    numeric = fit_lmm(table, "y")
    assert abs(numeric["anova"]["F"] - ours["anova"]["F"]) > 1e-6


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


def write_csv(table, path):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(table))
        writer.writerows(zip(*table.values()))
    return str(path)


def test_the_command_takes_position_as_a_factor(tmp_path, capsys):
    table = TABLES["a missing cell"]
    path = write_csv(table, tmp_path / "t.csv")
    assert main(["stats", "lmm", "--table", path, "--outcome", "y", "--levels", "U,R,E",
                 "--factor-covariates", "position", "--json"]) == 0  # the default numeric position gives way
    printed = json.loads(capsys.readouterr().out)
    direct = fit_lmm(table, "y", covariates=(), levels=("U", "R", "E"), factor_covariates=("position",))
    assert all(x == y for _, x, y in numbers(printed, direct))
    assert main(["stats", "lmm", "--table", path, "--outcome", "y", "--factor-covariates", "position"]) == 0
    out = capsys.readouterr().out
    assert "y ~ condition + factor(position) + (1 | participant)" in out and "averaged over position" in out
    assert main(["stats", "lmm", "--table", path, "--outcome", "y", "--covariates", "position",
                 "--factor-covariates", "position"]) == 2
    err = capsys.readouterr().err
    assert "both a numeric and a factor covariate" in err and err.count("\n") == 1


@needs_r
def test_the_command_fits_r_without_covariates(tmp_path, capsys):
    path = write_csv(TABLES["balanced, 12 groups"], tmp_path / "t.csv")
    assert main(["stats", "lmm", "--table", path, "--outcome", "y", "--covariates", "", "--engine", "r",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["anova"]["den_df"] == pytest.approx(22.0, rel=1e-6)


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


@pytest.mark.parametrize("factor_covariates, message", [
    (("condition",), "the factor 'condition' cannot also be a factor covariate"),
    (("position",), "position cannot be both a numeric and a factor covariate"),
    (("order",), "no column 'order'"),
    (("blank",), "the factor covariate 'blank' has empty values"),
])
def test_a_bad_factor_covariate_is_a_one_line_error(factor_covariates, message):
    table = {**TABLES["balanced, 12 groups"], "blank": [""] * 36}
    with pytest.raises(AsqError, match=message):
        fit_lmm(table, "y", factor_covariates=factor_covariates)
