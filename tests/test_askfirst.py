"""ASQ-AskFirst: one yes/no question per detected feature before any demonstration (opt-in sixth method)."""

from dataclasses import replace

import numpy as np
import pytest

from asqrl.demonstrators import SimulatedHuman
from asqrl.episode import EpisodeConfig, Episodes, answer_stream
from asqrl.errors import AsqError
from asqrl.experiments.results import ASK_FIRST_COLUMNS, COLUMNS, RowLabels, result_rows
from asqrl.features import Feature
from asqrl.irl import WeightedMaxEntIRL
from asqrl.methods import ALL_METHODS, ASK_FIRST, METHODS, make_plan, parse_methods
from asqrl.pool import TrajectoryPool
from asqrl.weighting import Rationality

NAMES = ("laptop", "table", "human", "coffee", "d1", "d2")
THETA = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 0.0])  # d1, d2: distractors
LEVELS = Rationality(high=2.0, low=0.5)


@pytest.fixture(scope="module")
def pool():
    rng = np.random.default_rng(7)
    return TrajectoryPool(rng.random((400, len(NAMES))), [Feature(n) for n in NAMES])


def ask_first(detected, answers, n_extra=4):
    return make_plan(ASK_FIRST, NAMES, detected, ("laptop",), n_extra, np.random.default_rng(0), answers)


def test_one_question_per_detected_feature_and_the_yes_ones_are_asked_for():
    detected = ("d2", "laptop", "d1")
    plan = ask_first(detected, {"laptop": True, "d1": False, "d2": False})
    assert plan.questions == ("laptop", "d1", "d2")  # each detected feature once, in feature order
    assert plan.irrelevant == ("d1", "d2")
    assert plan.requests == (("laptop",),) * 4 and plan.asked(NAMES, 2) == ("laptop",)
    asq = make_plan("ASQ", NAMES, ("laptop",), ("laptop",), 4, np.random.default_rng(0))
    betas = plan.rationalities(NAMES, 3, 2, LEVELS)
    expected = asq.rationalities(NAMES, 3, 2, LEVELS)
    expected[:, 4:] = 0.0  # ASQ's rule for the "yes" set, rationality 0 on every "no" feature
    assert betas.tolist() == expected.tolist()
    with pytest.raises(AsqError, match="needs an answer for every detected feature; none for d2"):
        ask_first(detected, {"laptop": True, "d1": False})


def test_all_no_requests_no_demonstration():
    plan = ask_first(("d1", "d2"), {"d1": False, "d2": False})
    assert plan.requests == () and plan.used(4) == 0 and plan.used(0) == 0
    betas = plan.rationalities(NAMES, 3, 4, LEVELS)
    assert betas.shape == (3, 6)  # only the initial demonstrations
    assert betas.tolist() == [[2.0, 2.0, 2.0, 2.0, 0.0, 0.0]] * 3
    nothing = ask_first((), {})
    assert nothing.questions == () and nothing.requests == ()


def test_truthful_answers_without_error(pool):
    human = SimulatedHuman(pool, THETA, neglected=("laptop",))
    said = human.answer(NAMES, np.random.default_rng(0), error=0.0)
    assert said == {"laptop": True, "table": True, "human": True, "coffee": True, "d1": False, "d2": False}
    assert human.answer(("d2", "human"), np.random.default_rng(1)) == {"d2": False, "human": True}
    with pytest.raises(AsqError, match="probability in \\[0, 1\\]"):
        human.answer(NAMES, np.random.default_rng(0), error=1.5)


def test_the_error_rate_flips_answers_at_about_that_rate(pool):
    human = SimulatedHuman(pool, THETA)
    truth = dict(zip(NAMES, THETA != 0))
    for error in (0.1, 0.3):
        rng = np.random.default_rng(42)
        flips = [said[f] != truth[f] for _ in range(2000) for said in [human.answer(NAMES, rng, error)] for f in NAMES]
        assert abs(np.mean(flips) - error) < 0.015  # 12000 answers: the standard error is below 0.005
    assert all(v != truth[f] for f, v in human.answer(NAMES, np.random.default_rng(0), 1.0).items())


def test_an_answer_does_not_depend_on_which_others_are_asked_and_a_wrong_one_stays_wrong(pool):
    human = SimulatedHuman(pool, THETA)
    stream = lambda: answer_stream(3, ("laptop",))  # noqa: E731
    everything = human.answer(NAMES, stream(), 0.4)
    assert human.answer(("d1",), stream(), 0.4) == {"d1": everything["d1"]}
    low, high = human.answer(NAMES, stream(), 0.2), human.answer(NAMES, stream(), 0.6)
    truth = dict(zip(NAMES, THETA != 0))
    assert all(high[f] != truth[f] for f in NAMES if low[f] != truth[f])


