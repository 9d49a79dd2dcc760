import json
from dataclasses import replace

import numpy as np
import pytest

from asqrl.cli import main
from asqrl.envs import base
from asqrl.envs.grid import environment, make_pool
from asqrl.errors import AsqError
from asqrl.explanation import (Explanation, counterfactual_pair, explain, plot_explanation, visual_payload)
from asqrl.features import Feature
from asqrl.pool import TrajectoryPool
from asqrl.query import COMPLETE_MESSAGE

TASK = "navigate to the goal"


@pytest.fixture(scope="module")
def env():
    return environment()


@pytest.fixture(scope="module")
def pool():
    return make_pool(n_configs=300, per_config=10, seed=3)


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_it_holds_the_papers_sentence_and_the_best_test_trajectory(env, pool):
    theta = np.array([1.0, 0.3])
    e = explain(env, pool, theta, ["obstacle"], TASK)
    assert e.sentence.startswith("I am uncertain how to handle distance to the obstacle.")
    test = pool.indices("test")
    assert e.best in set(test.tolist())
    assert pool.phi_all[e.best] @ theta == pytest.approx((pool.phi_all[test] @ theta).max())
    assert explain(env, pool, theta, ["obstacle"], TASK, split="train").best in set(pool.indices("train").tolist())


@pytest.mark.parametrize("seed", range(5))
def test_the_pair_shares_a_configuration_and_the_feature_never_favours_ignoring_it(env, pool, seed):
    theta = np.random.default_rng(seed).normal(size=2)
    for feature in ("goal", "obstacle"):
        e = explain(env, pool, theta, [feature], TASK)
        pair, c = e.counterfactual, pool.names.index(feature)
        assert pool.info["config"][pair.matters] == pool.info["config"][pair.ignored]
        assert pool.phi_all[pair.matters, c] >= pool.phi_all[pair.ignored, c]
        assert pair.difference == pytest.approx(pool.phi_all[pair.matters, c] - pool.phi_all[pair.ignored, c])
        # each is the best of its configuration under its own weights
        same = np.flatnonzero((pool.info["config"] == pool.info["config"][pair.matters]) & (pool.split == 2))
        high, zero = theta.copy(), theta.copy()
        high[c], zero[c] = pair.weight, 0.0
        assert pool.phi_all[pair.matters] @ high == pytest.approx((pool.phi_all[same] @ high).max())
        assert pool.phi_all[pair.ignored] @ zero == pytest.approx((pool.phi_all[same] @ zero).max())


def test_the_pair_is_the_one_whose_other_features_differ_least():
    # two groups; both pairs differ by 0.5 in feature 0, group 1's also by 0.4 in feature 1
    phi = np.array([[1.0, 0.0], [0.5, 0.1], [1.0, 0.6], [0.5, 1.0]])
    groups = np.array([0, 0, 1, 1])
    theta = np.array([0.0, 0.2])
    m, i = counterfactual_pair(phi, groups, theta, 0, weight=2.0)
    assert (m, i) == (0, 1)
    m, i = counterfactual_pair(phi[[2, 3, 0, 1]], groups, theta, 0, weight=2.0)  # the order does not matter
    assert (m, i) == (2, 3)


def test_waypoint_values_sum_to_the_trajectory_feature(env, pool):
    e = explain(env, pool, np.array([1.0, 0.5]), ["obstacle"], TASK)
    assert e.values.shape == (9,)
    assert e.values.sum() == pytest.approx(pool.raw[e.best, 1])
    assert pool.normalize(pool.raw[e.best])[1] == pytest.approx(pool.phi_all[e.best, 1])
    rows = [e.best, e.counterfactual.matters, e.counterfactual.ignored]
    for feature, c in (("goal", 0), ("obstacle", 1)):
        assert np.allclose(env.explainer.waypoint_values(pool, rows, feature).sum(axis=1), pool.raw[rows, c])


def test_the_region_is_the_cells_next_to_the_object(env, pool):
    e = explain(env, pool, np.array([1.0, 0.5]), ["obstacle"], TASK)
    assert e.region.kind == "cells" and e.region.feature == "obstacle"
    obstacle = pool.info["obstacle"][e.best]
    cells = np.array(e.region.params["cells"])
    assert obstacle.tolist() in cells.tolist()
    assert np.all(np.abs(cells - obstacle).sum(axis=1) <= 1) and 3 <= len(cells) <= 5


