"""Explanations as data: what the robot is unsure about, shown on what it would do.

An :class:`Explanation` is built from a detection (the underspecified features)
and the current reward θ (learned from the initial demonstrations, before
asking). It holds

- the paper's sentence (:func:`asqrl.query.explanation`);
- the robot's current best trajectory: the argmax of θ·φ over the pool's
  evaluation split (``split``, ``"test"`` by default: the trajectories the demo
  scores the learned reward on, none of which was demonstrated, so it is what
  the robot would do on a new start and goal);
- for the uncertain feature, its value waypoint by waypoint along that
  trajectory and the region where it matters;
- a :class:`Counterfactual` pair from the same split: the best trajectory with the
  feature's weight high and with it 0 (the other weights as in θ), both among the
  trajectories of one configuration (same start and goal, same objects), so that
  the comparison is fair. Over the configurations, the pair whose feature differs
  most and whose other features differ least is chosen
  (score Δφ_f − mean |Δφ_other|), all in array operations.

The core knows no environment: an environment plugs in an *explainer*
(:attr:`asqrl.envs.base.Environment.explainer`), any object with these methods
(:class:`Explainer`):

``groups(pool) -> (N,) int``
    a configuration id per trajectory: trajectories with the same id share their
    start, goal and objects (Grid: the configuration; arms: the start–goal pair).
``waypoint_values(pool, rows, feature) -> (M, W)``
    the feature's value at every waypoint of the given pool rows, in the
    environment's units, before normalisation: each row sums to ``pool.raw[row, feature]``.
``region(pool, row, feature) -> Region | None``
    where the feature matters around that trajectory (its configuration's objects).
``path(pool, rows) -> (M, W, 3)``
    the positions of the tool (arms: the tool link in the base frame; Grid: the
    cell, z = 0), for pictures and the study's 3D view.
``plot(pool, explanation, path)``
    draws the explanation into a PNG (``asq demo --explain visual --plot FILE``).

Without an explainer an explanation still has its sentence, its best trajectory
and its counterfactual pair (over the whole split as one configuration), but no
waypoint values, no region and no picture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .errors import AsqError
from .pool import TrajectoryPool
from .query import explanation as query_sentence
from .query import make_query

#: The high weight of a counterfactual is this many times the largest |weight| of the current reward (at least 1).
HIGH_FACTOR = 2.0


@dataclass(frozen=True)
class Region:
    """Where a feature matters, in the environment's own terms.

    ``kind``: ``"distance"`` (a cap around an object), ``"height"`` (a band above
    the table), ``"tilt"`` (a cone about a direction) or ``"cells"`` (grid cells).
    ``params`` is JSON-able, e.g. ``{"centre": [x, y, z], "radius": r, "plane": "xy"}``.
    """

    kind: str
    feature: str
    params: dict

    def to_dict(self) -> dict:
        return {"kind": self.kind, "feature": self.feature, **self.params}


@dataclass(frozen=True)
class Counterfactual:
    """Two trajectories of one configuration: the best if the feature mattered, and if it did not.

    ``difference`` is the predicted difference of the feature's normalised
    trajectory value (summed over waypoints, min–max scaled by the pool), matters − ignored.
    """

    feature: str
    matters: int
    ignored: int
    weight: float
    difference: float
    sentence: str

    def to_dict(self) -> dict:
        return {"feature": self.feature, "matters": self.matters, "ignored": self.ignored, "weight": self.weight,
                "difference": self.difference, "sentence": self.sentence}


@dataclass(frozen=True)
class Explanation:
    """What the robot says and shows about the feature it is unsure of (pool rows for trajectories).

    ``values`` are the feature's per-waypoint values along ``best`` in the
    environment's units (they sum to ``pool.raw[best, feature]``); empty without
    an explainer or without a feature.
    """

    sentence: str
    feature: str | None
    best: int
    values: np.ndarray
    region: Region | None
    counterfactual: Counterfactual | None
    description: str = ""
    split: str = "test"
    others: tuple[str, ...] = field(default=())  # further underspecified features, not shown

    def to_dict(self) -> dict:
        """A JSON-able dict (for the study's view and ``asq demo --json``)."""
        return {"sentence": self.sentence, "feature": self.feature, "description": self.description,
                "best": self.best, "split": self.split, "values": [float(v) for v in self.values],
                "region": self.region.to_dict() if self.region is not None else None,
                "counterfactual": self.counterfactual.to_dict() if self.counterfactual is not None else None,
                "others": list(self.others)}


class Explainer(Protocol):
    """What an environment gives :func:`explain` and :func:`visual_payload` (see the module docstring)."""

    def groups(self, pool: TrajectoryPool) -> np.ndarray: ...

    def waypoint_values(self, pool: TrajectoryPool, rows: Sequence[int], feature: str) -> np.ndarray: ...

    def region(self, pool: TrajectoryPool, row: int, feature: str) -> Region | None: ...

    def path(self, pool: TrajectoryPool, rows: Sequence[int]) -> np.ndarray: ...

    def plot(self, pool: TrajectoryPool, explanation: Explanation, path) -> None: ...


def best_row(pool: TrajectoryPool, theta: np.ndarray, split: str = "test") -> int:
    """The pool row of the best trajectory of ``split`` under θ (argmax θ·φ)."""
    rows = pool.indices(split)
    if not len(rows):
        raise AsqError(f"the pool's {split} split is empty")
    return int(rows[np.argmax(pool.phi_all[rows] @ theta)])


def counterfactual_pair(phi: np.ndarray, groups: np.ndarray, theta: np.ndarray, column: int,
                        weight: float) -> tuple[int, int]:
    """Indices into ``phi`` of the (matters, ignored) pair: per group the argmax of θ·φ with θ_f = ``weight`` and
    with θ_f = 0; the group whose pair scores Δφ_f − mean |Δφ_other| highest (ties: the first group).

    Within a group, matters is optimal for the high weight and ignored for 0, so
    weight · (φ_f(matters) − φ_f(ignored)) ≥ 0: the feature never favours ``ignored``.
    """
    high, zero = theta.astype(float).copy(), theta.astype(float).copy()
    high[column], zero[column] = weight, 0.0
    order = np.argsort(groups, kind="stable")
    g = groups[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])

    def per_group_argmax(score: np.ndarray) -> np.ndarray:
        s = score[order]
        best = np.maximum.reduceat(s, starts)
        hit = s == np.repeat(best, np.diff(np.r_[starts, len(s)]))
        first = np.minimum.reduceat(np.where(hit, np.arange(len(s)), len(s)), starts)  # first maximum per group
        return order[first]

    m, i = per_group_argmax(phi @ high), per_group_argmax(phi @ zero)
    delta = phi[m] - phi[i]
    others = np.delete(np.abs(delta), column, axis=1)
    score = delta[:, column] - (others.mean(axis=1) if others.shape[1] else 0.0)
    pick = int(np.argmax(score))
    return int(m[pick]), int(i[pick])


