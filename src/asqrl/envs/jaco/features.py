"""JacoRobot features and states, computed from joint angles and the scene.

Per waypoint, oriented so that larger is better, then summed over the 21 waypoints:

=========  ===================================================  ======================
name       per waypoint                                         the robot should
=========  ===================================================  ======================
laptop     xy distance, end effector to the laptop (capped)     keep away
table      −(height of the end effector above the table top)    stay low
human      xy distance, end effector to the person              keep away
coffee     cup's up axis · world up (1 = upright)               keep the cup upright
apple      xy distance to the apple                             (distractor)
bowl       xy distance to the bowl                              (distractor)
fork       xy distance to the fork                              (distractor)
marker     xy distance to the marker                            (distractor)
=========  ===================================================  ======================

Distances are capped at the scene's ``safety_radius`` (0.5 m): beyond it the
object is far enough and nobody minds. This makes "keep away from the laptop"
a local concern, as in the paper's story (a trajectory that passes *close* to the
laptop), and keeps the task features from trading off against each other across
the whole table. Without the cap (set ``safety_radius`` large to get plain
distances) laptop and human distances conflict and correlate so strongly on this
table that the variance-based detector, which assumes conditional independence,
fails for whole pools at a time (see the README).

A waypoint's state has the paper's 109 numbers, in this order: joint angles (7),
rotation matrices of links 1–7, row-major (63), xyz of links 1–7 (21), xyz of
laptop, human, apple, bowl, fork, marker (18).
"""

from __future__ import annotations

import numpy as np

from ...features import Feature
from .kinematics import CUP_UP_AXIS, forward_kinematics
from .scene import Scene

FEATURES = (
    Feature("laptop", "distance to the laptop"),
    Feature("table", "the height above the table"),
    Feature("human", "distance to the person"),
    Feature("coffee", "the orientation of the coffee cup"),
    Feature("apple", "distance to the apple"),
    Feature("bowl", "distance to the bowl"),
    Feature("fork", "distance to the fork"),
    Feature("marker", "distance to the marker"),
)
TASK_FEATURES = ("laptop", "table", "human", "coffee")
DISTRACTORS = ("apple", "bowl", "fork", "marker")
STATE_DIM = 7 + 63 + 21 + 18


def waypoint_features(ee_pos: np.ndarray, ee_rot: np.ndarray, scene: Scene) -> np.ndarray:
    """(..., 8) features of waypoints from end-effector positions (..., 3) and rotations (..., 3, 3)."""
    radius = scene.safety_radius
    xy = ee_pos[..., :2]
    cols = []
    for f in FEATURES:
        if f.name == "table":
            cols.append(-ee_pos[..., 2])
        elif f.name == "coffee":
            cols.append(ee_rot[..., 2, CUP_UP_AXIS])
        else:
            cols.append(np.minimum(np.linalg.norm(xy - scene.xy(f.name), axis=-1), radius))
    return np.stack(cols, axis=-1)


def trajectory_features(q: np.ndarray, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory feature sums (N, 8) of (N, T, 7) joint paths, and the end effector's path (N, T, 3)."""
    pos, rot = forward_kinematics(q)
    ee_pos, ee_rot = pos[..., 7, :], rot[..., 7, :, :]
    return waypoint_features(ee_pos, ee_rot, scene).sum(axis=-2), ee_pos


def states(q: np.ndarray, scene: Scene) -> np.ndarray:
    """(..., 109) states of joint configurations (..., 7), recomputed on demand."""
    pos, rot = forward_kinematics(q)
    lead = q.shape[:-1]
    objects = np.broadcast_to(scene.xyz().ravel(), lead + (18,))
    return np.concatenate([q, rot[..., :7, :, :].reshape(lead + (63,)), pos[..., :7, :].reshape(lead + (21,)),
                           objects], axis=-1)
