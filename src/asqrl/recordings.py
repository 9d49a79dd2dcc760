"""Recorded demonstrations in: joint trajectories from ROS 2 bags, CSV logs and NumPy files.

A :class:`Recording` is timed joint positions, ``t`` (n,) in seconds and ``q``
(n, dof) with the robot's joint names. Readers:

* ROS 2 bags (a bag folder with ``metadata.yaml``, or a single ``.db3`` or
  ``.mcap`` file), ``sensor_msgs/msg/JointState`` on a topic, through the
  pure-Python ``rosbags`` library (no ROS installation). The time of a sample is
  its header stamp (the bag's receive time when the stamp is zero). Joints are
  matched by name; other joints in the messages (a gripper's) are ignored.
* CSV: a header with a time column (``t``, ``time`` or ``time_s``) and one column
  per joint, named like the robot's joints.
* NPZ: arrays ``t`` (n,) and ``q`` (n, dof) in the robot's joint order, optionally
  ``names`` (dof,).

Then :func:`split_at_pauses` cuts a recording into demonstrations where the arm
rests, and :func:`resample` turns each into the environment's number of
waypoints, uniformly in time. Every refusal is an :class:`AsqError` that names
the file and the problem.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AsqError
from .tolerances import LIMIT_TOLERANCE  # noqa: F401  (asqrl.envs.arm.demos takes it from here)

TIME_COLUMNS = ("t", "time", "time_s")
DEFAULT_TOPIC = "/joint_states"
REST_TOLERANCE = 1e-3  # rad (or m): a joint that moves less than this is at rest


@dataclass(frozen=True)
class Recording:
    """Timed joint positions of one recording, in the robot's joint order."""

    t: np.ndarray
    q: np.ndarray
    joint_names: tuple[str, ...]
    source: str

    def __post_init__(self) -> None:
        where = self.source
        if self.q.ndim != 2 or self.q.shape != (len(self.t), len(self.joint_names)):
            raise AsqError(f"{where}: {self.q.shape} joint positions for {len(self.t)} times and "
                           f"{len(self.joint_names)} joints")
        if len(self.t) < 2:
            raise AsqError(f"{where}: {len(self.t)} sample(s); a demonstration needs at least 2")
        if not np.all(np.isfinite(self.t)) or not np.all(np.isfinite(self.q)):
            row = int(np.argwhere(~np.isfinite(np.column_stack([self.t, self.q])))[0, 0])
            raise AsqError(f"{where}: sample {row} has a NaN or infinite value")
        steps = np.diff(self.t)
        if np.any(steps <= 0):
            row = int(np.argmax(steps <= 0)) + 1
            raise AsqError(f"{where}: timestamps are not increasing at sample {row} "
                           f"({self.t[row - 1]:.6f} s, then {self.t[row]:.6f} s)")


_JOINT_SUFFIX = re.compile(r"^(?:[A-Za-z0-9]+_)?(joint_?\d+)$")  # an arm's prefix and jointN: not a finger's


def _same_joint(name: str, recorded: Sequence[str]) -> str:
    """``name`` if recorded, else the one recorded joint of the same ``jointN`` under another arm's prefix
    (``panda_joint3`` for ``fr3_joint3``); nothing else is guessed."""
    if name in recorded:
        return name
    mine = _JOINT_SUFFIX.search(name)
    if mine is None:
        return name
    candidates = [r for r in recorded if (m := _JOINT_SUFFIX.search(r)) and m.group(1) == mine.group(1)]
    return candidates[0] if len(candidates) == 1 else name


def joint_index(names: Sequence[str], wanted: Sequence[str], where: str,
                joint_map: Mapping[str, str] | None = None) -> list[int]:
    """Columns of ``wanted`` joints among recorded ``names``.

    ``joint_map`` renames robot joints to recorded ones; without it a joint recorded
    under another prefix of the same arm (``panda_joint1`` for ``fr3_joint1``) is matched.
    """
    mapped = [joint_map.get(j, j) for j in wanted] if joint_map else [_same_joint(j, names) for j in wanted]
    missing = [m for m in mapped if m not in names]
    if missing:
        raise AsqError(f"{where}: joints missing: {', '.join(missing)} (recorded: {', '.join(names) or 'none'}); "
                       "a joint map renames them (asq demos import --joint-map FILE)")
    return [list(names).index(m) for m in mapped]


