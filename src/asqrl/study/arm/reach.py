"""Where the dragged cup may go and how the arm gets it there: a drag's IK in tiers, each result checked by the
forward kinematics of what the arm actually reached.

A drag update asks for a point (kept over the table, :meth:`Reach.on_table`) and an up axis for the cup (the
gizmo's, turned by its rings). :meth:`Reach.solve` answers it in tiers, cheapest first:

1. **warm**: :meth:`asqrl.robots.Chain.track` from the arm's pose, at most :data:`WARM_ITERATIONS` steps;
2. **fallback**, only if the warm start did not converge and the point lies among the poses the arm reaches
   (:class:`ReachMap`, computed once at start-up): the same IK from the map's :data:`SEEDS` nearest poses and the
   warm result at once (one batch, :data:`FALLBACK_ITERATIONS` steps, a few ms), the converged pose nearest the
   arm's in joint space kept;
3. otherwise the **edge**: the warm result, if it came nearer the point, or the pose **held** as it was; either way
   :attr:`Reached.reached` is False and the view shows a sign that the cup cannot follow.

A pose is accepted only if its forward kinematics put the cup over the table (never more than
:data:`~asqrl.study.arm.drag.MAX_LIFT` above it) and its up axis within :data:`TILT_SLACK` of the one asked: a warm
start stuck at the edge of the reach (the arm stretched out, a local minimum the damped least squares step cannot
leave) is left by the fallback as soon as the point is back within reach, and a result off the table or tilted
is never shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...robots import Chain

WARM_ITERATIONS = 3
FALLBACK_ITERATIONS = 5
SEEDS = 4  # the map's poses nearest the point that the fallback starts from (with the warm result)
TILT_SLACK = np.radians(2.0)  # the most the cup's up axis may be from the one asked (the rings' tilt)
TOLERANCE = 1e-3  # metres: the cup is where it was asked to be
ALIGNMENT = np.radians(0.5)  # and its up axis is the one asked
GRID = (0.05, 0.05, 0.1)  # metres between the map's poses: across the table, along it, up
SAME_MISS = 0.03  # metres: a point this near the last one the fallback missed is not tried again (out of reach,
# the handle moves a cm or two an update: the fallback runs on one update in two or three, not on each)


@dataclass(frozen=True)
class Reached:
    """What :meth:`Reach.solve` gives the arm: its pose, by which tier, and how far the cup is from the point.

    tier: ``warm`` or ``fallback`` (the cup is where it was asked), ``edge`` (the warm result, nearer the point
    but not at it: at the edge of the reach) or ``held`` (nothing better was found: the pose as it was).
    """

    q: np.ndarray
    tier: str
    error: float
    missed: np.ndarray | None = None  # the point the fallback could not reach (for the next update's ``missed``)

    @property
    def reached(self) -> bool:
        return self.tier in ("warm", "fallback")


class ReachMap:
    """Upright poses of the arm for a grid of cup points over the table (:data:`GRID`), found by continuation from
    the start pose: each point's IK starts from a neighbour's pose, so the map's poses are one smooth family (the
    start's elbow and wrist branch), and a fallback seeded from them never swaps branches. Points the arm cannot
    reach upright are left out. Built in about half a second, batched a wavefront at a time."""

    def __init__(self, chain: Chain, low: np.ndarray, high: np.ndarray, start_q: np.ndarray, link: str,
                 axis: int) -> None:
        axes = [np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / step)) + 1)) for lo, hi, step in zip(low, high, GRID)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)  # (nx, ny, nz, 3)
        shape = grid.shape[:3]
        poses = np.zeros(shape + (chain.dof,))
        solved = np.zeros(shape, dtype=bool)
        tried = np.zeros(shape, dtype=bool)
        up = np.array([0.0, 0.0, 1.0])
        begin = np.unravel_index(int(np.argmin(np.linalg.norm(grid - chain.forward_kinematics(start_q)[0][
            chain.link_index(link)], axis=-1))), shape)
        seeds = {begin: start_q}
        while seeds:
            cells = tuple(np.array(c) for c in zip(*seeds))
            out = chain.track(np.array(list(seeds.values())), grid[cells], up, link=link, axis=axis,
                              tolerance=TOLERANCE, alignment=ALIGNMENT, max_iterations=25)
            tried[cells] = True
            solved[cells] = out.converged
            poses[cells] = out.q
            seeds = self._frontier(solved, tried, poses)
        self.points = grid[solved]  # (n, 3) cup points
        self.poses = poses[solved]  # (n, dof)

    @staticmethod
    def _frontier(solved: np.ndarray, tried: np.ndarray, poses: np.ndarray) -> dict:
        """The untried cells next to a solved one, each with a solved neighbour's pose to start from."""
        seed = np.zeros(poses.shape)
        has = np.zeros(solved.shape, dtype=bool)
        for axis in range(3):
            for shift in (1, -1):
                near = np.roll(solved, shift, axis=axis)
                pose = np.roll(poses, shift, axis=axis)
                edge = [slice(None)] * 3
                edge[axis] = 0 if shift == 1 else -1  # np.roll wraps around: the far side is no neighbour
                near[tuple(edge)] = False
                take = near & ~has & ~tried
                seed[take], has[take] = pose[take], True
        return {tuple(int(i) for i in cell): seed[tuple(cell)] for cell in np.argwhere(has)}

    def nearest(self, point: np.ndarray, k: int) -> tuple[np.ndarray, float]:
        """The ``k`` poses whose cup points are nearest ``point``, and the distance to the nearest."""
        gap = np.linalg.norm(self.points - point, axis=1)
        if len(gap) <= k:
            return self.poses, float(gap.min()) if len(gap) else np.inf
        near = np.argpartition(gap, k)[:k]
        return self.poses[near], float(gap[near].min())


