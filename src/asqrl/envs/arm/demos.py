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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import AsqError
from ...files import atomic_path, read_mapping
from ...recordings import DEFAULT_TOPIC, LIMIT_TOLERANCE, Recording, read_recording, resample, split_at_pauses
from .pool import N_WAYPOINTS

# Encoders and controllers let an arm that sits on a limit report a few mrad beyond it (the recordings of issue 20:
# at most 6 mrad); 10 mrad (0.57°) takes that and refuses anything more, which is a wrong URDF or a wrong joint map.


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
    made_with: str = ""  # the --env they were imported with (a name or a scene file's path)

    def __len__(self) -> int:
        return len(self.q)


def load_joint_map(path: str | os.PathLike[str]) -> dict[str, str]:
    """A joint map file (TOML or JSON): robot joint name → name in the recording."""
    data = read_mapping(path, f"joint map {str(path)!r}")
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise AsqError(f"joint map {str(path)!r} must map robot joint names to recorded names (strings)")
    return dict(data)


@dataclass(frozen=True)
class Clipped:
    """The largest overshoot of a joint limit that was clipped: which joint, by how much, when, in which file."""

    joint: str
    excess: float
    seconds: float
    source: str


def check_limits(arm, recording: Recording, tolerance: float = LIMIT_TOLERANCE) -> tuple[Recording, Clipped | None]:
    """Clip readings beyond a joint limit by at most ``tolerance``; refuse a recording that goes further,
    naming the joint and the time. Returns the (clipped) recording and its largest clipped excess, if any."""
    chain = arm.chain
    if not tolerance >= 0:
        raise AsqError(f"--limit-tolerance must be a number of radians >= 0, got {tolerance}")
    q = recording.q
    excess = np.maximum(chain.lower - q, q - chain.upper)  # > 0 beyond a limit; -inf/nan-free for infinite limits
    outside = excess > tolerance
    if np.any(outside):
        row, col = (int(v) for v in np.argwhere(outside)[0])
        raise AsqError(f"{recording.source}: joint {chain.joint_names[col]} is at {q[row, col]:.4f} at "
                       f"{recording.t[row] - recording.t[0]:.3f} s, outside its limits "
                       f"[{chain.lower[col]:.4f}, {chain.upper[col]:.4f}] by {excess[row, col]:.4f}, more than "
                       f"--limit-tolerance {tolerance:g}"
                       + (" (are the readings in degrees? asqrl reads radians)" if np.abs(q).max() > 2 * np.pi + 0.1
                          and not chain.prismatic.any() else ""))
    if not np.any(excess > 0):
        return recording, None
    row, col = np.unravel_index(int(np.argmax(excess)), excess.shape)
    clipped = Recording(recording.t, np.clip(q, chain.lower, chain.upper), recording.joint_names, recording.source)
    return clipped, Clipped(chain.joint_names[col], float(excess[row, col]),
                            float(recording.t[row] - recording.t[0]), recording.source)


def clipped_warning(clipped: Sequence[Clipped], tolerance: float) -> str:
    """One line for all the recordings whose readings were clipped to the limits: the largest excess."""
    worst = max(clipped, key=lambda c: c.excess)
    return (f"clipped {len(clipped)} recording(s) to the URDF's joint limits (readings beyond them by at most "
            f"--limit-tolerance {tolerance:g} rad); the largest excess: joint {worst.joint} by {worst.excess:.4f} rad "
            f"at {worst.seconds:.3f} s in {worst.source}")


