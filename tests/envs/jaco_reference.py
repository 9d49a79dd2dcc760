"""The hand-written JacoRobot kinematics, kept as the reference the URDF chain is held to.

Joint origins (xyz in m, rpy in rad, in the parent link) from Kinova's published
description of the ``j2s7s300``; every joint turns about its local z axis. The
shipped URDF (``asqrl/envs/jaco/assets/j2s7s300.urdf``) was written from this
table, and the package computes Jaco's frames from that URDF with
:class:`asqrl.robots.Chain`; the tests hold the two to each other.
"""

from __future__ import annotations

import numpy as np

from asqrl.errors import AsqError

PI = np.pi
JOINT_ORIGINS = (
    ((0.0, 0.0, 0.15675), (0.0, PI, 0.0)),
    ((0.0, 0.0016, -0.11875), (-PI / 2, 0.0, PI)),
    ((0.0, -0.205, 0.0), (-PI / 2, 0.0, 0.0)),
    ((0.0, 0.0, -0.205), (PI / 2, 0.0, PI)),
    ((0.0, 0.2073, -0.0114), (-PI / 2, 0.0, PI)),
    ((0.0, 0.0, -0.10375), (PI / 2, 0.0, PI)),
    ((0.0, 0.10375, 0.0), (-PI / 2, 0.0, PI)),
)
END_EFFECTOR_ORIGIN = ((0.0, 0.0, -0.16), (PI, 0.0, PI / 2))
N_JOINTS = 7
N_FRAMES = 8
# (lower, upper) in rad; None for a continuous joint
JOINT_LIMITS = (None, (0.8203, 5.4629), None, (0.5236, 5.7596), None, (1.1345, 5.1487), None)
LIMITED = np.array([lim is not None for lim in JOINT_LIMITS])
LOWER = np.array([lim[0] if lim else -np.inf for lim in JOINT_LIMITS])
UPPER = np.array([lim[1] if lim else np.inf for lim in JOINT_LIMITS])
CUP_UP_AXIS = 0  # column of the end effector's rotation that is the cup's up axis


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF convention: R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


_ROT = np.array([rpy_matrix(*rpy) for _, rpy in JOINT_ORIGINS])
_TRANS = np.array([xyz for xyz, _ in JOINT_ORIGINS])
_EE_ROT = rpy_matrix(*END_EFFECTOR_ORIGIN[1])
_EE_TRANS = np.array(END_EFFECTOR_ORIGIN[0])


def check_joints(q: np.ndarray) -> np.ndarray:
    """Validate an (..., 7) array of joint angles; returns it as floats."""
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != N_JOINTS:
        raise AsqError(f"joint angles must be an (N, 7) array, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise AsqError("joint angles contain NaN or infinite values")
    return q


def _combine(columns: list[np.ndarray], weights: np.ndarray) -> np.ndarray | float:
    """Σ_k weights[k]·columns[k], skipping zero weights and multiplying by ±1 for free.

    The joint origins' rotations are signed permutations and their offsets have one
    or two non-zero entries, so this does a fraction of a general matrix product.
    """
    out = None
    for w, col in zip(weights, columns):
        if abs(w) < 1e-15:
            continue
        term = col if abs(w - 1) < 1e-15 else -col if abs(w + 1) < 1e-15 else w * col
        out = term if out is None else out + term
    return 0.0 if out is None else out


def forward_kinematics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (..., 8, 3) and rotations (..., 8, 3, 3) of links 1–7 and the end effector.

    ``q`` is (..., 7); any leading shape works, e.g. (N, 7) or (N, T, 7). The frames
    are chained joint by joint, vectorised over configurations; rotations are kept
    as their three columns. For (N, 7) input the results are transposed views of
    frame-major buffers (not C-contiguous).

    >>> pos, rot = forward_kinematics(np.zeros((2, 7)))
    >>> pos.shape, rot.shape
    ((2, 8, 3), (2, 8, 3, 3))
    """
    q = check_joints(q)
    lead = q.shape[:-1]
    flat = q.reshape(-1, N_JOINTS).T  # (7, n): every intermediate below is a contiguous (3, n) block
    n = flat.shape[1]
    pos = np.empty((N_FRAMES, 3, n))
    rot = np.empty((N_FRAMES, 3, 3, n))  # frame, column, row, configuration
    cols = [np.zeros((3, n)) for _ in range(3)]
    for k in range(3):
        cols[k][k] = 1.0
    p = np.zeros((3, n))
    c, s = np.cos(flat), np.sin(flat)
    for i in range(N_JOINTS):
        p = p + _combine(cols, _TRANS[i])
        m = [_combine(cols, _ROT[i][:, j]) for j in range(3)]
        ci, si = c[i], s[i]
        cols = [m[0] * ci + m[1] * si, m[1] * ci - m[0] * si, m[2]]
        pos[i] = p
        for k in range(3):
            rot[i, k] = cols[k]
    pos[7] = p + _combine(cols, _EE_TRANS)
    for k in range(3):
        rot[7, k] = _combine(cols, _EE_ROT[:, k])
    # transposed views of the frame-major buffers: no copy (call np.ascontiguousarray if needed)
    pos = np.moveaxis(pos, -1, 0)
    rot = rot.transpose(3, 0, 2, 1)
    if len(lead) != 1:
        return pos.reshape(lead + (N_FRAMES, 3)), rot.reshape(lead + (N_FRAMES, 3, 3))
    return pos, rot