def read_bag(path: str | os.PathLike[str], joint_names: Sequence[str], topic: str = DEFAULT_TOPIC,
             joint_map: Mapping[str, str] | None = None) -> Recording:
    """``sensor_msgs/msg/JointState`` messages on ``topic`` of a ROS 2 bag (sqlite3 or MCAP)."""
    try:
        from rosbags.rosbag2 import Reader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise AsqError("reading ROS 2 bags needs rosbags: pip install 'asqrl[ros]'") from None
    path = Path(path)
    where = f"bag {str(path)!r}"
    store = get_typestore(Stores.ROS2_HUMBLE)
    times, rows = [], []
    try:
        with Reader(path) as reader:
            topics = reader.topics
            if topic not in topics:
                raise AsqError(f"{where} has no topic {topic!r}; its topics: {', '.join(sorted(topics)) or 'none'}")
            info = topics[topic]
            if info.msgtype != "sensor_msgs/msg/JointState":
                raise AsqError(f"{where}: topic {topic!r} carries {info.msgtype}, not sensor_msgs/msg/JointState")
            columns, names = None, None
            for connection, stamp_ns, raw in reader.messages(connections=info.connections):
                msg = store.deserialize_cdr(raw, connection.msgtype)
                if names != list(msg.name):
                    names = list(msg.name)
                    columns = joint_index(names, joint_names, where, joint_map)
                position = np.asarray(msg.position, dtype=float)
                if len(position) != len(names):
                    raise AsqError(f"{where}: a message has {len(position)} positions for {len(names)} joints")
                header = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                times.append(header if header > 0 else stamp_ns * 1e-9)
                rows.append(position[columns])
    except AsqError:
        raise
    except FileNotFoundError:
        raise AsqError(f"{where} does not exist") from None
    except Exception as exc:  # rosbags raises its own errors and plain ones for truncated or corrupt files
        raise AsqError(f"{where} cannot be read (truncated or corrupt?): {type(exc).__name__}: {exc}") from None
    if not rows:
        raise AsqError(f"{where}: topic {topic!r} has no messages")
    return Recording(np.asarray(times), np.asarray(rows), tuple(joint_names), str(path))


def read_csv(path: str | os.PathLike[str], joint_names: Sequence[str],
             joint_map: Mapping[str, str] | None = None) -> Recording:
    """A CSV log: a time column (t, time or time_s, in seconds) and one column per joint."""
    path = Path(path)
    where = f"CSV {str(path)!r}"
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            numbered = [(reader.line_num, row) for row in reader if any(cell.strip() for cell in row)]
    except FileNotFoundError:
        raise AsqError(f"{where} does not exist") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise AsqError(f"cannot read {where}: {exc}") from None
    if not header:
        raise AsqError(f"{where} is empty")
    names = [c.strip() for c in header]
    time_col = next((names.index(c) for c in TIME_COLUMNS if c in names), None)
    if time_col is None:
        raise AsqError(f"{where}: no time column (one of {', '.join(TIME_COLUMNS)}) in the header")
    columns = joint_index(names, joint_names, where, joint_map)
    values = np.empty((len(numbered), len(names)))
    for r, (line, row) in enumerate(numbered):
        if len(row) != len(names):
            raise AsqError(f"{where}, line {line}: {len(row)} cells, expected {len(names)}")
        try:
            values[r] = [float(c) for c in row]
        except ValueError:
            raise AsqError(f"{where}, line {line}: a cell is not a number") from None
    return Recording(values[:, time_col], values[:, columns], tuple(joint_names), str(path))


def read_npz(path: str | os.PathLike[str], joint_names: Sequence[str],
             joint_map: Mapping[str, str] | None = None) -> Recording:
    """A NumPy file with ``t`` (n,) and ``q`` (n, dof), and optionally ``names``."""
    path = Path(path)
    where = f"NPZ {str(path)!r}"
    try:
        with np.load(path, allow_pickle=False) as f:
            if "t" not in f.files or "q" not in f.files:
                raise AsqError(f"{where} needs arrays 't' and 'q' (it has {', '.join(f.files) or 'none'})")
            t, q = np.asarray(f["t"], dtype=float), np.asarray(f["q"], dtype=float)
            names = [str(n) for n in f["names"]] if "names" in f.files else None
    except AsqError:
        raise
    except FileNotFoundError:
        raise AsqError(f"{where} does not exist") from None
    except (OSError, ValueError, EOFError) as exc:
        raise AsqError(f"cannot read {where}: {exc}") from None
    if q.ndim != 2:
        raise AsqError(f"{where}: q must be (samples, joints), got shape {q.shape}")
    if names is not None:
        if len(names) != q.shape[1]:
            raise AsqError(f"{where}: {len(names)} names for the {q.shape[1]} columns of q")
        q = q[:, joint_index(names, joint_names, where, joint_map)]
    elif q.shape[1] != len(joint_names):
        raise AsqError(f"{where}: q has {q.shape[1]} columns for the robot's {len(joint_names)} joints "
                       "(add 'names' to map them)")
    if t.ndim != 1 or len(t) != len(q):
        raise AsqError(f"{where}: t must be one time per row of q")
    return Recording(t, q, tuple(joint_names), str(path))