def import_demonstrations(
    arm,
    paths: Sequence[str | os.PathLike[str]],
    topic: str = DEFAULT_TOPIC,
    joint_map: Mapping[str, str] | None = None,
    split_gap: float | None = None,
    limit_tolerance: float = LIMIT_TOLERANCE,
    made_with: str = "",
    warn: Callable[[str], None] | None = None,
) -> Demonstrations:
    """Read, check, cut, resample and featurise recordings; any refusal raises before anything is returned.

    Readings past a joint limit by at most ``limit_tolerance`` are clipped to it, and
    ``warn`` hears of it once, with the largest excess (:func:`clipped_warning`).
    """
    if not paths:
        raise AsqError("give at least one recording")
    names = arm.chain.joint_names
    pieces: list[Recording] = []
    clipped: list[Clipped] = []
    for path in paths:
        recording, excess = check_limits(arm, read_recording(path, names, topic, joint_map), limit_tolerance)
        if excess is not None:
            clipped.append(excess)
        pieces.extend(split_at_pauses(recording, split_gap) if split_gap else [recording])
    if clipped and warn is not None:
        warn(clipped_warning(clipped, limit_tolerance))
    q = np.stack([resample(p, N_WAYPOINTS) for p in pieces])
    features, _ = arm.trajectory_features(q)
    starts = np.cumsum([0] + [len(p.t) for p in pieces])[:-1]
    return Demonstrations(q, features, arm.names, names, tuple(p.source for p in pieces),
                          np.concatenate([p.t for p in pieces]), np.concatenate([p.q for p in pieces]), starts,
                          arm.scene_key(), made_with)


def save_demonstrations(demos: Demonstrations, path: str | os.PathLike[str]) -> Path:
    """Write ``demos.npz`` atomically (nothing is left behind if writing fails)."""
    path = Path(path)
    if path.suffix != ".npz":
        raise AsqError(f"--out must be a .npz file, got {str(path)!r}")
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, q=demos.q, features=demos.features, feature_names=np.array(demos.feature_names),
                            joint_names=np.array(demos.joint_names), source=np.array(demos.source),
                            raw_t=demos.raw_t, raw_q=demos.raw_q, raw_start=demos.raw_start,
                            scene_key=np.array(demos.scene_key), made_with=np.array(demos.made_with))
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
                                   str(f["scene_key"]) if "scene_key" in f.files else "",
                                   str(f["made_with"]) if "made_with" in f.files else "")
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise AsqError(f"cannot read {where} (a demos.npz from `asq demos import`?): {exc}") from None
    if demos.q.ndim != 3 or demos.features.shape != (len(demos.q), len(demos.feature_names)) \
            or not np.all(np.isfinite(demos.features)):
        raise AsqError(f"{where} have inconsistent or non-finite arrays")
    return demos


def pool_coverage(arm, pool, demos: Demonstrations) -> str | None:
    """One line when the demonstrations lie outside what ``pool`` (a :class:`asqrl.pool.TrajectoryPool` of
    ``arm``'s scene) covers: features beyond its training range, endpoints far from its trajectories' (:mod:`asqrl.coverage`)."""
    from ...coverage import coverage_warning, far_endpoints, outside_range

    columns = [demos.feature_names.index(n) for n in pool.names]
    sources = [Path(s).name for s in demos.source]
    problems = below_table(arm, demos.q, sources)
    problems += outside_range(pool.raw[pool.indices("train")], demos.features[:, columns], pool.names)
    problems += far_endpoints(arm.ends(pool.info["q"]), arm.ends(demos.q), sources)
    return coverage_warning(problems)


BELOW_TABLE = 0.01  # m: a tool this far under the table top means the scene's table.top is not the lab's


def below_table(arm, q: np.ndarray, sources: Sequence[str]) -> list[str]:
    """The recordings whose tool passes under the scene's table top (by more than :data:`BELOW_TABLE`)."""
    top = arm.scene.table_top
    under = top - arm.tool_frames(q)[2][..., 2].min(axis=1)
    far = under > BELOW_TABLE
    if not far.any():
        return []
    worst = int(np.argmax(under))
    return [f"in {int(far.sum())} of {len(q)} the tool passes under the table top (table.top = {top:g}), by up to "
            f"{under[worst]:.3f} m ({sources[worst]}): is the table where the scene file puts it?"]
