"""What makes a take a demonstration: the cup moved, for long enough, and ended at the chosen target.

A participant's take (timed joint positions, from the browser's 3D arm or a
simulated participant) becomes a demonstration only if

* the cup's path is at least ``min_path`` metres long (a Record→Stop with a cup that
  never moved has length 0),
* it lasted at least ``min_seconds``, and
* the cup ended within ``target_tolerance`` metres of the chosen target (3D distance).

The study file's ``[demonstrations]`` section sets the three (:data:`DEFAULTS`). A
refused take gets one sentence that says what is wrong in plain words and what to do.
A real arm's recordings (bags) are not checked here: they keep their own import
checks (joint names, limits, timing), and the experimenter decides about them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the study file's defaults: 10 cm of cup path (every target is over 30 cm from the start), 1 s, 4 cm (the
#: pool's own start and targets are moved by up to 3 cm, so a pool trajectory always ends within it)
DEFAULTS = {"min_path": 0.10, "min_seconds": 1.0, "target_tolerance": 0.04}


@dataclass(frozen=True)
class TakeRules:
    """The three checks' thresholds (metres, seconds, metres)."""

    min_path: float = DEFAULTS["min_path"]
    min_seconds: float = DEFAULTS["min_seconds"]
    target_tolerance: float = DEFAULTS["target_tolerance"]


@dataclass(frozen=True)
class TakeCheck:
    """One take against the rules: what was measured, and the first problem (None: accepted)."""

    path_m: float
    duration_s: float
    distance_m: float | None  # from the cup's end to the chosen target; None without one
    tilt_deg: float  # the largest tilt of the cup's up axis from vertical along the take
    ended_at: str | None  # the target the cup ended within tolerance of, if any
    problem: str | None

    @property
    def ok(self) -> bool:
        return self.problem is None

    def as_dict(self) -> dict:
        return {"ok": self.ok, "problem": self.problem, "path_m": self.path_m, "duration_s": self.duration_s,
                "distance_m": self.distance_m, "tilt_deg": self.tilt_deg, "ended_at": self.ended_at}


def nearest_target(position: np.ndarray, targets: dict[str, np.ndarray], tolerance: float) -> str | None:
    """The target within ``tolerance`` of ``position`` (the nearest, if several), or None."""
    if not targets:
        return None
    names = list(targets)
    gaps = np.linalg.norm(np.array([targets[n] for n in names], dtype=float) - position, axis=1)
    best = int(np.argmin(gaps))
    return names[best] if gaps[best] <= tolerance else None


def check_take(t: np.ndarray, cup: np.ndarray, up: np.ndarray, target: str, targets: dict[str, np.ndarray],
               rules: TakeRules) -> TakeCheck:
    """Check a take: ``t`` (T,) seconds, ``cup`` (T, 3) the cup's positions, ``up`` (T, 3) its up axis; ``target``
    the chosen target's name (``targets`` maps names to positions)."""
    t, cup, up = np.asarray(t, dtype=float), np.asarray(cup, dtype=float), np.asarray(up, dtype=float)
    path = float(np.linalg.norm(np.diff(cup, axis=0), axis=1).sum()) if len(cup) > 1 else 0.0
    duration = float(t[-1] - t[0]) if len(t) else 0.0
    cosine = np.clip(up[:, 2] / np.linalg.norm(up, axis=1), -1.0, 1.0)
    tilt = float(np.degrees(np.arccos(cosine)).max()) if len(up) else 0.0
    end = cup[-1]
    distance = float(np.linalg.norm(end - np.asarray(targets[target], dtype=float))) if target in targets else None
    ended_at = nearest_target(end, targets, rules.target_tolerance)
    problem = None
    if path < rules.min_path:
        problem = (f"The cup did not move (its path was {_cm(path)}). Press Record, drag the cup to target "
                   f"{target}, then press Stop.")
    elif duration < rules.min_seconds:
        problem = (f"That take lasted only {duration:.1f} s. Take at least {rules.min_seconds:g} s to move the cup to "
                   f"target {target}.")
    elif distance is not None and distance > rules.target_tolerance + 1e-9:
        where = f"at target {ended_at}, not {target}" if ended_at else f"{_cm(distance)} from target {target}"
        rise = float(end[2] - np.asarray(targets[target], dtype=float)[2])
        if not ended_at and abs(rise) > 0.6 * distance:  # mostly a matter of height: say which way
            where += f" ({_cm(abs(rise))} too {'high' if rise > 0 else 'low'})"
        problem = (f"The cup ended {where}; it must end within {_cm(rules.target_tolerance)} of target "
                   f"{target}. Record it again, or choose another target.")
    return TakeCheck(path, duration, distance, tilt, ended_at, problem)


def _cm(metres: float) -> str:
    """A distance as people read it: ``4.4 cm``, ``12 cm``."""
    cm = round(100 * metres, 1)
    return f"{cm:.0f} cm" if cm >= 10 or cm.is_integer() else f"{cm:.1f} cm"
