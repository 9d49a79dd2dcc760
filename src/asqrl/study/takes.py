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

import re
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
               rules: TakeRules, landmarks: dict[str, np.ndarray] | None = None) -> TakeCheck:
    """Check a take: ``t`` (T,) seconds, ``cup`` (T, 3) the cup's positions, ``up`` (T, 3) its up axis; ``target``
    the chosen target's name (``targets`` maps names to positions); ``landmarks``, what a miss's direction is said
    by (:func:`miss_words`)."""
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
        where = (f"at target {ended_at}, not {target}" if ended_at
                 else miss_words(end, targets[target], target, cup[0], landmarks or {}))
        problem = (f"The cup ended {where}; it must end within {_cm(rules.target_tolerance)} of target "
                   f"{target}. Record it again, or choose another target.")
    return TakeCheck(path, duration, distance, tilt, ended_at, problem)


def miss_words(end, target, name: str, start, landmarks: dict[str, np.ndarray]) -> str:
    """Where a cup that ended at ``end`` is from target ``name`` (at ``target``), in words, for a take that started
    at ``start``: how far, whether it stopped short of the target or went past it (along the way from the start),
    and towards which landmark (``landmarks``: words such as "the person", each with a point on the table; of those
    within 45 degrees of the miss's direction across the table, the nearest; where none is, the nearest of those
    within 45 degrees of the opposite direction, "away from" it), or, for a miss that is mostly height, which way.

    >>> miss_words([0.6, -0.13, 0.1], [0.6, -0.1, 0.1], "C", [0.3, -0.45, 0.1], {"the person": [0.35, -0.95]})
    '3 cm short of target C, towards the person'
    """
    end, target, start = (np.asarray(v, dtype=float) for v in (end, target, start))
    offset = end - target
    distance = float(np.linalg.norm(offset))
    if abs(offset[2]) > 0.6 * distance:  # mostly a matter of height: say which way
        return f"{_cm(distance)} from target {name} ({_cm(abs(offset[2]))} too {'high' if offset[2] > 0 else 'low'})"
    flat, way = offset[:2], target[:2] - start[:2]
    along = float(flat @ way) / (np.linalg.norm(way) * np.linalg.norm(flat)) if np.linalg.norm(way) > 1e-9 else 0.0
    word = "short of" if along < -0.5 else "past" if along > 0.5 else "from"
    towards = ""
    if landmarks:
        words = list(landmarks)
        bearing = np.array([landmarks[w] for w in words], dtype=float)[:, :2] - target[:2]
        far = np.linalg.norm(bearing, axis=1)
        cosine = bearing @ flat / np.maximum(far * np.linalg.norm(flat), 1e-12)
        ahead, behind = far.copy(), far.copy()
        ahead[cosine < np.cos(np.radians(45.0))] = np.inf
        behind[cosine > -np.cos(np.radians(45.0))] = np.inf
        if np.isfinite(ahead.min()):
            towards = f", towards {words[int(np.argmin(ahead))]}"
        elif np.isfinite(behind.min()):  # nothing lies that way: which one it turned from (a newcomer's "10 cm
            towards = f", away from {words[int(np.argmin(behind))]}"  # from G" left them guessing)
    return f"{_cm(distance)} {word} target {name}{towards}"


def object_words(features, name: str) -> str:
    """What the robot calls an object: the end of the first feature's description that names it, from its last
    "the" ("distance to the person": "the person"), else the object's name."""
    for feature in features:
        if feature.get("object") == name:
            found = re.search(r"\bthe\s+(?!.*\bthe\s).+$", str(feature.get("description", "")))
            if found:
                return found.group(0).strip()
    return name


def landmarks(scene) -> dict[str, np.ndarray]:
    """The arm scene's landmarks for :func:`miss_words`: each object, in the robot's words for it, and the robot
    (its base, the chain's root, at the origin)."""
    out = {object_words(scene.features, name): np.asarray(obj.position, dtype=float)[:2]
           for name, obj in scene.objects.items()}
    return {**out, "the robot": np.zeros(2)}


def _cm(metres: float) -> str:
    """A distance as people read it: ``4.4 cm``, ``12 cm``."""
    cm = round(100 * metres, 1)
    return f"{cm:.0f} cm" if cm >= 10 or cm.is_integer() else f"{cm:.1f} cm"
