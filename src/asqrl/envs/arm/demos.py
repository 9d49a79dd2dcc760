"""Recorded demonstrations of an arm, as the core sees them: resampled joint paths and their features.

:func:`import_demonstrations` reads recordings (:mod:`asqrl.recordings`), cuts them
at pauses if asked, checks every sample against the joint limits, resamples each
demonstration to the pool's 21 waypoints uniformly in time and computes the scene's
features. ``demos.npz`` keeps ``q`` (demonstrations × waypoints × joints),
``features`` (demonstrations × features, before normalisation), ``feature_names``,
``joint_names``, ``source`` (file and piece of each), and the raw samples
(``raw_t``, ``raw_q``, with ``raw_start`` the first raw row of each demonstration).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import AsqError
from ...files import atomic_path, read_mapping
from ...recordings import DEFAULT_TOPIC, Recording, read_recording, resample, split_at_pauses
from .pool import N_WAYPOINTS

LIMIT_TOLERANCE = 1e-6  # rad or m: encoders report a hair beyond a limit the arm sits on


@dataclass
class Demonstrations:
    q: np.ndarray
    features: np.ndarray
    feature_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    source: tuple[str, ...]
    raw_t: np.ndarray
    raw_q: np.ndarray
    raw_start: np.ndarray
    scene_key: str = ""  # the scene and robot they were featurised in (Arm.scene_key)

    def __len__(self) -> int:
        return len(self.q)


def load_joint_map(path: str | os.PathLike[str]) -> dict[str, str]:
    """A joint map file (TOML or JSON): robot joint name → name in the recording."""
    data = read_mapping(path, f"joint map {str(path)!r}")
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise AsqError(f"joint map {str(path)!r} must map robot joint names to recorded names (strings)")
    return dict(data)


def check_limits(arm, recording: Recording) -> None:
    """Refuse a recording whose joints leave their limits, naming the joint and the time."""
    chain = arm.chain
    outside = (recording.q < chain.lower - LIMIT_TOLERANCE) | (recording.q > chain.upper + LIMIT_TOLERANCE)
    if np.any(outside):
        row, col = (int(v) for v in np.argwhere(outside)[0])
        raise AsqError(f"{recording.source}: joint {chain.joint_names[col]} is at {recording.q[row, col]:.4f} at "
                       f"{recording.t[row] - recording.t[0]:.3f} s, outside its limits "
                       f"[{chain.lower[col]:.4f}, {chain.upper[col]:.4f}]")


def import_demonstrations(
    arm,
    paths: Sequence[str | os.PathLike[str]],
    topic: str = DEFAULT_TOPIC,
    joint_map: Mapping[str, str] | None = None,
    split_gap: float | None = None,
) -> Demonstrations:
    """Read, check, cut, resample and featurise recordings; any refusal raises before anything is returned."""
    if not paths:
        raise AsqError("give at least one recording")
    names = arm.chain.joint_names
    pieces: list[Recording] = []
    for path in paths:
        recording = read_recording(path, names, topic, joint_map)
        check_limits(arm, recording)
        pieces.extend(split_at_pauses(recording, split_gap) if split_gap else [recording])
    q = np.stack([resample(p, N_WAYPOINTS) for p in pieces])
    features, _ = arm.trajectory_features(q)
    starts = np.cumsum([0] + [len(p.t) for p in pieces])[:-1]
    return Demonstrations(q, features, arm.names, names, tuple(p.source for p in pieces),
                          np.concatenate([p.t for p in pieces]), np.concatenate([p.q for p in pieces]), starts,
                          arm.scene_key())


def save_demonstrations(demos: Demonstrations, path: str | os.PathLike[str]) -> Path:
    """Write ``demos.npz`` atomically (nothing is left behind if writing fails)."""
    path = Path(path)
    if path.suffix != ".npz":
        raise AsqError(f"--out must be a .npz file, got {str(path)!r}")
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, q=demos.q, features=demos.features, feature_names=np.array(demos.feature_names),
                            joint_names=np.array(demos.joint_names), source=np.array(demos.source),
                            raw_t=demos.raw_t, raw_q=demos.raw_q, raw_start=demos.raw_start,
                            scene_key=np.array(demos.scene_key))
    return path


def load_demonstrations(path: str | os.PathLike[str]) -> Demonstrations:
    """Read a ``demos.npz`` written by :func:`save_demonstrations`."""
    path = Path(path)
    where = f"demonstrations {str(path)!r}"
    if not path.is_file():
        raise AsqError(f"{where} do not exist")
    if path.suffix != ".npz":
        raise AsqError(f"{where}: expected a demos.npz from `asq demos import`")
    try:
        with np.load(path, allow_pickle=False) as f:
            demos = Demonstrations(f["q"], f["features"], tuple(str(n) for n in f["feature_names"]),
                                   tuple(str(n) for n in f["joint_names"]), tuple(str(s) for s in f["source"]),
                                   f["raw_t"], f["raw_q"], f["raw_start"],
                                   str(f["scene_key"]) if "scene_key" in f.files else "")
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise AsqError(f"cannot read {where} (a demos.npz from `asq demos import`?): {exc}") from None
    if demos.q.ndim != 3 or demos.features.shape != (len(demos.q), len(demos.feature_names)) \
            or not np.all(np.isfinite(demos.features)):
        raise AsqError(f"{where} have inconsistent or non-finite arrays")
    return demos
