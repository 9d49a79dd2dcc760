"""An arm scene's hooks for :mod:`asqrl.explanation`: the feature along a trajectory, its region, the tool's path.

Per-waypoint values are the scene's feature (:func:`asqrl.envs.arm.features.waypoint_features`)
at each of a trajectory's waypoints, from the forward kinematics of its joint
path, so they sum to the pool's stored trajectory feature. The region is where
the feature's declaration says it acts:

- ``distance``: the cap around the object (``centre``, ``radius`` = the cap, ``null`` when uncapped, ``plane``);
- ``height``: the band above the table top in which paths start and end (``top``, ``band``, ``prefer``);
- ``alignment``: a ``tilt`` cone of ``degrees`` about the ``world`` direction for the link's ``axis``
  (the scene's upright tolerance, else :data:`TILT_DEGREES`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...pool import TrajectoryPool

#: The tilt cone's half-angle shown for an alignment feature when the scene gives no upright tolerance.
TILT_DEGREES = 15.0


class ArmExplainer:
    """The hooks of :class:`asqrl.explanation.Explainer` for an :class:`asqrl.envs.arm.Arm` (first ``k`` features)."""

    def __init__(self, arm, k: int) -> None:
        self.arm = arm
        self.specs = {s["name"]: s for s in arm.scene.features[:k]}

    def groups(self, pool: TrajectoryPool) -> np.ndarray:
        """The start–goal pair of each trajectory."""
        return np.asarray(pool.info["pair"])

    def _frames(self, pool: TrajectoryPool, rows: Sequence[int]) -> dict:
        q = np.asarray(pool.info["q"])[np.asarray(rows, dtype=int)]
        pos, rot = self.arm.chain.forward_kinematics(q)
        return {name: (pos[..., i, :], rot[..., i, :, :]) for i, name in enumerate(self.arm.chain.link_names)}

    def waypoint_values(self, pool: TrajectoryPool, rows: Sequence[int], feature: str) -> np.ndarray:
        """(M, 21): the feature at each waypoint (metres for distances and heights, cosines for alignment)."""
        from .features import waypoint_features

        return waypoint_features(self._frames(pool, rows), [self.specs[feature]], self.arm.scene)[..., 0]

    def path(self, pool: TrajectoryPool, rows: Sequence[int]) -> np.ndarray:
        """(M, 21, 3): the tool's positions in the base frame."""
        return self._frames(pool, rows)[self.arm.scene.tool][0]

    def axis_path(self, pool: TrajectoryPool, rows: Sequence[int], feature: str) -> np.ndarray:
        """(M, 21, 3): the direction of an alignment feature's link axis at each waypoint."""
        from .features import AXIS_INDEX

        spec = self.specs[feature]
        rot = self._frames(pool, rows)[spec["link"] or self.arm.scene.tool][1]
        return rot[..., :, AXIS_INDEX[spec["axis"]]]

    def region(self, pool: TrajectoryPool, row: int, feature: str):
        """Where the feature acts (see the module docstring); the same for every trajectory of the scene."""
        from ...explanation import Region

        spec, scene = self.specs[feature], self.arm.scene
        link = spec["link"] or scene.tool
        if spec["kind"] == "distance":
            cap = float(spec["cap"])
            return Region("distance", feature, {
                "object": spec["object"], "centre": [float(v) for v in scene.objects[spec["object"]].position],
                "radius": cap if np.isfinite(cap) else None, "plane": spec["plane"], "link": link})
        if spec["kind"] == "height":
            return Region("height", feature, {"top": float(scene.table_top), "band": self._band(),
                                              "prefer": spec["prefer"], "link": link})
        tolerance = scene.upright_tolerance
        degrees = float(tolerance) if 0 < tolerance < 180 else TILT_DEGREES
        return Region("tilt", feature, {"axis": spec["axis"], "world": [float(v) for v in spec["world"]],
                                        "degrees": degrees, "link": link})

    def _band(self) -> float:
        """Metres above the table top up to the highest point where paths start or end."""
        ends = self.arm.scene.endpoints
        if ends.box is not None:
            high = float(ends.box[2, 1])
        else:
            high = max([float(ends.start[2])] + [float(t[2]) for t in ends.targets.values()])
        return max(high - float(self.arm.scene.table_top), 0.05)

    def plot(self, pool: TrajectoryPool, explanation, path) -> None:
        from .render import plot_explanation

        plot_explanation(self, pool, explanation, path)
