"""`asq study analyze` on a simulated study: simulate (over HTTP) → export → analyze, and what it must hold."""

import json

import numpy as np
import pytest

pytest.importorskip("fastapi")
from asqrl.cli import main  # noqa: E402
from asqrl.envs import get_environment  # noqa: E402
from asqrl.errors import AsqError  # noqa: E402
from asqrl.study.analysis import StudyData, reward_improvement  # noqa: E402
from asqrl.study.tables import f_text, lmm, mean_over_tasks, p_text  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    from asqrl.study.export import export as write_export
    from asqrl.study.protocol import default_protocol, load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.simulate import simulate
    from asqrl.study.store import Store

    folder = tmp_path_factory.mktemp("study")
    (folder / "study.toml").write_text(default_protocol())
    protocol = load_protocol(folder / "study.toml")
    env = get_environment("franka", pairs=60)
    store = Store(folder / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env)
    with running(app) as url:
        simulate(url, "admin-secret", 12, 0, 60)
        study = app.state.study
        # what Rollout showed (the page's trajectory, which carries no weights), and the reward the server held
        shown = {t.name: {**study.rollout(t.name), "theta": dict(zip(study._pool.names, study.served(t.name).theta))}
                 for t in protocol.tasks}
    write_export(store, folder / "export")
    store.close()
    (folder / "export" / "shown.json").write_text(json.dumps(shown))  # what Rollout showed, for the tests
    return folder / "export"