def _pair_sentence(description: str, matters: int, ignored: int, difference: float) -> str:
    """The pair in words a participant can follow (no pool rows: those are in the dict)."""
    if matters == ignored:
        return f"Whether {description} mattered or not, I would take the same path: here it makes no difference."
    return (f"If {description} mattered, I would take another path than if it did not: I predict it scores "
            f"{difference:.2f} higher on {description} (summed along the path, on a 0-1 scale).")


def explain(env, pool: TrajectoryPool, theta: np.ndarray, underspecified: Sequence[str], task: str,
            feature: str | None = None, *, split: str = "test", weight: float | None = None) -> Explanation:
    """The explanation of a detection under the current reward θ (see the module docstring).

    ``feature`` is the uncertain feature to show (default: the first of
    ``underspecified`` in the pool's column order; ``None`` and nothing detected:
    the demonstrations look complete, and only the best trajectory is given).
    ``weight`` is the counterfactual's high weight (default: :data:`HIGH_FACTOR`
    × the largest |θ|, at least 1). ``env`` may be ``None`` or have no explainer.
    """
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (pool.k,):
        raise AsqError(f"the reward has {theta.size} weights but the pool has {pool.k} features")
    unknown = sorted(set(underspecified) - set(pool.names))
    if unknown:
        raise AsqError(f"unknown feature {', '.join(map(repr, unknown))}; known: {', '.join(pool.names)}")
    underspecified = [n for n in pool.names if n in set(underspecified)]
    sentence = query_sentence(make_query(underspecified, pool.features, task))
    best = best_row(pool, theta, split)
    if feature is None and underspecified:
        feature = underspecified[0]
    if feature is None:
        return Explanation(sentence, None, best, np.zeros(0), None, None, split=split)
    if feature not in pool.names:
        raise AsqError(f"unknown feature {feature!r}; known: {', '.join(pool.names)}")
    column = pool.names.index(feature)
    description = pool.features[column].description
    explainer = getattr(env, "explainer", None)
    rows = pool.indices(split)
    groups = np.asarray(explainer.groups(pool))[rows] if explainer is not None else np.zeros(len(rows), dtype=int)
    if weight is None:
        weight = HIGH_FACTOR * max(1.0, float(np.abs(theta).max()))
    if not weight > 0:
        raise AsqError(f"the counterfactual's high weight must be positive, got {weight}")
    m, i = counterfactual_pair(pool.phi_all[rows], groups, theta, column, float(weight))
    matters, ignored = int(rows[m]), int(rows[i])
    difference = float(pool.phi_all[matters, column] - pool.phi_all[ignored, column])
    pair = Counterfactual(feature, matters, ignored, float(weight), difference,
                          _pair_sentence(description, matters, ignored, difference))
    values, region = np.zeros(0), None
    if explainer is not None:
        values = np.asarray(explainer.waypoint_values(pool, [best], feature), dtype=float)[0]
        region = explainer.region(pool, best, feature)
    others = tuple(n for n in underspecified if n != feature)
    return Explanation(sentence, feature, best, values, region, pair, description, split, others)