def read_recording(path: str | os.PathLike[str], joint_names: Sequence[str], topic: str = DEFAULT_TOPIC,
                   joint_map: Mapping[str, str] | None = None) -> Recording:
    """Any supported recording, by its kind: a bag folder or ``.db3``/``.mcap`` file, a ``.csv``, a ``.npz``."""
    path = Path(path)
    if not path.exists():
        raise AsqError(f"{str(path)!r} does not exist")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise AsqError(f"{str(path)!r} is a folder but not a ROS 2 bag (it has no metadata.yaml)")
    if path.is_dir() or path.suffix in (".db3", ".mcap"):
        return read_bag(path, joint_names, topic, joint_map)
    if path.suffix == ".csv":
        return read_csv(path, joint_names, joint_map)
    if path.suffix == ".npz":
        return read_npz(path, joint_names, joint_map)
    raise AsqError(f"{str(path)!r}: not a bag (folder, .db3, .mcap), .csv or .npz")


def _resting(t: np.ndarray, q: np.ndarray, gap: float) -> np.ndarray:
    """True for samples inside a window of ``gap`` seconds in which every joint stays within the rest tolerance.

    The window is ``gap`` over the median sampling interval, in samples; each
    joint's range over every window comes from running maxima and minima
    (``scipy.ndimage``), so this is linear in the number of samples.
    """
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    width = max(2, int(np.ceil(gap / np.median(np.diff(t)))) + 1)
    if width > len(t):
        return np.full(len(t), np.ptp(q, axis=0).max() <= REST_TOLERANCE)
    shift = -(width // 2)  # windows that start at each sample: [i, i + width)
    top = maximum_filter1d(q, size=width, axis=0, origin=shift, mode="nearest")
    low = minimum_filter1d(q, size=width, axis=0, origin=shift, mode="nearest")
    starts = np.all(top - low <= REST_TOLERANCE, axis=1)
    starts[len(t) - width + 1:] = False  # windows that would run past the end
    # a sample rests if some window that covers it rests: spread each start over its window
    counts = np.concatenate([[0], np.cumsum(starts)])
    k = np.arange(len(t))
    return counts[k + 1] - counts[np.maximum(k - width + 1, 0)] > 0


def split_at_pauses(recording: Recording, gap: float) -> list[Recording]:
    """Cut where the arm rests for at least ``gap`` seconds, or where no sample arrives for that long.

    A rest is a run of samples in which no joint moves more than
    :data:`REST_TOLERANCE` from the run's first sample. The pieces are what lies
    between rests, each from the last sample of one rest to the first of the next
    (leading and trailing rests are dropped).
    """
    if not gap > 0:
        raise AsqError(f"--split-gap must be a positive number of seconds, got {gap}")
    t, q = recording.t, recording.q
    resting = _resting(t, q, gap)
    change = np.flatnonzero(np.diff(resting.astype(np.int8)))  # last sample before each switch
    edges = [0, *(change + 1), len(t)]
    bounds = []
    for lo, hi in zip(edges, edges[1:]):
        if not resting[lo]:  # a moving run, from the rest sample before it to the rest sample after it
            bounds.append((max(lo - 1, 0), min(hi, len(t) - 1)))
    pieces = []
    for a, b in bounds:
        holes = np.flatnonzero(np.diff(t[a:b + 1]) >= gap)  # the recording paused: cut there too
        edges = [a, *(a + h + 1 for h in holes), b + 1]
        for lo, hi in zip(edges, edges[1:]):
            if hi - lo >= 2 and np.max(np.ptp(q[lo:hi], axis=0)) > REST_TOLERANCE:
                pieces.append(Recording(t[lo:hi], q[lo:hi], recording.joint_names,
                                        f"{recording.source}#{len(pieces) + 1}"))
    if not pieces:
        raise AsqError(f"{recording.source}: the arm never moves")
    return pieces


def resample(recording: Recording, n_waypoints: int) -> np.ndarray:
    """(n_waypoints, dof) joint positions at evenly spaced times from the first sample to the last (linear)."""
    grid = np.linspace(recording.t[0], recording.t[-1], n_waypoints)
    return np.column_stack([np.interp(grid, recording.t, recording.q[:, j]) for j in range(recording.q.shape[1])])