def test_simulate_export_analyze_writes_the_report(export, tmp_path, capsys):
    out = tmp_path / "analysis"
    assert main(["study", "analyze", "--data", str(export), "--out", str(out), "--repeats", "3", "--pairs", "60",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for name in ("report.md", "analysis.json", "reward_improvement.csv", "reward_improvement.png", "emphasis.png",
                 "features.png", "paths.png"):
        assert (out / name).is_file(), name
    rows = result["reward_improvement"]
    assert len(rows) == 12 * 3 * 2  # participant × condition × experimental task (not the practice task)
    assert {r["task"] for r in rows} == {"human", "laptop"}
    for r in rows:
        assert r["rule"] == (r["weighted"] if r["condition"] == "Explanation" else r["unweighted"])
    rule = result["reward"]["rule"]
    assert rule["n"] == 36 and rule["groups"] == 12 and [e["level"] for e in rule["emmeans"]] == [
        "Unguided", "Rollout", "Explanation"]
    assert len(rule["contrasts"]) == 3 and 0 <= rule["anova"]["p"] <= 1
    paired = result["weighted_vs_unweighted"]["Explanation"]
    assert paired["pairs"]["df"] == 23  # the paper's: 12 participants × 2 tasks, paired
    assert paired["participants"]["df"] == 11  # tasks averaged per participant
    assert sum(result["preference"]["counts"].values()) == 12
    assert result["preference"]["test"]["n"] == 12
    # one task set for every outcome: the practice task is in none of them
    assert result["tasks"] == ["human", "laptop"] and not result["practice_included"]
    assert all(sum(c.values()) == 12 * 2 for c in result["emphasis"].values())
    assert {c["task"] for c in result["demonstrations"]["cells"]} == {"human", "laptop"}
    assert result["baseline"] == "served" and result["position"] == "numeric"
    assert set(result["workload"]) == {"raw_tlx", "mental", "physical", "temporal", "performance", "effort",
                                       "frustration"}
    assert "error" in result["duration"]  # simulated demonstrations all last 4 s: said, not a crash
    report = (out / "report.md").read_text()
    anova = rule["anova"]
    assert f_text(anova) in report and f_text(anova).startswith(f"F(2, {anova['den_df']:.2f}".rstrip("0").rstrip("."))
    assert f_text({"num_df": 2, "den_df": 22.0, "F": 14.941, "p": 0.0001}) == "F(2, 22) = 14.94, p < .001"
    assert f_text({"num_df": 2, "den_df": 21.374, "F": 1.5, "p": 0.2466}) == "F(2, 21.37) = 1.50, p = .247"
    assert "![reward improvement](reward_improvement.png)" in report and "χ²(2, N = 12)" in report
    # the paper beside this study: every claim a row, the paper's number and ours from the same data
    claims = {r["claim"]: r for r in result["paper"]}
    h1 = claims["H1: condition on reward improvement (the paper's rule)"]
    assert h1["paper"] == "F(2, 22) = 14.94, p < .001" and h1["ours"].startswith(f_text(anova))
    assert ("singular fit" in h1["ours"]) == (rule["variance"]["group"] == 0)
    preference = claims["H3: preference (exact p over outcomes ordered by χ², as the paper's .616 is)"]
    assert preference["paper"].endswith("χ² = 1.50, p = .616")
    test = result["preference"]["test"]
    assert f"χ² = {test['chi2']:.2f}, {p_text(test['p_chi2'])} (ordered by probability: {p_text(test['p'])})" in (
        preference["ours"])
    assert "t(23)" in claims["Explanation, weighted against unweighted (the paper's test, over participant × task "
                             "pairs)"]["ours"]
    assert "t(11)" in claims["Explanation, weighted against unweighted (tasks averaged per participant, df = N − 1)"][
        "ours"]
    assert len(claims) == 18
    for row in result["paper"]:
        assert f"| {row['claim']} | {row['paper']} | {row['ours']} |" in report
    assert ("`outcome ~ condition + position + (1 | participant), position numeric (1, 2, …: the place in the order), "
            "REML`") in report
    assert "Environment franka, its pool of 600 trajectories (60 start-goal pairs" in report
    assert "the practice task excluded" in report and "the one Rollout showed" in report


def test_the_served_baseline_is_what_rollout_showed(export):
    """served.json holds each task's reward as the server held it: the θ whose best trajectory Rollout showed
    (the trajectory is the pool's best under it), learned from the initial demonstrations the one shared
    function draws."""
    from asqrl.study.baseline import served_reward

    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    shown = json.loads((export / "shown.json").read_text())
    served = data.served_rewards(pool)
    assert set(served) == {t.name for t in data.protocol.tasks}
    for task in data.protocol.tasks:
        s = served[task.name]
        assert np.allclose([shown[task.name]["theta"][f] for f in pool.names], s.theta, atol=1e-12)
        again = served_reward(data.protocol, env, pool, task)
        assert np.array_equal(again.rows, s.rows) and np.allclose(again.theta, s.theta, atol=1e-12)
        best = int(np.argmax(pool.phi_all @ s.theta))
        assert np.allclose(np.asarray(shown[task.name]["q"])[-1], pool.info["q"][best][-1], atol=1e-6)
    assert data.served["pool"]["pairs"] == 60 and data.served["seed"] == data.protocol.seed


def test_a_pool_other_than_the_servers_is_refused_with_its_fix(export, tmp_path, capsys):
    code = main(["study", "analyze", "--data", str(export), "--out", str(tmp_path / "a"), "--repeats", "1",
                 "--pairs", "40"])
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1
    assert "served.json was learned on another pool" in err and "give --pairs 60, or --baseline resampled" in err
    assert not (tmp_path / "a").exists()  # nothing half-written
    # an export without served.json (an older asqrl's) needs --baseline resampled, and says so
    import shutil

    old = tmp_path / "old"
    shutil.copytree(export, old)
    (old / "served.json").unlink()
    assert main(["study", "analyze", "--data", str(old), "--out", str(tmp_path / "b"), "--repeats", "1",
                 "--pairs", "60"]) != 0
    assert "no served.json" in capsys.readouterr().err


def test_the_options_change_what_they_say(export, tmp_path, capsys):
    """--position, --baseline resampled and --include-practice: each changes the model, baseline or tasks, and
    the report says which."""
    out = tmp_path / "b"
    assert main(["study", "analyze", "--data", str(export), "--out", str(out), "--repeats", "1", "--pairs", "60",
                 "--position", "none", "--baseline", "resampled", "--include-practice", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["tasks"] == ["familiarisation", "human", "laptop"] and result["practice_included"]
    assert {r["task"] for r in result["reward_improvement"]} == {"familiarisation", "human", "laptop"}
    assert all(sum(c.values()) == 12 * 3 for c in result["emphasis"].values())
    assert result["model"] == "outcome ~ condition + (1 | participant), REML"
    assert result["baseline"] == "resampled" and "served" not in result
    report = (out / "report.md").read_text()
    assert "(no position term)" in report and "practice task included" in report and "freshly drawn" in report


def test_repeats_change_only_what_they_should(export):
    """More repeats move the medians, not the rows; the same seed gives the same numbers."""
    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    for baseline, sample_set in (("served", 100), ("resampled", 2000)):  # what varies: the sample set; the draw
        a = reward_improvement(data, env, pool, repeats=2, seed=1, sample_set=sample_set, baseline=baseline)
        b = reward_improvement(data, env, pool, repeats=2, seed=1, sample_set=sample_set, baseline=baseline)
        assert a == b
        # another seed draws another sample set (or initial demonstrations); on this 600-trajectory pool two draws
        # can still give the same top-20 rewards (the pool, and so which, depends on the CPU's BLAS kernels), so
        # among a few other seeds at least one must move a median
        others = [reward_improvement(data, env, pool, repeats=2, seed=s, sample_set=sample_set, baseline=baseline)
                  for s in (2, 3, 4)]
        for c in others:
            assert [(r["participant"], r["task"]) for r in c] == [(r["participant"], r["task"]) for r in a]
        assert any(x["weighted"] != y["weighted"] for c in others for x, y in zip(a, c)), baseline
    # the served baseline with the whole training split as the sample set (this small pool's 360 < 2000): nothing
    # varies between repeats, and the seed changes nothing
    a, c = (reward_improvement(data, env, pool, repeats=2, seed=s) for s in (1, 2))
    assert a == c


def test_repeats_learned_in_parallel_are_the_same(export, tmp_path, capsys):
    """--jobs spreads the repeats over worker processes; their draws are made first, so nothing moves."""
    from asqrl.experiments.executors import LocalProcesses

    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    for baseline in ("served", "resampled"):
        alone = reward_improvement(data, env, pool, repeats=5, seed=2, sample_set=100, baseline=baseline)
        assert reward_improvement(data, env, pool, repeats=5, seed=2, sample_set=100, baseline=baseline,
                                  executor=LocalProcesses(2)) == alone
    results = []
    for jobs in ("1", "2"):
        assert main(["study", "analyze", "--data", str(export), "--out", str(tmp_path / jobs), "--repeats", "3",
                     "--pairs", "60", "--samples", "100", "--jobs", jobs, "--json"]) == 0
        results.append(json.loads(capsys.readouterr().out)["reward_improvement"])
    assert results[0] == results[1]


def test_float32_learns_the_same_improvements_to_rounding(export, tmp_path, capsys):
    """--precision float32 (the command line's default) runs the same analysis on the float32 engine: every
    cell's improvement stays within a thousandth of float64's (on this small pool a top-20 set rarely changes),
    and analysis.json says which."""
    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    exact = reward_improvement(data, env, pool, repeats=2, seed=1, sample_set=100)
    fast = reward_improvement(data, env, pool, repeats=2, seed=1, sample_set=100, precision="float32")
    assert [(r["participant"], r["task"]) for r in fast] == [(r["participant"], r["task"]) for r in exact]
    moved = [abs(x[c] - y[c]) for x, y in zip(exact, fast) for c in ("weighted", "unweighted")]
    assert max(moved) < 1e-3, max(moved)
    with pytest.raises(AsqError, match="precision must be float64 or float32"):
        reward_improvement(data, env, pool, repeats=1, precision="float16")
    for option, precision in (([], "float32"), (["--precision", "float64"], "float64")):  # float32 by default
        assert main(["study", "analyze", "--data", str(export), "--out", str(tmp_path / precision), "--repeats", "1",
                     "--pairs", "60", "--json", *option]) == 0
        assert json.loads(capsys.readouterr().out)["precision"] == precision


@pytest.mark.parametrize("baseline", ["served", "resampled"])
def test_one_cell_against_plain_learning(export, baseline):
    """The batched engine's improvement for one cell equals learning that cell alone with fit(), from the served
    reward (the server's initial demonstrations and θ) or from a fresh draw learned alike."""
    from asqrl.evaluation import normalized_reward
    from asqrl.irl import WeightedMaxEntIRL
    from asqrl.study.baseline import initial_demonstrations
    from asqrl.weighting import Rationality, demonstration_rationalities

    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    rows = reward_improvement(data, env, pool, repeats=1, seed=0, sample_set=10**9,  # the whole training split
                              baseline=baseline)
    cell = rows[0]
    own = [d for d in data.demonstrations if int(d["participant"]) == cell["participant"]
           and d["condition"] == cell["condition"] and d["task"] == cell["task"]]
    own_phi = pool.normalize(np.array([[float(d[f]) for f in pool.names] for d in own]))
    task = data.protocol.task(cell["task"])
    learner = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr)

    def score(phi, beta):
        theta = learner.fit(phi, beta, pool.phi("train")).theta_
        return normalized_reward(theta, pool.phi("test"), env.theta_star)

    if baseline == "served":
        served = json.loads((export / "served.json").read_text())["tasks"][task.name]
        init = pool.phi_all[served["initial_rows"]]
        alone = served["normalised_reward"]
        assert alone == pytest.approx(normalized_reward(np.array(served["theta"]), pool.phi("test"), env.theta_star))
    else:
        initial = initial_demonstrations(data.protocol, env, pool, task, np.random.default_rng(
            [data.protocol.seed, 0, data.protocol.tasks.index(task), 0]))
        init = pool.phi_all[initial]
        alone = score(init, np.ones((len(init), len(pool.names))))  # the current reward: plain MaxEnt IRL
    for weights, column in (("asq", "weighted"), ("uniform", "unweighted")):
        with_own = score(np.vstack([init, own_phi]), demonstration_rationalities(
            pool.names, len(init), len(own_phi), (task.underspecified,), Rationality(), weights))
        assert cell[column] == pytest.approx(with_own - alone, abs=1e-9)


def test_both_paired_tests_against_scipy(export):
    """The paper's paired t over participant × task, and the per-participant one (tasks averaged, df N − 1)."""
    from scipy import stats

    from asqrl.study.analysis import paired_tests

    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    rows = [r for r in reward_improvement(data, env, env.make_pool(), repeats=1) if r["condition"] == "Explanation"]
    tests = paired_tests(rows, ("Explanation",))["Explanation"]
    w, u = [r["weighted"] for r in rows], [r["unweighted"] for r in rows]
    assert tests["pairs"]["t"] == pytest.approx(stats.ttest_rel(w, u).statistic) and tests["pairs"]["n"] == 24
    people = sorted({r["participant"] for r in rows})
    pw = [np.mean([r["weighted"] for r in rows if r["participant"] == p]) for p in people]
    pu = [np.mean([r["unweighted"] for r in rows if r["participant"] == p]) for p in people]
    expected = stats.ttest_rel(pw, pu)
    assert tests["participants"]["t"] == pytest.approx(expected.statistic)
    assert tests["participants"]["p"] == pytest.approx(expected.pvalue) and tests["participants"]["df"] == 11


@pytest.fixture(scope="module")
def rule_table(export):
    """The simulated study's rule improvements (2 repeats), participant × condition means, and the conditions:
    learned once for the three specifications of position, which all fit this one table."""
    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    rows = reward_improvement(data, env, env.make_pool(), repeats=2)
    return mean_over_tasks(rows, "rule"), data.protocol.condition_names


@pytest.mark.parametrize("position", ["numeric", "factor", "none"])
def test_python_and_r_agree_on_the_studys_models(export, position, request):
    from asqrl.stats.r_engine import r_available

    if not r_available():
        pytest.skip("R with lme4, lmerTest and emmeans is not installed")
    table, levels = request.getfixturevalue("rule_table")
    py, r = lmm(table, "rule", levels, "python", position), lmm(table, "rule", levels, "r", position)
    if py["variance"]["group"] == 0:  # a singular fit (the simulated people are alike): the residual df n − p
        assert py["anova"]["den_df"] == pytest.approx({"numeric": 32, "factor": 31, "none": 33}[position])
    # The simulated study differs from run to run (participants consent in the order their threads get there),
    # and some draws put the participant variance just off zero, where lme4's optimiser stops within its own
    # tolerance of the optimum (seen: σ_b² 2.2724e-6 against our 2.2738e-6). There the engines may differ by
    # more than 1e-6, and the one with the lower REML criterion is the better fit: it must be ours.
    from asqrl.stats.mixed import RandomIntercept, design

    model = RandomIntercept(design(table, "rule", "participant", "condition",
                                   ("position",) if position == "numeric" else (), levels,
                                   factor_covariates=("position",) if position == "factor" else ()))
    ratio_r = r["variance"]["group"] / r["variance"]["residual"]
    assert model._profile(model.lam)[0] <= model._profile(ratio_r)[0] + 1e-9
    agree = abs(model.lam - ratio_r) <= 1e-4 * max(model.lam, 1e-8)  # the same optimum, to lme4's tolerance
    rel = 1e-6 if agree else 1e-3
    for key in ("F", "num_df", "den_df"):
        assert py["anova"][key] == pytest.approx(r["anova"][key], rel=rel)
    # A small p moves many times faster than F and the degrees of freedom it comes from
    # (R's Satterthwaite derivative is numerical, and BLAS differs between machines), so p
    # is compared on the log scale, where the same 1e-6 means the same agreement.
    assert np.log(py["anova"]["p"]) == pytest.approx(np.log(r["anova"]["p"]), rel=rel)
    for a, b in zip(py["contrasts"], r["contrasts"]):
        assert a["contrast"] == b["contrast"]
        # Tukey's p comes from the studentized range's tail, which R's ptukey and scipy each
        # integrate numerically to an absolute accuracy; far out in the tail only that is shared.
        assert a["p"] == pytest.approx(b["p"], rel=rel, abs=1e-9)


def test_bad_folders_are_one_line_errors(tmp_path, capsys, export):
    assert main(["study", "analyze", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) != 0
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["study", "analyze", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err
    assert "study.toml" in err and err.count("\n") == 1
