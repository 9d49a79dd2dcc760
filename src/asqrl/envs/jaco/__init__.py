"""JacoRobot: a 7-DoF Kinova Jaco carrying a coffee cup across a cluttered table.

The arm's kinematics (:func:`forward_kinematics`) follow Kinova's ``j2s7s300``
description; the scene (table, laptop, person, apple, bowl, fork, marker) is an
editable file; the pool is 5000 random start–goal pairs × 10 smoothly perturbed
joint-space paths of 21 waypoints. Two settings: the four task features
(laptop, table, human, coffee) and all eight (plus four distractors, θ* = 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...cache import cache_path
from ...errors import AsqError
from ...pool import TrajectoryPool
from ..base import Environment, register
from .features import DISTRACTORS, FEATURES, STATE_DIM, TASK_FEATURES, states, trajectory_features
from .kinematics import forward_kinematics, inverse_kinematics
from .pool import JacoPoolData, generate_pool, load_pool, pool_stats, save_pool
from .scene import OBJECTS, Scene, load_scene, scene_to_dict

TASK = "carry the cup across the table"
SETTINGS = (4, 8)

__all__ = [
    "DISTRACTORS", "FEATURES", "OBJECTS", "STATE_DIM", "TASK", "TASK_FEATURES", "JacoPoolData", "Scene",
    "environment", "forward_kinematics", "generate_pool", "inverse_kinematics", "load_pool", "load_scene",
    "pool_stats", "save_pool", "states", "to_trajectory_pool", "trajectory_features",
]


def to_trajectory_pool(data: JacoPoolData, features: int = 4) -> TrajectoryPool:
    """The core's view of a Jaco pool in the 4- or 8-feature setting (joint paths kept in ``info``)."""
    if features not in SETTINGS:
        raise AsqError(f"the Jaco settings have 4 or 8 features, not {features}")
    return TrajectoryPool(data.features[:, :features], FEATURES[:features], split=data.split_codes(),
                          info={"q": data.q, "pair": data.pair})


def cached_pool(pairs: int = 5000, per_pair: int = 10, seed: int = 0, progress: bool = False) -> JacoPoolData:
    """The pool for the shipped scene, generated once and kept in the cache folder."""
    path = cache_path("pools", f"jaco-s{seed}-p{pairs}-n{per_pair}", ".npz")
    if path.exists():
        try:
            data = load_pool(path)
            if data.meta.get("scene") == scene_to_dict(load_scene()):
                return data
        except AsqError:
            pass  # a damaged cache is rebuilt
    data = generate_pool(pairs, per_pair, seed, progress=progress)
    save_pool(data, path)
    return data


def plot_demonstrations(pool: TrajectoryPool, groups: dict[str, np.ndarray], path: str | Path) -> None:
    """Top-down end-effector paths of the demonstrations, one colour per group."""
    from .render import plot_paths

    rows = [int(i) for g in groups.values() for i in g]
    labels = [f"{name} {int(i)}" for name, g in groups.items() for i in g]
    plot_paths(pool.info["q"][rows], load_scene(), path, labels=labels,
               title="demonstrations, end-effector paths from above (○ start, □ goal)",
               groups=[name for name, g in groups.items() for _ in g])


def environment(features: int = 4, pairs: int = 5000, progress: bool = False) -> Environment:
    """JacoRobot with the paper's settings (β_ref 80, Adam 1000 iterations at lr 0.001)."""
    if features not in SETTINGS:
        raise AsqError(f"the Jaco settings have 4 or 8 features, not {features}")
    theta = np.array([1.0 if f.name in TASK_FEATURES else 0.0 for f in FEATURES[:features]])

    def make_pool(seed: int = 0) -> TrajectoryPool:
        return to_trajectory_pool(cached_pool(pairs=pairs, seed=seed, progress=progress), features)

    return Environment(
        name="jaco" if features == 4 else "jaco8",
        features=FEATURES[:features],
        task=TASK,
        theta_star=theta,
        beta_ref=80.0,
        n_iter=1000,
        lr=0.001,
        make_pool=make_pool,
        plot_demonstrations=plot_demonstrations,
        task_file=str(Path(__file__).parent / "assets" / "task.toml"),
        quick_demo_tuning=True,
    )


def environment_with_distractors(pairs: int = 5000, progress: bool = False) -> Environment:
    """JacoRobot's 8-feature setting (``jaco8``): the four task features and four distractors."""
    return environment(features=8, pairs=pairs, progress=progress)


register("jaco", environment)
register("jaco8", environment_with_distractors)
