"""JacoRobot: a 7-DoF Kinova Jaco carrying a coffee cup across a cluttered table.

The arm is its URDF (``assets/j2s7s300.urdf``: Kinova's published joint origins of
the ``j2s7s300``, drawn with primitive shapes), the scene and the eight features
are the scene file ``assets/scene.json`` (table, laptop, person, apple, bowl,
fork, marker; four task features and four distractors with θ* = 0), and the
pool is 5000 random start–goal pairs × 10 smoothly perturbed joint-space paths
of 21 waypoints (:mod:`asqrl.envs.arm.pool`). Two settings: the four task
features (``jaco``) and all eight (``jaco8``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path


from ...errors import AsqError
from ...pool import TrajectoryPool
from ..arm import Arm, ArmPoolData, ArmScene, arm_environment, load_pool, pool_stats, save_pool
from ..arm import generate_pool as generate_arm_pool
from ..arm import load_scene as load_arm_scene
from ..arm.scene import package_asset, parse_scene
from ..base import Environment, register

TASK = "carry the cup across the table"
SETTINGS = (4, 8)
TASK_FEATURES = ("laptop", "table", "human", "coffee")
DISTRACTORS = ("apple", "bowl", "fork", "marker")
STATE_DIM = 7 + 63 + 21 + 18  # the paper's 109 numbers a waypoint

__all__ = ["DISTRACTORS", "STATE_DIM", "TASK", "TASK_FEATURES", "arm", "default_scene_path", "environment",
           "environment_with_distractors", "generate_pool", "load_pool", "load_scene", "pool_stats", "save_pool",
           "to_trajectory_pool"]


def default_scene_path() -> Path:
    return package_asset("jaco", "scene.json")


def load_scene(path: str | os.PathLike[str] | None = None) -> ArmScene:
    """The Jaco scene file (default: the shipped one)."""
    return load_arm_scene(path if path is not None else default_scene_path())


def arm(scene: ArmScene | None = None) -> Arm:
    """The Jaco in its scene (the shipped one by default)."""
    return Arm.from_scene(scene or load_scene())


def generate_pool(pairs: int = 5000, per_pair: int = 10, seed: int = 0, scene: ArmScene | None = None,
                  progress: bool = False) -> ArmPoolData:
    """The JacoRobot pool for a scene (deterministic for a seed)."""
    return generate_arm_pool(arm(scene), pairs, per_pair, seed, progress=progress, label="jaco")


def to_trajectory_pool(data: ArmPoolData, features: int = 4) -> TrajectoryPool:
    """The core's view of a Jaco pool in the 4- or 8-feature setting (joint paths kept in ``info``)."""
    if features not in SETTINGS:
        raise AsqError(f"the Jaco settings have 4 or 8 features, not {features}")
    return arm().to_trajectory_pool(data, features)


def environment(features: int = 4, pairs: int = 5000, progress: bool = False) -> Environment:
    """JacoRobot with the paper's settings (β_ref 80, Adam 1000 iterations at lr 0.001)."""
    if features not in SETTINGS:
        raise AsqError(f"the Jaco settings have 4 or 8 features, not {features}")
    return arm_environment("jaco" if features == 4 else "jaco8", default_scene_path(), TASK, features=features,
                           pairs=pairs, progress=progress, task_file=str(package_asset("jaco", "task.toml")))


def environment_with_distractors(pairs: int = 5000, progress: bool = False) -> Environment:
    """JacoRobot's 8-feature setting (``jaco8``): the four task features and four distractors."""
    return environment(features=8, pairs=pairs, progress=progress)


def plain_distance_environment(pairs: int = 5000, progress: bool = False) -> Environment:
    """JacoRobot with plain (uncapped) distances to the laptop and the person (``jaco-plain``).

    Uncapped, the two distances trade off across the whole table (away from one is
    towards the other), so their variances are correlated: the case where the
    paper's detector, which takes them as independent, fails and the joint one is
    needed (:mod:`asqrl.joint`).
    """
    data = json.loads(default_scene_path().read_text(encoding="utf-8"))
    for spec in data["features"]:
        if spec.get("kind") == "distance":
            spec["cap"] = 0  # the plain distance
    scene = parse_scene(data, "JacoRobot's scene with plain distances", str(default_scene_path()),
                        default_scene_path().parent)
    return arm_environment("jaco-plain", scene, TASK, features=4, pairs=pairs, progress=progress,
                           task_file=str(package_asset("jaco", "task.toml")))


register("jaco", environment)
register("jaco8", environment_with_distractors)
register("jaco-plain", plain_distance_environment)

