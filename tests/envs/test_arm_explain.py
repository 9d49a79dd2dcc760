import json

import numpy as np
import pytest

from asqrl.envs import get_environment
from asqrl.envs.jaco import generate_pool, to_trajectory_pool
from asqrl.explanation import explain, plot_explanation, visual_payload


@pytest.fixture(scope="module")
def jaco8():
    env = get_environment("jaco8")
    return env, to_trajectory_pool(generate_pool(pairs=20, per_pair=5, seed=2), features=8)


def test_waypoint_values_sum_to_the_pools_features_and_paths_are_the_tools(jaco8):
    env, pool = jaco8
    rows = [0, 17, 99]
    for c, name in enumerate(pool.names):
        values = env.explainer.waypoint_values(pool, rows, name)
        assert values.shape == (3, 21)
        assert np.allclose(values.sum(axis=1), pool.raw[rows, c])
    _, tool = env.arm.trajectory_features(pool.info["q"][rows])
    assert np.allclose(env.explainer.path(pool, rows), tool)


def test_regions_follow_the_feature_declarations(jaco8):
    env, pool = jaco8
    laptop = env.explainer.region(pool, 0, "laptop")
    assert laptop.kind == "distance" and laptop.params["radius"] == 0.5 and laptop.params["plane"] == "xy"
    assert laptop.params["centre"] == [0.32, 0.55, 0.0]
    table = env.explainer.region(pool, 0, "table")
    assert table.kind == "height" and table.params["top"] == 0.0 and table.params["band"] == pytest.approx(0.4)
    cup = env.explainer.region(pool, 0, "coffee")
    assert cup.kind == "tilt" and cup.params["axis"] == "x" and cup.params["world"] == [0.0, 0.0, 1.0]
    json.dumps([r.to_dict() for r in (laptop, table, cup)])


@pytest.mark.parametrize("feature", ["laptop", "table", "coffee"])
def test_the_arm_explanation_is_a_fair_pair_drawn_from_above_and_in_3d(jaco8, feature, tmp_path):
    env, pool = jaco8
    theta = np.array([0.5, 0.4, 0.3, 0.2, 0.1, -0.1, 0.05, 0.0])
    e = explain(env, pool, theta, [feature], env.task)
    pair, c = e.counterfactual, pool.names.index(feature)
    assert pool.info["pair"][pair.matters] == pool.info["pair"][pair.ignored]
    assert pool.phi_all[pair.matters, c] >= pool.phi_all[pair.ignored, c]
    assert e.values.sum() == pytest.approx(pool.raw[e.best, c])
    payload = json.loads(json.dumps(visual_payload(env, pool, e)))
    assert np.array(payload["trace"]["points"]).shape == (21, 3)
    assert np.array(payload["pair"]["ignored"]["points"]).shape == (21, 3)
    assert payload["region"]["kind"] == e.region.kind
    if feature == "laptop":
        plot_explanation(env, pool, e, tmp_path / "e.png")
        assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
