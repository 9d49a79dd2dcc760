"""The robot's reward before a participant teaches it: one draw of the initial demonstrations, one served reward,
and a record of it that refuses a pool other than the one it was learned on."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from asqrl.envs import get_environment
from asqrl.errors import AsqError
from asqrl.study import baseline
from asqrl.study.protocol import default_protocol, parse_protocol

STUDY = Path(baseline.__file__).parent


@pytest.fixture(scope="module")
def setting():
    import tomllib

    protocol = parse_protocol(tomllib.loads(default_protocol()))
    env = get_environment("franka", pairs=60)
    return protocol, env, env.make_pool()


def test_the_served_draw_is_the_seeds_and_each_task_neglects_its_feature(setting):
    protocol, env, pool = setting
    human, laptop = protocol.task("human"), protocol.task("laptop")
    a = baseline.initial_demonstrations(protocol, env, pool, human, baseline.served_rng(protocol))
    b = baseline.initial_demonstrations(protocol, env, pool, human, baseline.served_rng(protocol))
    assert np.array_equal(a, b) and len(a) == protocol.initial_demonstrations
    assert set(a) <= set(pool.indices("train").tolist())
    c = baseline.initial_demonstrations(protocol, env, pool, laptop, baseline.served_rng(protocol))
    assert not np.array_equal(a, c)  # the same stream, another neglected feature


def test_the_record_round_trips_and_refuses_what_does_not_match(setting):
    protocol, env, pool = setting
    served = [baseline.served_reward(protocol, env, pool, t) for t in protocol.tasks]
    record = json.loads(json.dumps(baseline.record(protocol, env, pool, served)))
    assert record["pool"] == {"fingerprint": pool.fingerprint(), "trajectories": 600, "pairs": 60}
    assert record["sample_set"] == {"split": "train", "trajectories": len(pool.indices("train"))}
    back = baseline.from_record(record, pool, "served.json")
    for s in served:
        assert np.array_equal(back[s.task].rows, s.rows) and np.allclose(back[s.task].theta, s.theta)
        assert back[s.task].normalised == s.normalised
    other = get_environment("franka", pairs=40).make_pool()
    with pytest.raises(AsqError, match="give --pairs 60, or --baseline resampled"):
        baseline.from_record(record, other, "served.json")
    with pytest.raises(AsqError, match="another version"):
        baseline.from_record({**record, "version": 99}, pool, "served.json")
    with pytest.raises(AsqError, match="not a record of served rewards"):
        baseline.from_record({"version": 1, "pool": record["pool"]}, pool, "served.json")


def _sources() -> dict[str, str]:
    return {p.name: p.read_text() for p in STUDY.rglob("*.py")}


def test_one_place_decides_which_condition_names_the_feature_and_draws_the_initial_demonstrations():
    """"Does this condition name the feature" is Condition.names_feature, and the initial demonstrations are drawn
    only by asqrl.study.baseline: no other study module writes either again."""
    for name, text in _sources().items():
        if name != "protocol.py":
            assert '"{feature}" in' not in text, name
        if name != "baseline.py":
            assert "SimulatedHuman(" not in text, name
            calls = [n for n in ast.walk(ast.parse(text)) if isinstance(n, ast.Call)
                     and getattr(n.func, "attr", getattr(n.func, "id", "")) == "demonstrate"]
            assert not calls, name


def test_the_server_records_what_it_holds_and_says_when_that_changed(setting, tmp_path, caplog):
    from asqrl.study.session import Study
    from asqrl.study.store import Store

    protocol, env, _ = setting
    store = Store(tmp_path / "study.sqlite")
    study = Study(protocol, store, env.arm, env)
    assert not study.ready
    study.prepare()
    assert study.ready
    recorded = json.loads(store.meta("served"))
    assert set(recorded["tasks"]) == {t.name for t in protocol.tasks}
    with caplog.at_level("WARNING", logger="asqrl.study"):
        Study(protocol, store, env.arm, env).prepare()  # served again, the same: nothing to say
    assert not caplog.records
    store.set_meta("served", json.dumps({**recorded, "seed": 99}))  # as if served before with another study file
    with caplog.at_level("WARNING", logger="asqrl.study"):
        Study(protocol, store, env.arm, env).prepare()
    assert "participants until now were shown the earlier ones" in caplog.text
    assert json.loads(store.meta("served")) == recorded
    store.close()
