"""`asq study analyze` on a simulated study: simulate (over HTTP) → export → analyze, and what it must hold."""

import json

import numpy as np
import pytest

pytest.importorskip("fastapi")
from asqrl.cli import main  # noqa: E402
from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.analysis import StudyData, _lmm, _mean_over_tasks, f_text, reward_improvement  # noqa: E402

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
    write_export(store, folder / "export")
    store.close()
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
    assert result["weighted_vs_unweighted"]["Explanation"]["df"] == 23  # 12 participants × 2 tasks, paired
    assert sum(result["preference"]["counts"].values()) == 12
    assert result["preference"]["test"]["n"] == 12
    assert all(sum(c.values()) == 12 * 3 for c in result["emphasis"].values())
    assert set(result["workload"]) == {"raw_tlx", "mental", "physical", "temporal", "performance", "effort",
                                       "frustration"}
    assert "error" in result["duration"]  # simulated demonstrations all last 4 s: said, not a crash
    report = (out / "report.md").read_text()
    anova = rule["anova"]
    assert f_text(anova) in report and f_text(anova).startswith(f"F(2, {anova['den_df']:.2f}".rstrip("0").rstrip("."))
    assert f_text({"num_df": 2, "den_df": 22.0, "F": 14.941, "p": 0.0001}) == "F(2, 22) = 14.94, p < .001"
    assert f_text({"num_df": 2, "den_df": 21.374, "F": 1.5, "p": 0.2466}) == "F(2, 21.37) = 1.50, p = .247"
    assert "![reward improvement](reward_improvement.png)" in report and "χ²(2, N = 12)" in report


def test_repeats_change_only_what_they_should(export):
    """More repeats move the medians, not the rows; the same seed gives the same numbers."""
    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    a = reward_improvement(data, env, pool, repeats=2, seed=1)
    b = reward_improvement(data, env, pool, repeats=2, seed=1)
    assert a == b
    c = reward_improvement(data, env, pool, repeats=2, seed=2)
    assert [(r["participant"], r["task"]) for r in c] == [(r["participant"], r["task"]) for r in a]
    assert any(x["weighted"] != y["weighted"] for x, y in zip(a, c))


def test_one_cell_against_plain_learning(export):
    """The batched engine's improvement for one cell equals learning that cell alone with fit()."""
    from asqrl.demonstrators import SimulatedHuman
    from asqrl.evaluation import normalized_reward
    from asqrl.irl import WeightedMaxEntIRL
    from asqrl.weighting import Rationality, demonstration_rationalities

    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    pool = env.make_pool()
    rows = reward_improvement(data, env, pool, repeats=1, seed=0, sample_set=10**9)  # the whole training split
    cell = rows[0]
    own = [d for d in data.demonstrations if int(d["participant"]) == cell["participant"]
           and d["condition"] == cell["condition"] and d["task"] == cell["task"]]
    own_phi = pool.normalize(np.array([[float(d[f]) for f in pool.names] for d in own]))
    task_index = [t.name for t in data.protocol.tasks if not t.practice].index(cell["task"])
    under = next(t.underspecified for t in data.protocol.tasks if t.name == cell["task"])
    initial = SimulatedHuman(pool, env.theta_star, neglected=(under,), beta=env.beta_ref).demonstrate(
        data.protocol.initial_demonstrations, rng=np.random.default_rng([data.protocol.seed, 0, task_index, 0]))
    init = pool.phi_all[initial]
    learner = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr)

    def score(phi, beta):
        theta = learner.fit(phi, beta, pool.phi("train")).theta_
        return normalized_reward(theta, pool.phi("test"), env.theta_star)

    alone = score(init, np.ones((len(init), len(pool.names))))  # the current reward: plain MaxEnt IRL
    for weights, column in (("asq", "weighted"), ("uniform", "unweighted")):
        with_own = score(np.vstack([init, own_phi]), demonstration_rationalities(
            pool.names, len(init), len(own_phi), (under,), Rationality(), weights))
        assert cell[column] == pytest.approx(with_own - alone, abs=1e-9)


def test_python_and_r_agree_on_the_studys_models(export):
    from asqrl.stats.r_engine import r_available

    if not r_available():
        pytest.skip("R with lme4, lmerTest and emmeans is not installed")
    data = StudyData.load(export)
    env = get_environment("franka", pairs=60)
    rows = reward_improvement(data, env, env.make_pool(), repeats=2)
    levels = data.protocol.condition_names
    table = _mean_over_tasks(rows, "rule")
    py, r = _lmm(table, "rule", levels, "python"), _lmm(table, "rule", levels, "r")
    for key in ("F", "num_df", "den_df"):
        assert py["anova"][key] == pytest.approx(r["anova"][key], rel=1e-6)
    # A small p moves many times faster than F and the degrees of freedom it comes from
    # (R's Satterthwaite derivative is numerical, and BLAS differs between machines), so p
    # is compared on the log scale, where the same 1e-6 means the same agreement.
    assert np.log(py["anova"]["p"]) == pytest.approx(np.log(r["anova"]["p"]), rel=1e-6)
    for a, b in zip(py["contrasts"], r["contrasts"]):
        assert a["contrast"] == b["contrast"]
        # Tukey's p comes from the studentized range's tail, which R's ptukey and scipy each
        # integrate numerically to an absolute accuracy; far out in the tail only that is shared.
        assert a["p"] == pytest.approx(b["p"], rel=1e-6, abs=1e-9)


def test_bad_folders_are_one_line_errors(tmp_path, capsys, export):
    assert main(["study", "analyze", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) != 0
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["study", "analyze", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err
    assert "study.toml" in err and err.count("\n") == 1
