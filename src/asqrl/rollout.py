"""Learned behaviour out: the best trajectory under a learned reward, timed for a real controller.

:class:`LearnedReward` is ``asq learn``'s theta file: θ over named features, the
normalisation it was learned in, and the scene it was learned in;
:func:`read_learned_reward` reads and checks one. :func:`rows_to_target` and
:func:`rows_near` are a pool's candidates (to a named target, or ending near a
point); :func:`best_trajectory` ranks candidate trajectories by the learned reward θᵀφ
(φ normalised as for learning, :meth:`LearnedReward.phi`); :func:`lead_in`
prepends a straight move from the arm's current pose. :func:`time_scale` gives its waypoints times such
that on every segment, moving at constant speed, no joint exceeds a fraction of its
velocity limit. :func:`write_trajectory` writes timed joint positions as

* CSV: ``t`` and one column per joint;
* JSON in the shape of ``trajectory_msgs/JointTrajectory`` (``joint_names``,
  ``points`` with ``positions``, ``velocities`` and ``time_from_start``);
* MCAP: a ROS 2 bag file holding one ``trajectory_msgs/msg/JointTrajectory`` on
  ``/joint_trajectory`` (through ``rosbags``),

so a lab can hand it to its controller (franky, MoveIt, ros2_control's joint
trajectory controller). Files are written atomically.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import AsqError
from .files import atomic_path, atomic_write, read_mapping
from .tolerances import GOAL_TOLERANCE

FORMATS = (".csv", ".json", ".mcap")
SPEED_FRACTION = 0.5  # of each joint's velocity limit
TOPIC = "/joint_trajectory"
LEAD_IN_STEPS = 10  # waypoints of the straight move from the current pose


@dataclass(frozen=True)
class LearnedReward:
    """A reward learned from recorded demonstrations, as ``asq learn`` writes it (theta.json).

    ``low``/``span`` are the normalisation the features had when θ was learned (None in a file that does not
    say: then the pool's own); ``scene_key`` is the scene it was learned in (None: a file that does not say);
    the rest records how it was learned."""

    features: tuple[str, ...]
    theta: np.ndarray
    low: np.ndarray | None = None
    span: np.ndarray | None = None
    env: str = ""
    made_with: str = ""
    scene_key: str | None = None
    pool: str = ""
    weights: str = ""
    beta_high: float | None = None
    beta_low: float | None = None
    asked: tuple[str, ...] = ()
    initial_demonstrations: int = 0
    targeted_demonstrations: int = 0

    def to_dict(self) -> dict:
        """The theta file's contents (JSON-ready)."""
        record = {"env": self.env, "made_with": self.made_with, "scene_key": self.scene_key, "pool": self.pool,
                  "features": list(self.features), "theta": self.theta.tolist(), "weights": self.weights,
                  "beta_high": self.beta_high, "beta_low": self.beta_low, "asked": list(self.asked),
                  "initial_demonstrations": self.initial_demonstrations,
                  "targeted_demonstrations": self.targeted_demonstrations}
        if self.low is not None and self.span is not None:
            record["normalisation"] = {"low": self.low.tolist(), "span": self.span.tolist()}
        return record

    def write(self, path: str | os.PathLike[str]) -> None:
        atomic_write(path, lambda f: json.dump(self.to_dict(), f, indent=1))

    def phi(self, pool: Any, rows: np.ndarray) -> np.ndarray:
        """Normalised features of ``pool``'s ``rows`` in the units θ was learned in, whatever this pool's range."""
        if self.low is None or self.span is None:
            return pool.phi_all[rows]
        return (pool.raw[rows] - self.low) / self.span


def read_learned_reward(path: str | os.PathLike[str]) -> LearnedReward:
    """Read a theta file; a one-line error for one that is not, or whose θ or normalisation is malformed."""
    record = read_mapping(path, f"theta file {str(path)!r}")
    if not isinstance(record, dict) or "theta" not in record or not isinstance(record.get("features"), list):
        raise AsqError(f"{path} is not a theta file (from `asq learn`)")
    features = tuple(map(str, record["features"]))
    try:
        theta = np.asarray(record["theta"], dtype=float)
    except (TypeError, ValueError):
        theta = np.full(0, np.nan)
    if theta.shape != (len(features),) or not np.all(np.isfinite(theta)):
        raise AsqError(f"{path}: theta must be {len(features)} finite numbers")
    low = span = None
    scale = record.get("normalisation")
    if isinstance(scale, dict):
        try:
            low, span = np.asarray(scale["low"], dtype=float), np.asarray(scale["span"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise AsqError(f"{path}: its normalisation must hold low and span") from None
        if low.shape != theta.shape or span.shape != theta.shape or not np.all(span > 0):
            raise AsqError(f"{path}: its normalisation must hold {len(theta)} lows and positive spans")
    key = record.get("scene_key")
    return LearnedReward(features, theta, low, span, str(record.get("env", "")), str(record.get("made_with", "")),
                         None if key is None else str(key), str(record.get("pool", "")),
                         str(record.get("weights", "")), record.get("beta_high"), record.get("beta_low"),
                         tuple(map(str, record.get("asked", ()))), int(record.get("initial_demonstrations", 0)),
                         int(record.get("targeted_demonstrations", 0)))


def rows_to_target(arm: Any, pool: Any, target: str, name: str) -> np.ndarray:
    """Rows of an arm's ``pool`` that go to the scene's named ``target`` (``name``: the environment's, for
    messages)."""
    named = list(arm.scene.endpoints.targets)
    if not named:
        raise AsqError(f"{name}'s goals are sampled, not named: choose by a goal point")
    if target not in named:
        raise AsqError(f"unknown target {target!r}; {name}'s targets: {', '.join(named)}")
    return np.flatnonzero(np.asarray(pool.info["target"]) == target)


def rows_near(arm: Any, pool: Any, goal: np.ndarray, tolerance: float = GOAL_TOLERANCE) -> np.ndarray:
    """Rows of an arm's ``pool`` whose tool ends within ``tolerance`` m of ``goal`` (x, y, z in the base frame);
    a one-line error naming the nearest end when none does."""
    if not tolerance > 0:
        raise AsqError(f"the goal tolerance must be a positive number of metres, got {tolerance}")
    ends = arm.ends(pool.info["q"])[:, 1]
    gap = np.linalg.norm(ends - np.asarray(goal, dtype=float), axis=1)
    rows = np.flatnonzero(gap <= tolerance)
    if not len(rows):
        near = int(np.argmin(gap))
        raise AsqError(f"no pool trajectory ends within {tolerance:g} m of "
                       f"({', '.join(f'{v:g}' for v in goal)}); the nearest ends {gap[near]:.3f} m away, at "
                       f"({', '.join(f'{v:.3f}' for v in ends[near])})")
    return rows


def lead_in(start: np.ndarray, q: np.ndarray, continuous: np.ndarray, steps: int = LEAD_IN_STEPS) -> np.ndarray:
    """``q`` (T, dof) preceded by a straight move in joint space from the pose ``start`` (dof,), in ``steps``
    waypoints. Continuous joints (a boolean mask) turn the short way, and ``q`` is shifted by whole turns on them
    so that the path joins up."""
    start, q = np.asarray(start, dtype=float), np.asarray(q, dtype=float)
    delta = np.where(continuous, np.mod(q[0] - start + np.pi, 2 * np.pi) - np.pi, q[0] - start)
    lead = start + np.linspace(0.0, 1.0, steps + 1)[:-1, None] * delta
    turns = np.where(continuous, start + delta - q[0], 0.0)
    return np.concatenate([lead, q + turns])


def best_trajectory(theta: np.ndarray, phi: np.ndarray) -> int:
    """Row of ``phi`` (candidates × features, normalised) with the highest learned reward (first on ties)."""
    phi = np.asarray(phi, dtype=float)
    if phi.ndim != 2 or len(phi) == 0:
        raise AsqError("no candidate trajectories to choose from")
    return int(np.argmax(phi @ np.asarray(theta, dtype=float)))


def time_scale(q: np.ndarray, velocity: np.ndarray, fraction: float = SPEED_FRACTION,
               min_segment: float = 0.01) -> np.ndarray:
    """Times (T,) from 0 for waypoints (T, dof): each segment lasts long enough for every joint's speed limit."""
    q = np.asarray(q, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    if not 0 < fraction <= 1:
        raise AsqError(f"the speed fraction must be in (0, 1], got {fraction}")
    if np.any(~(velocity > 0)):
        raise AsqError("every joint needs a positive velocity limit to time a trajectory")
    allowed = np.where(np.isfinite(velocity), fraction * velocity, np.inf)
    need = np.max(np.abs(np.diff(q, axis=0)) / allowed, axis=1)
    return np.concatenate([[0.0], np.cumsum(np.maximum(need, min_segment))])


def velocities(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Waypoint velocities for the controller: central differences, zero at both ends."""
    v = np.zeros_like(q)
    if len(t) > 2:
        v[1:-1] = (q[2:] - q[:-2]) / (t[2:] - t[:-2])[:, None]
    return v


def trajectory_message(t: np.ndarray, q: np.ndarray, joint_names: Sequence[str]) -> dict:
    """The ``trajectory_msgs/JointTrajectory`` fields as plain data."""
    v = velocities(t, q)
    points = []
    for time, pos, vel in zip(t, q, v):
        sec, nanosec = divmod(int(round(time * 1e9)), 10**9)
        points.append({"positions": pos.tolist(), "velocities": vel.tolist(),
                       "time_from_start": {"sec": sec, "nanosec": nanosec}})
    return {"joint_names": list(joint_names), "points": points}


def write_trajectory(path: str | os.PathLike[str], t: np.ndarray, q: np.ndarray, joint_names: Sequence[str]) -> Path:
    """Write timed joint positions as CSV, JSON or MCAP, by the file's suffix."""
    path = Path(path)
    if path.suffix not in FORMATS:
        raise AsqError(f"a trajectory file must end in {', '.join(FORMATS)}, got {str(path)!r}")
    if path.suffix == ".csv":
        def write(handle) -> None:
            out = csv.writer(handle, lineterminator="\n")
            out.writerow(["t", *joint_names])
            out.writerows([[f"{time:.9f}", *(f"{x:.12g}" for x in row)] for time, row in zip(t, q)])

        atomic_write(path, write)
    elif path.suffix == ".json":
        atomic_write(path, lambda f: json.dump(trajectory_message(t, q, joint_names), f, indent=1))
    else:
        _write_mcap(path, t, q, joint_names)
    return path


def _write_mcap(path: Path, t: np.ndarray, q: np.ndarray, joint_names: Sequence[str]) -> None:
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise AsqError("writing MCAP needs rosbags: pip install 'asqrl[ros]'") from None
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    message = trajectory_message(t, q, joint_names)
    duration = types["builtin_interfaces/msg/Duration"]
    point = types["trajectory_msgs/msg/JointTrajectoryPoint"]
    empty = np.zeros(0)
    msg = types["trajectory_msgs/msg/JointTrajectory"](
        header=types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
        joint_names=list(joint_names),
        points=[point(positions=np.array(p["positions"]), velocities=np.array(p["velocities"]), accelerations=empty,
                      effort=empty, time_from_start=duration(**p["time_from_start"])) for p in message["points"]])
    typename = "trajectory_msgs/msg/JointTrajectory"
    with tempfile.TemporaryDirectory(dir=path.parent if path.parent.exists() else None) as scratch:
        bag = Path(scratch) / "bag"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            connection = writer.add_connection(TOPIC, typename, typestore=store)
            writer.write(connection, 0, store.serialize_cdr(msg, typename))
        produced = next(bag.glob("*.mcap"))
        with atomic_path(path) as tmp:
            shutil.copyfile(produced, tmp)


def read_trajectory(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Read back what :func:`write_trajectory` wrote: times, positions and joint names."""
    path = Path(path)
    if path.suffix == ".csv":
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
        data = np.array(rows[1:], dtype=float)
        return data[:, 0], data[:, 1:], tuple(rows[0][1:])
    if path.suffix == ".json":
        msg = json.loads(path.read_text(encoding="utf-8"))
        t = np.array([p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in msg["points"]])
        return t, np.array([p["positions"] for p in msg["points"]]), tuple(msg["joint_names"])
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(path) as reader:
        connection, _, raw = next(reader.messages())
        msg = store.deserialize_cdr(raw, connection.msgtype)
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    return t, np.array([p.positions for p in msg.points]), tuple(msg.joint_names)