def test_a_no_feature_has_weight_exactly_zero_after_learning(pool):
    """Rationality 0 on a feature in every demonstration: its MaxEnt gradient is 0, so θ_f stays at 0."""
    plan = ask_first(("human", "d1"), {"human": True, "d1": False})
    rows = np.arange(14)
    problem = (pool.phi_all[rows], plan.rationalities(NAMES, 10, 4, LEVELS))
    asq = make_plan("ASQ", NAMES, ("human", "d1"), ("human",), 4, np.random.default_rng(0))
    theta = WeightedMaxEntIRL(n_iter=200, lr=0.05).fit_many(
        [problem, (pool.phi_all[rows], asq.rationalities(NAMES, 10, 4, LEVELS))], pool.phi("train")).theta
    assert theta[0, NAMES.index("d1")] == 0.0
    assert np.all(theta[0, [0, 1, 2, 3, 5]] != 0.0)
    assert theta[1, NAMES.index("d1")] != 0.0  # ASQ learns a weight for the same feature from the same data


@pytest.fixture(scope="module")
def episodes(grid_env, grid_pool, grid_refs):
    return Episodes(grid_pool, grid_refs, grid_env.theta_star, grid_env.beta_ref, Rationality(1.0, 0.1),
                    WeightedMaxEntIRL(grid_env.n_iter, grid_env.lr),
                    EpisodeConfig(n_init=10, n_extra=3, methods=(*METHODS, ASK_FIRST)))


def test_on_grid_a_truthful_yes_is_asq_and_a_wrong_no_fixes_the_weight_at_zero(episodes):
    """Grid has no distractor: every detected feature matters, so error 0 says yes (ASQ's rows) and error 1 no."""
    labels = RowLabels("grid", "test")
    truthful = result_rows(episodes.run(("obstacle",), 0), labels)
    asq = [r for r in truthful if r["method"] == "ASQ"]
    first = [r for r in truthful if r["method"] == ASK_FIRST]
    assert [r["detected"] for r in asq] == ["obstacle"] * 4
    assert [r["normalized_reward"] for r in first] == [r["normalized_reward"] for r in asq]
    assert [(r["questions"], r["demonstrations"], r["irrelevant"]) for r in first] == \
        [(1, n, "none") for n in range(4)]
    assert {(r["questions"], r["irrelevant"]) for r in truthful if r["method"] != ASK_FIRST} == {(0, "")}

    wrong = replace(episodes, answer_error=1.0).run(("obstacle",), 0)
    at = [i for i, run in enumerate(wrong.episode.runs) if run.method == ASK_FIRST]
    assert wrong.episode.plans[ASK_FIRST].irrelevant == ("obstacle",)
    assert {wrong.episode.runs[i].asked for i in at} == {()}
    assert np.all(wrong.theta[at, grid_index(episodes, "obstacle")] == 0.0)
    assert len(wrong.episode.extra[ASK_FIRST]) == 0  # no demonstration requested
    assert len({float(wrong.reward[i]) for i in at}) == 1  # the same reward at every budget: nothing was added


def grid_index(episodes, name):
    return episodes.pool.names.index(name)


def test_adding_ask_first_changes_no_other_methods_rows_or_the_default_table(episodes):
    labels = RowLabels("grid", "test")
    five = replace(episodes, config=replace(episodes.config, methods=METHODS))
    plain = result_rows(five.run(("goal",), 2), labels)
    assert tuple(plain[0]) == COLUMNS  # the default rows have exactly the default columns
    six = result_rows(replace(episodes, answer_error=0.3).run(("goal",), 2), labels)
    assert [{k: v for k, v in r.items() if k not in ASK_FIRST_COLUMNS} for r in six if r["method"] != ASK_FIRST] \
        == plain
    assert EpisodeConfig().methods == METHODS == ("ASQ", "ASQ-Unweighted", "Random-Demo", "Random-Feat", "Oracle")
    assert ASK_FIRST not in METHODS and ALL_METHODS == (*METHODS, ASK_FIRST)


def test_the_answer_error_is_in_the_key_only_when_someone_asks(episodes):
    five = replace(episodes, config=replace(episodes.config, methods=METHODS))
    assert replace(five, answer_error=0.2).key() == five.key()
    assert replace(episodes, answer_error=0.2).key() != episodes.key()
    with pytest.raises(AsqError, match="answer error rate must be a probability"):
        replace(episodes, answer_error=-0.1)