def _explainer(env, what: str):
    explainer = getattr(env, "explainer", None)
    if explainer is None:
        name = getattr(env, "name", "this environment")
        raise AsqError(f"environment {name!r} cannot {what} an explanation (it has no explainer)")
    return explainer


def plot_explanation(env, pool: TrajectoryPool, explanation: Explanation, path) -> None:
    """Draw ``explanation`` into the PNG ``path`` with the environment's explainer."""
    if explanation.feature is None:
        raise AsqError("the demonstrations look complete: there is no uncertain feature to draw")
    _explainer(env, "draw").plot(pool, explanation, path)


def visual_payload(env, pool: TrajectoryPool, explanation: Explanation) -> dict:
    """What the study's 3D view draws (JSON-able): the best trajectory's trace coloured by the feature, the region
    and the counterfactual pair, positions in the environment's frame (arms: the base frame, metres)."""
    if explanation.feature is None or explanation.counterfactual is None:
        raise AsqError("the demonstrations look complete: there is no uncertain feature to show")
    explainer = _explainer(env, "show")
    pair = explanation.counterfactual
    rows = [explanation.best, pair.matters, pair.ignored]
    points = np.asarray(explainer.path(pool, rows), dtype=float)
    values = np.asarray(explainer.waypoint_values(pool, rows, explanation.feature), dtype=float)
    description = explanation.description or explanation.feature
    region = explanation.region.to_dict() if explanation.region is not None else None
    return {
        "feature": explanation.feature,
        "label": description,
        "trace": {"row": explanation.best, "points": points[0].round(5).tolist(), "values": values[0].round(6).tolist(),
                  "low": float(values.min()), "high": float(values.max())},
        "region": region,
        "pair": {
            "matters": {"row": pair.matters, "points": points[1].round(5).tolist(),
                        "values": values[1].round(6).tolist(), "label": f"if {description} mattered"},
            "ignored": {"row": pair.ignored, "points": points[2].round(5).tolist(),
                        "values": values[2].round(6).tolist(), "label": f"if {description} did not matter"},
            "sentence": pair.sentence,
        },
    }
