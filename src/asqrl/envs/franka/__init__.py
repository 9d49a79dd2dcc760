"""The user study's arm: a Franka Research 3 moving a mug across a table to one of eight targets.

The arm is ``assets/fr3.urdf`` (Franka's published kinematics and FR3 joint
limits, :mod:`tools/make_fr3_urdf.py`), the scene ``assets/scene.json`` (the table,
a laptop, a person standing a step back from the table's side beside the mug's
start, and the targets A–H along the far edge) with the four task features of
JacoRobot (``laptop``, ``table``, ``human``, ``coffee``); the pool is 5000
start→target pairs (the eight targets in turn, start and target moved by up to
3 cm) × 10 smoothly perturbed joint-space paths of 21 waypoints, split 60/20/20
like Jaco's.
"""

from __future__ import annotations

from ..arm import arm_environment
from ..arm.scene import package_asset
from ..base import Environment, register

TASK = "move the mug to the edge of the table"  # the study's prompt, appendix "User Study Details"


def environment(pairs: int = 5000, progress: bool = False) -> Environment:
    """The study's Franka scene with JacoRobot's settings (β_ref 80, Adam 1000 iterations at lr 0.001)."""
    return arm_environment("franka", package_asset("franka", "scene.json"), TASK, pairs=pairs, progress=progress,
                           task_file=str(package_asset("franka", "task.toml")))


register("franka", environment)