class Reach:
    """The drag's IK in tiers (see the module's docstring) for one chain, one table and one start pose."""

    def __init__(self, chain: Chain, table_low: np.ndarray, table_high: np.ndarray, start_q: np.ndarray,
                 link: str, axis: int) -> None:
        self.chain, self.link, self.axis = chain, link, axis
        self.low, self.high = np.asarray(table_low, dtype=float), np.asarray(table_high, dtype=float)
        self.map = ReachMap(chain, self.low + TOLERANCE, self.high - TOLERANCE, start_q, link, axis)
        #: a point further than this from every pose of the map is out of the arm's reach: no fallback is tried
        self.far = 0.5 * float(np.linalg.norm(GRID)) + 0.01

    def on_table(self, position: np.ndarray) -> np.ndarray:
        """``position`` kept over the table and at most the highest lift above it, :data:`TOLERANCE` inside, so
        that a pose that reached it within the tolerance passes :meth:`acceptable`."""
        return np.clip(position, self.low + TOLERANCE, self.high - TOLERANCE)

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cup's positions (n, 3) and up axes (n, 3) at (n, dof) poses."""
        pos, rot = self.chain.forward_kinematics(q)
        index = self.chain.link_index(self.link)
        return pos[:, index], rot[:, index, :, self.axis]

    def acceptable(self, cup: np.ndarray, up: np.ndarray, asked: np.ndarray) -> np.ndarray:
        """Which of the (n, 3) cup positions and up axes may be shown: over the table, no higher than the highest
        lift, the up axis within :data:`TILT_SLACK` of ``asked``."""
        inside = np.all((cup >= self.low) & (cup <= self.high), axis=1)
        return inside & (up @ asked >= np.cos(TILT_SLACK))

    def solve(self, q: np.ndarray, goal: np.ndarray, up: np.ndarray, missed: np.ndarray | None = None) -> Reached:
        """The arm's pose for the cup at ``goal`` (on the table already) with its up axis along ``up`` (unit), from
        the pose ``q``; ``missed``: the point the fallback last failed to reach (not tried again when this
        near it)."""
        warm = self.chain.track(q, goal, up, link=self.link, axis=self.axis, tolerance=TOLERANCE,
                                alignment=ALIGNMENT, max_iterations=WARM_ITERATIONS)
        # converged: the forward kinematics of the pose track returns put the cup within TOLERANCE of a goal that
        # on_table kept TOLERANCE inside the box, its up axis within ALIGNMENT of the one asked: acceptable
        if warm.converged:
            return Reached(warm.q, "warm", float(warm.error))
        seeds, nearest = self.map.nearest(goal, SEEDS)
        if nearest <= self.far and (missed is None or np.linalg.norm(goal - missed) > SAME_MISS):
            missed = goal
            out = self.chain.track(np.vstack([warm.q, seeds]), goal, up, link=self.link, axis=self.axis,
                                   tolerance=TOLERANCE, alignment=ALIGNMENT, max_iterations=FALLBACK_ITERATIONS)
            if out.converged.any():
                fine = np.flatnonzero(out.converged)
                best = fine[np.argmin(np.abs(out.q[fine] - q).sum(axis=1))]  # the least change of the arm's pose
                return Reached(out.q[best], "fallback", float(out.error[best]))
        cup, axis = self.frames(np.stack([q, warm.q]))
        ok = self.acceptable(cup, axis, up)
        gap = np.linalg.norm(cup - goal, axis=1)
        if ok[1] and (gap[1] < gap[0] or not ok[0]):
            return Reached(warm.q, "edge", float(gap[1]), missed)
        return Reached(q, "held", float(gap[0]), missed)