def test_parse_methods():
    assert parse_methods("+ASQ-AskFirst") == (*METHODS, ASK_FIRST)
    assert parse_methods("ASQ-AskFirst, ASQ") == (ASK_FIRST, "ASQ")
    with pytest.raises(AsqError, match="unknown method 'Greedy'; choose from ASQ, ASQ-Unweighted"):
        parse_methods("ASQ,Greedy")
    with pytest.raises(AsqError, match="'ASQ' named twice"):
        parse_methods("+ASQ")
    with pytest.raises(AsqError, match="names no method"):
        parse_methods(",")


def test_the_cli_rejects_an_unknown_method_and_a_bad_error_rate(tmp_path, capsys):
    from asqrl.cli import main

    assert main(["experiment", "--methods", "ASQ,Greedy", "--out", str(tmp_path / "x")]) == 2
    assert "argument --methods: unknown method 'Greedy'" in capsys.readouterr().err
    assert main(["reproduce", "--methods", "+Oracle", "--out", str(tmp_path / "x")]) == 2
    assert "'Oracle' named twice" in capsys.readouterr().err
    assert main(["experiment", "--answer-error", "1.5", "--out", str(tmp_path / "x")]) == 2
    assert "--answer-error: must be a probability between 0 and 1" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_asq_experiment_runs_ask_first_and_records_questions_and_demonstrations(tmp_path, capsys):
    import csv

    from asqrl.cli import main

    out = tmp_path / "g"
    assert main(["experiment", "--env", "grid", "--seeds", "1", "--methods", "ASQ,ASQ-AskFirst",
                 "--answer-error", "0.5", "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == (*COLUMNS, *ASK_FIRST_COLUMNS)
    assert {r["method"] for r in rows} == {"ASQ", ASK_FIRST} and len(rows) == 2 * 2 * 6
    for r in rows:
        if r["method"] == "ASQ":
            assert (r["questions"], r["demonstrations"]) == ("0", r["n_extra"])
        else:  # one question per detected feature; demonstrations only when some answer was yes
            assert int(r["questions"]) == (0 if r["detected"] == "none" else len(r["detected"].split("+")))
            assert r["demonstrations"] == (r["n_extra"] if r["asked"] != "none" else "0")
    summary = (out / "summary.md").read_text()
    questions = np.mean([int(r["questions"]) for r in rows if r["method"] == ASK_FIRST and r["n_extra"] == "0"])
    assert f"| ASQ-AskFirst | 0.00 + {questions:.2f} |" in summary
    assert "wrongly with probability 0.5" in summary


def test_relevance_none_analyses_the_distractors_too(tmp_path, monkeypatch):
    """`asq experiment --relevance none`: every feature reaches the detector; auto filters by the labels."""
    from asqrl.envs.base import Environment
    from asqrl.experiments.experiment import prepare_setting
    from asqrl.relevance.task import RelevanceTask

    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    monkeypatch.delenv("ASQ_LLM_MODEL", raising=False)
    names = ("goal", "obstacle", "lamp")
    raw = np.random.default_rng(3).random((300, 3))
    task = RelevanceTask("reach the goal", names, ("the goal", "the obstacle", "a lamp"),
                         {"goal": 1, "obstacle": 1, "lamp": 0}, "test")
    env = Environment("toy", tuple(Feature(n) for n in names), "reach the goal", np.array([1.0, 1.0, 0.0]), 50.0,
                      50, 0.01, lambda **_: TrajectoryPool(raw, [Feature(n) for n in names]), relevance=task)
    unfiltered = prepare_setting(env, tmp_path / "none", relevance="none")
    assert unfiltered.references.names == names and unfiltered.prior is None
    assert unfiltered.relevance_source == "none"
    filtered = prepare_setting(env, tmp_path / "auto")
    assert filtered.references.names == ("goal", "obstacle") and filtered.relevance_source == "static"
    with pytest.raises(AsqError, match="unknown relevance mode 'some'"):
        prepare_setting(env, tmp_path / "x", relevance="some")


def test_the_reproduction_report_names_the_methods_only_when_they_are_not_the_five():
    from asqrl.experiments.reproduce import _report

    assert "demonstrations, five methods. Detector" in _report({}, [], 1.0, False, 2)
    text = _report({}, [], 1.0, False, 2, methods=(*METHODS, ASK_FIRST), answer_error=0.1)
    assert "methods ASQ, ASQ-Unweighted, Random-Demo, Random-Feat, Oracle, ASQ-AskFirst (ASQ-AskFirst's " \
           "simulated person answers wrongly with probability 0.1)" in text
