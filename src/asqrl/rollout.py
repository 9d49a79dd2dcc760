"""Learned behaviour out: the best trajectory under a learned reward, timed for a real controller.

:func:`best_trajectory` ranks candidate trajectories by the learned reward θᵀφ
(φ normalised as for learning). :func:`time_scale` gives its waypoints times such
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
from pathlib import Path

import numpy as np

from .errors import AsqError
from .files import atomic_path, atomic_write

FORMATS = (".csv", ".json", ".mcap")
SPEED_FRACTION = 0.5  # of each joint's velocity limit
TOPIC = "/joint_trajectory"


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
        raise AsqError(f"--out must end in {', '.join(FORMATS)}, got {str(path)!r}")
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
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
        data = np.array(rows[1:], dtype=float)
        return data[:, 0], data[:, 1:], tuple(rows[0][1:])
    if path.suffix == ".json":
        msg = json.loads(path.read_text())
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
