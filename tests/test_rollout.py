import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.rollout import best_trajectory, read_trajectory, time_scale, trajectory_message, write_trajectory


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
