"""A five-condition study (the paper's three, Visual, Ask-first) end to end: simulate over HTTP → export →
analyze, every analysis cell filled (an ask-first "no" scored as the reward with the feature's weight at 0)."""

import csv
import json

import numpy as np
import pytest

pytest.importorskip("fastapi")
from asqrl.cli import main  # noqa: E402
from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.analysis import StudyData, improvements, reward_improvement  # noqa: E402

FIVE = ("unguided", "rollout", "explanation", "visual", "askfirst")


@pytest.fixture(scope="module")
def env():
    return get_environment("franka", pairs=60)


def test_an_irrelevant_feature_keeps_its_weight_at_zero_and_is_scored(env):
    from asqrl.evaluation import normalized_reward
    from asqrl.irl import WeightedMaxEntIRL

    pool = env.make_pool()
    rows = np.arange(10)
    samples = pool.phi("train")
    feature = "laptop"
    column = pool.names.index(feature)
    cells = {"no": (np.zeros((0, pool.k)), "task", feature, True),
             "yes": (pool.phi_all[[20, 21, 22]], "task", feature)}
    out = improvements(env, pool, cells, {"task": rows}, ("asq", "uniform"), samples)
    beta = np.ones((10, pool.k))
    beta[:, column] = 0.0
    theta = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit(pool.phi_all[rows], beta, samples).theta_
    assert theta[column] == 0.0 and np.all(theta[np.arange(pool.k) != column] != 0)
    plain = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit(pool.phi_all[rows], np.ones(pool.k), samples).theta_
    test = pool.phi("test")
    expected = normalized_reward(theta, test, env.theta_star) - normalized_reward(plain, test, env.theta_star)
    for weights in ("asq", "uniform"):  # no own demonstrations: the weighting changes nothing
        assert out["no", weights] == pytest.approx(expected, abs=1e-9)


@pytest.mark.slow
def test_a_five_condition_study_runs_end_to_end(tmp_path, env, capsys):
    from asqrl.study.export import export
    from asqrl.study.protocol import load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.simulate import simulate
    from asqrl.study.store import Store

    path = tmp_path / "study.toml"
    assert main(["study", "init", "--out", str(path), "--conditions", ",".join(FIVE)]) == 0
    # a forgetful crowd: every other answer to the robot's question wrong, so some tasks end at a "no"
    path.write_text(path.read_text() + "\n[simulation]\nask_error = 0.5\nvisual_identify = 0.7\n")
    text = path.read_text()
    protocol = load_protocol(path)
    assert len(protocol.orders()) == 10
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", text, env)
    with running(app) as url:
        simulate(url, "admin-secret", 10, 0, 60)
    export(store, tmp_path / "export")
    store.close()
    with open(tmp_path / "export" / "answers.csv", newline="") as handle:
        answers = list(csv.DictReader(handle))
    assert len(answers) == 10 * 3 and {a["condition"] for a in answers} == {"Ask-first"}
    noes = {(int(a["participant"]), a["task"]) for a in answers if a["matters"] == "no" and a["task"] != "familiarisation"}
    assert noes  # with ask_error 0.5, some experimental task ends at its question
    with open(tmp_path / "export" / "demonstrations.csv", newline="") as handle:
        demos = list(csv.DictReader(handle))
    asked = {(int(d["participant"]), d["task"]) for d in demos if d["condition"] == "Ask-first"}
    assert not noes & asked  # a "no": no demonstrations of that task
    with open(tmp_path / "export" / "explanations.csv", newline="") as handle:
        shown = list(csv.DictReader(handle))
    # what each condition showed: the robot's sentence where it names the feature, the trace only in Visual
    assert {s["condition"] for s in shown if s["what"] == "text"} == {"Explanation", "Visual", "Ask-first"}
    assert {s["condition"] for s in shown if s["what"] == "trace"} == {"Visual"}
    data = StudyData.load(tmp_path / "export")
    rows = reward_improvement(data, env, env.make_pool(), repeats=2)
    assert len(rows) == 10 * 5 * 2  # every participant × condition × experimental task has a value
    for r in rows:
        if r["condition"] == "Ask-first" and (r["participant"], r["task"]) in noes:
            assert r["weighted"] == r["unweighted"] == r["rule"]
    capsys.readouterr()
    assert main(["study", "analyze", "--data", str(tmp_path / "export"), "--out", str(tmp_path / "analysis"),
                 "--repeats", "2", "--pairs", "60"]) == 0
    said = capsys.readouterr().out
    assert "reward improvement (10 participants, 2 repeats): F(4, " in said
    result = json.loads((tmp_path / "analysis" / "analysis.json").read_text())
    rule = result["reward"]["rule"]
    assert rule["anova"]["num_df"] == 4 and len(rule["emmeans"]) == 5 and len(rule["contrasts"]) == 10
    assert result["naming_conditions"] == ["Explanation", "Visual", "Ask-first"]
    experimental_noes = sum(a["matters"] == "no" and a["task"] != "familiarisation" for a in answers)
    assert result["ask_first"] == {"answers": 10 * 2, "no": experimental_noes, "answers_all_tasks": 10 * 3,
                                   "no_all_tasks": sum(a["matters"] == "no" for a in answers)}
    assert f"Ask-first: {experimental_noes} of the 20 questions on the analysed tasks were answered" in (
        tmp_path / "analysis" / "report.md").read_text()
    assert set(result["weighted_vs_unweighted"]) == {"Explanation", "Visual", "Ask-first"}
    assert result["paper"][0] == {"claim": "Conditions", "paper": "Unguided, Rollout, Explanation",
                                  "ours": "Unguided, Rollout, Explanation, Visual, Ask-first"}
    assert "(Tukey over 5 conditions)" in (tmp_path / "analysis" / "report.md").read_text()
    assert all((tmp_path / "analysis" / f).is_file() for f in result["figures"])