def test_dicts_are_json_and_the_payload_has_the_three_paths(env, pool):
    e = explain(env, pool, np.array([0.7, -0.2]), ["goal", "obstacle"], TASK)
    assert e.feature == "goal" and e.others == ("obstacle",)  # the first detected, in column order
    d = json.loads(json.dumps(e.to_dict()))
    assert d["best"] == e.best and d["counterfactual"]["matters"] == e.counterfactual.matters
    assert d["region"]["kind"] == "cells" and len(d["values"]) == 9
    payload = json.loads(json.dumps(visual_payload(env, pool, e)))
    assert payload["label"] == "distance to the goal"
    assert np.array(payload["trace"]["points"]).shape == (9, 3)
    assert payload["trace"]["low"] <= min(payload["trace"]["values"]) <= payload["trace"]["high"]
    assert payload["pair"]["matters"]["label"] == "if distance to the goal mattered"
    assert payload["pair"]["sentence"] == e.counterfactual.sentence


def test_complete_demonstrations_have_no_feature_to_show(env, pool, tmp_path):
    e = explain(env, pool, np.array([1.0, 1.0]), [], TASK)
    assert e.sentence == COMPLETE_MESSAGE and e.feature is None and e.counterfactual is None and e.region is None
    json.dumps(e.to_dict())
    with pytest.raises(AsqError, match="look complete"):
        plot_explanation(env, pool, e, tmp_path / "x.png")
    with pytest.raises(AsqError, match="look complete"):
        visual_payload(env, pool, e)
    assert not (tmp_path / "x.png").exists()
    shown = explain(env, pool, np.array([1.0, 1.0]), [], TASK, feature="obstacle")  # asked for by name
    assert shown.feature == "obstacle" and shown.sentence == COMPLETE_MESSAGE


def test_bad_input_names_the_problem(env, pool):
    with pytest.raises(AsqError, match="unknown feature 'laptop'"):
        explain(env, pool, np.ones(2), ["laptop"], TASK)
    with pytest.raises(AsqError, match="unknown feature 'laptop'"):
        explain(env, pool, np.ones(2), [], TASK, feature="laptop")
    with pytest.raises(AsqError, match="3 weights"):
        explain(env, pool, np.ones(3), ["goal"], TASK)
    with pytest.raises(AsqError, match="weight must be positive"):
        explain(env, pool, np.ones(2), ["goal"], TASK, weight=0.0)


def test_without_an_explainer_there_is_still_a_pair_but_no_picture(tmp_path):
    rng = np.random.default_rng(0)
    pool = TrajectoryPool(rng.random((60, 3)), [Feature("a"), Feature("b"), Feature("c", "the c")])
    e = explain(None, pool, np.array([1.0, 0.5, 0.0]), ["c"], "do it")
    assert isinstance(e, Explanation) and e.values.size == 0 and e.region is None
    assert pool.phi_all[e.counterfactual.matters, 2] >= pool.phi_all[e.counterfactual.ignored, 2]
    with pytest.raises(AsqError, match="cannot draw"):
        plot_explanation(None, pool, e, tmp_path / "x.png")


def test_the_grid_picture_is_a_png(env, pool, tmp_path):
    e = explain(env, pool, np.array([1.0, 0.3]), ["obstacle"], TASK)
    plot_explanation(env, pool, e, tmp_path / "e.png")
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"


def test_the_demo_refuses_a_visual_explanation_it_cannot_draw(capsys, monkeypatch, tmp_path):
    code, _, err = run(capsys, "demo", "--explain", "visual")
    assert code == 2 and "--explain visual draws the explanation into a picture; give --plot FILE.png" in err
    code, _, err = run(capsys, "demo", "--explain", "pictures")
    assert code == 2 and "invalid choice: 'pictures'" in err
    monkeypatch.setitem(base._REGISTRY, "plain", lambda: replace(environment(), name="plain", explainer=None))
    code, _, err = run(capsys, "demo", "--env", "plain", "--explain", "visual", "--plot", str(tmp_path / "x.png"))
    assert code == 2 and "environment 'plain' cannot draw an explanation; use --explain text" in err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.slow
def test_the_demo_draws_the_explanation_and_adds_it_to_json(capsys, tmp_path):
    png = tmp_path / "explain.png"
    code, out, err = run(capsys, "demo", "--neglect", "obstacle", "--explain", "visual", "--plot", str(png))
    assert code == 0, err
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "If distance to the obstacle mattered, I would take another path than if it did not" in out
    assert f"Drew the explanation in {png}" in out
    code, out, err = run(capsys, "demo", "--neglect", "obstacle", "--explain", "--json")
    assert code == 0, err
    data = json.loads(out)["explanation_data"]
    assert data["feature"] == "obstacle" and data["sentence"] == json.loads(out)["explanation"]
