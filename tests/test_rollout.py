import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.rollout import (LearnedReward, best_trajectory, lead_in, read_learned_reward, read_trajectory, time_scale,
                           trajectory_message, write_trajectory)


def test_time_scaling_keeps_every_joint_within_its_share_of_the_limit():
    q = np.cumsum(np.random.default_rng(0).normal(scale=0.1, size=(30, 3)), axis=0)
    limits = np.array([1.0, 2.0, np.inf])
    t = time_scale(q, limits, fraction=0.5)
    speed = np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None]
    assert t[0] == 0 and np.all(speed <= 0.5 * limits + 1e-12)
    assert np.any(np.isclose(speed[:, :2], 0.5 * limits[:2]).any(axis=1))  # as fast as allowed, not slower
    with pytest.raises(AsqError, match="positive velocity limit"):
        time_scale(q, np.array([1.0, 0.0, 1.0]))


def test_times_carry_into_seconds():
    msg = trajectory_message(np.array([0.0, 0.9999999999, 2.5]), np.zeros((3, 1)), ["j"])
    stamps = [p["time_from_start"] for p in msg["points"]]
    assert stamps == [{"sec": 0, "nanosec": 0}, {"sec": 1, "nanosec": 0}, {"sec": 2, "nanosec": 500_000_000}]


def test_best_trajectory_and_formats(tmp_path):
    phi = np.array([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]])
    assert best_trajectory(np.array([1.0, 0.0]), phi) == 1
    t, q = np.array([0.0, 0.5, 1.0]), np.array([[0.0, 1.0], [0.1, 1.1], [0.2, 1.3]])
    for suffix in (".csv", ".json"):
        write_trajectory(tmp_path / f"r{suffix}", t, q, ["a", "b"])
        back_t, back_q, names = read_trajectory(tmp_path / f"r{suffix}")
        assert names == ("a", "b") and np.allclose(back_t, t) and np.allclose(back_q, q)
    with pytest.raises(AsqError, match="must end in .csv, .json, .mcap"):
        write_trajectory(tmp_path / "r.txt", t, q, ["a", "b"])


def test_the_lead_in_moves_straight_and_turns_continuous_joints_the_short_way():
    start = np.array([0.0, 3.0])
    q = np.array([[1.0, -3.0], [1.5, -2.5]])  # joint 2 continuous: -3 is 2π - 6 ≈ 0.28 rad on from 3
    path = lead_in(start, q, np.array([False, True]), steps=4)
    assert path.shape == (6, 2) and np.allclose(path[0], start)
    assert np.allclose(path[:5, 0], [0.0, 0.25, 0.5, 0.75, 1.0])  # a revolute joint: straight, as given
    steps = np.diff(path[:5, 1])
    assert np.allclose(steps, steps[0]) and 0 < steps[0] < 0.1  # forward by 2π - 6 in all, not back by 6
    assert np.allclose(path[4:, 1], q[:, 1] + 2 * np.pi)  # the trajectory shifted a whole turn, so it joins up
    assert np.allclose(np.mod(path[4:, 1], 2 * np.pi), np.mod(q[:, 1], 2 * np.pi))


def test_a_learned_reward_reads_back_and_ranks_in_its_own_units(tmp_path):
    reward = LearnedReward(("a", "b"), np.array([1.0, -0.5]), np.array([0.0, 10.0]), np.array([2.0, 4.0]),
                           "franka", "franka", "key", "pool", "asq", 5.0, 0.5, ("a",), 10, 3)
    reward.write(tmp_path / "theta.json")
    back = read_learned_reward(tmp_path / "theta.json")
    assert back.to_dict() == reward.to_dict()

    class Pool:
        raw = np.array([[2.0, 14.0], [4.0, 10.0]])
        phi_all = np.zeros((2, 2))

    assert np.allclose(back.phi(Pool(), np.array([1, 0])), [[2.0, 0.0], [1.0, 1.0]])
    (tmp_path / "old.json").write_text('{"features": ["a", "b"], "theta": [1, 2]}')  # no normalisation: the pool's
    assert read_learned_reward(tmp_path / "old.json").phi(Pool(), np.array([0])).tolist() == [[0.0, 0.0]]
    for text, message in (('{"theta": [1]}', "not a theta file"), ('{"features": ["a"], "theta": [1, 2]}',
                          "theta must be 1 finite numbers"),
                          ('{"features": ["a"], "theta": [1], "normalisation": {"low": [0], "span": [0]}}',
                           "1 lows and positive spans")):
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(AsqError, match=message):
            read_learned_reward(tmp_path / "bad.json")
