"""Serial arms from their URDF: vectorised forward kinematics and batched damped-least-squares IK.

:meth:`Chain.from_urdf` reads the joints from the URDF's root link to a tip link
(default: the only leaf) with the standard library's XML parser. Every joint on
the way is kept (``revolute``, ``continuous``, ``prismatic``, ``fixed``), so
``link_names`` are the child links of all of them, in order, and
``joint_names`` the movable ones, whose values ``q`` holds. Frames are the URDF
link frames (not the inertial ones), expressed in the root link's frame.

URDF conventions: a joint's ``origin`` places its frame in the parent link's
frame, ``rpy`` meaning R = Rz(yaw)·Ry(pitch)·Rx(roll); the joint then turns
about (revolute, continuous) or slides along (prismatic) its ``axis``, given in
that joint frame. The child link's frame is the moved joint frame.

Example
-------
>>> arm = Chain.from_string('''<robot name="two"><link name="base"/><link name="upper"/><link name="hand"/>
...   <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
...     <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1"/></joint>
...   <joint name="wrist" type="fixed"><parent link="upper"/><child link="hand"/><origin xyz="0.4 0 0"/></joint>
... </robot>''')
>>> arm.joint_names, arm.link_names
(('shoulder',), ('upper', 'hand'))
>>> pos, rot = arm.forward_kinematics(np.array([[0.0], [np.pi / 2]]))
>>> np.round(pos[:, -1], 6).tolist()  # the hand, arm level, then turned down about y
[[0.4, 0.0, 0.3], [0.0, 0.0, -0.1]]
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AsqError

JOINT_KINDS = ("revolute", "continuous", "prismatic", "fixed")
MOVABLE = ("revolute", "continuous", "prismatic")
#: up to this many configurations, :meth:`Chain.track` takes plain 3×3 products for its forward kinematics (measured:
#: the two cost the same near 64 on the FR3)
SMALL_BATCH = 32
#: how many poses :meth:`Chain.track` remembers the frames of (one per dragged arm; forgotten all at once when full)
TRACKED_POSES = 1024


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF convention: R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _z_onto(axis: np.ndarray) -> np.ndarray:
    """A rotation A with A·e_z = ``axis`` (unit), the identity when the axis is already z."""
    z = np.array([0.0, 0.0, 1.0])
    if np.allclose(axis, z, atol=1e-15):
        return np.eye(3)
    if np.allclose(axis, -z, atol=1e-15):
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(z, axis)
    s, c = np.linalg.norm(v), float(z @ axis)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]]) / s
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` over the last axis of length 3, without its axis bookkeeping (a third of its cost on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _combine(columns: list[np.ndarray], weights: np.ndarray) -> np.ndarray | float:
    """Σ_k weights[k]·columns[k], skipping zero weights and multiplying by ±1 for free."""
    out = None
    for w, col in zip(weights, columns):
        if abs(w) < 1e-15:
            continue
        term = col if abs(w - 1) < 1e-15 else -col if abs(w + 1) < 1e-15 else w * col
        out = term if out is None else out + term
    return 0.0 if out is None else out


@dataclass(frozen=True)
class Joint:
    """One URDF joint: where its frame sits in the parent link, how it moves, and its limits."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = -np.inf
    upper: float = np.inf
    velocity: float = np.inf


def _floats(text: str | None, default: tuple[float, ...], where: str) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise AsqError(f"{where}: {text!r} is not a list of numbers") from None
    if len(values) != len(default) or not all(np.isfinite(values)):
        raise AsqError(f"{where}: expected {len(default)} finite numbers, got {text!r}")
    return values


def _limit(element: ET.Element | None, attribute: str, default: float, where: str) -> float:
    if element is None or element.get(attribute) is None:
        return default
    try:
        return float(element.get(attribute))
    except ValueError:
        raise AsqError(f"{where}: limit {attribute} {element.get(attribute)!r} is not a number") from None


def parse_urdf(text: str, label: str = "URDF") -> tuple[list[str], list[Joint]]:
    """The link names and joints of a URDF document (any tree; closed chains are refused)."""
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as exc:
        raise AsqError(f"{label} is not valid XML: {exc}") from None
    if robot.tag != "robot":
        raise AsqError(f"{label}: the root element is <{robot.tag}>, not <robot>")
    links = [link.get("name") for link in robot.findall("link")]
    if not links or any(not n for n in links):
        raise AsqError(f"{label} has no links, or a link without a name")
    joints = []
    for element in robot.findall("joint"):
        name = element.get("name") or "?"
        where = f"{label}, joint {name!r}"
        kind = element.get("type")
        if kind not in JOINT_KINDS:
            raise AsqError(f"{where}: type {kind!r} is not one of {', '.join(JOINT_KINDS)}")
        parent, child = element.find("parent"), element.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise AsqError(f"{where} needs a parent and a child link")
        origin = element.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0), where)
        rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0), where)
        axis_el = element.find("axis")
        axis = np.array(_floats(axis_el.get("xyz") if axis_el is not None else None, (1.0, 0.0, 0.0), where))
        if kind in MOVABLE:
            norm = np.linalg.norm(axis)
            if norm == 0:
                raise AsqError(f"{where}: the axis is zero")
            axis = axis / norm
        limit = element.find("limit")
        if kind == "revolute" and limit is None:
            raise AsqError(f"{where}: a revolute joint needs a <limit> with lower and upper")
        lower = _limit(limit, "lower", -np.inf if kind == "continuous" else 0.0, where)
        upper = _limit(limit, "upper", np.inf if kind == "continuous" else 0.0, where)
        if kind == "continuous":
            lower, upper = -np.inf, np.inf
        if kind in ("revolute", "prismatic") and not lower <= upper:
            raise AsqError(f"{where}: limit lower {lower} is above upper {upper}")
        velocity = _limit(limit, "velocity", np.inf, where)
        if velocity <= 0:
            velocity = np.inf  # URDF writers put 0 for "not given"
        joints.append(Joint(name, kind, parent.get("link"), child.get("link"), xyz, rpy, tuple(axis),
                            lower, upper, velocity))
    return links, joints


class Chain:
    """A serial chain of URDF joints from a root link to a tip link.

    Attributes
    ----------
    joints: every joint from root to tip (fixed ones included).
    root, tip: the first parent and the last child link.
    link_names: the child link of each joint, in order (the frames FK returns).
    joint_names: the movable joints, in the order of ``q``'s columns.
    lower, upper, velocity: (dof,) limits of the movable joints (±inf where none).
    """

    def __init__(self, joints: list[Joint], name: str = "") -> None:
        if not joints:
            raise AsqError("a chain needs at least one joint")
        for a, b in zip(joints, joints[1:]):
            if a.child != b.parent:
                raise AsqError(f"joints {a.name!r} and {b.name!r} are not consecutive")
        self.name = name
        self.joints = tuple(joints)
        self.root, self.tip = joints[0].parent, joints[-1].child
        self.link_names = tuple(j.child for j in joints)
        movable = [j for j in joints if j.kind in MOVABLE]
        self.joint_names = tuple(j.name for j in movable)
        self.dof = len(movable)
        self.lower = np.array([j.lower for j in movable])
        self.upper = np.array([j.upper for j in movable])
        self.velocity = np.array([j.velocity for j in movable])
        self.continuous = np.array([j.kind == "continuous" for j in movable], dtype=bool)
        self.prismatic = np.array([j.kind == "prismatic" for j in movable], dtype=bool)
        # per joint: origin rotation pre-multiplied by the rotation taking z onto the axis (so every
        # revolute joint turns about its local z), the axis change back, and the origin translation
        self._steps = []
        column = 0
        for j in joints:
            origin = rpy_matrix(*j.rpy)
            align = _z_onto(np.asarray(j.axis)) if j.kind in ("revolute", "continuous") else np.eye(3)
            aligned = bool(np.array_equal(align, np.eye(3)))
            self._steps.append((j.kind, column if j.kind in MOVABLE else None, np.asarray(j.xyz, float),
                                origin @ align, None if aligned else align.T, np.asarray(j.axis, float)))
            column += j.kind in MOVABLE
        # a joint's axis is fixed by its own motion, so in its child link's frame it is the URDF axis as written
        # (None: every one is its frame's z, the common case)
        self._movable_frames = [i for i, step in enumerate(self._steps) if step[1] is not None]
        local = np.array([self._steps[i][5] for i in self._movable_frames]).reshape(-1, 3)
        self._local_axes = None if np.all(local == (0.0, 0.0, 1.0)) else local
        self._tracked: dict[bytes, tuple] = {}  # track's last poses (q's bytes -> its joint axes and frames)

    @classmethod
    def from_urdf(cls, path: str | os.PathLike[str], tip: str | None = None, root: str | None = None) -> "Chain":
        """Read the chain from ``root`` (default: the URDF's root link) to ``tip`` (default: the only leaf)."""
        path = Path(path)
        label = f"URDF {str(path)!r}"
        if not path.is_file():
            raise AsqError(f"{label} does not exist")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise AsqError(f"cannot read {label}: {exc}") from None
        return cls.from_string(text, tip, root, label, name=path.stem)

    @classmethod
    def from_string(cls, text: str, tip: str | None = None, root: str | None = None, label: str = "URDF",
                    name: str = "") -> "Chain":
        """:meth:`from_urdf` for a URDF document given as text."""
        links, joints = parse_urdf(text, label)
        by_child = {}
        for j in joints:
            if j.child in by_child:
                raise AsqError(f"{label}: link {j.child!r} has two parent joints")
            by_child[j.child] = j
        unknown = sorted({n for j in joints for n in (j.parent, j.child)} - set(links))
        if unknown:
            raise AsqError(f"{label}: joints name links that do not exist: {', '.join(unknown)}")
        roots = [n for n in links if n not in by_child]
        if len(roots) != 1:
            raise AsqError(f"{label} has {len(roots)} root links ({', '.join(roots)}); expected one")
        parents = {j.parent for j in joints}
        if tip is None:
            leaves = [n for n in links if n not in parents]
            if len(leaves) != 1:
                raise AsqError(f"{label} branches into {len(leaves)} leaves ({', '.join(leaves)}); "
                               "choose the chain's tip link")
            tip = leaves[0]
        if tip not in links:
            raise AsqError(f"{label} has no link {tip!r}; links: {', '.join(links)}")
        start = root or roots[0]
        chain, link = [], tip
        while link != start:
            if link not in by_child:
                raise AsqError(f"{label}: link {tip!r} does not descend from {start!r}")
            chain.append(by_child[link])
            link = by_child[link].parent
        return cls(chain[::-1], name=name)

    def check(self, q: np.ndarray) -> np.ndarray:
        """``q`` as an (..., dof) float array; refuses another width and NaN or infinite values."""
        q = np.asarray(q, dtype=float)
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise AsqError(f"joint values must be an (N, {self.dof}) array, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise AsqError("joint values contain NaN or infinite numbers")
        return q

    def within_limits(self, q: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        """True where every joint of (..., dof) ``q`` is inside its range."""
        return np.all((q >= self.lower - tolerance) & (q <= self.upper + tolerance), axis=-1)

    def forward_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (..., L, 3) and rotations (..., L, 3, 3) of :attr:`link_names` in the root frame.

        Vectorised over configurations: rotations are kept as three column blocks
        of shape (3, N), and each constant joint matrix is applied as a sum of
        those blocks that skips zero entries (URDF origins are mostly signed
        permutations), a fraction of a general batched matrix product. The
        results are transposed views of frame-major buffers (not C-contiguous).
        """
        q = self.check(q)
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.dof).T  # (dof, n)
        n = flat.shape[1]
        count = len(self.joints)
        pos = np.empty((count, 3, n))
        rot = np.empty((count, 3, 3, n))  # frame, column, row, configuration
        cols = [np.zeros((3, n)) for _ in range(3)]
        for k in range(3):
            cols[k][k] = 1.0
        p = np.zeros((3, n))
        cos, sin = np.cos(flat), np.sin(flat)
        for i, (kind, column, xyz, turn, back, axis) in enumerate(self._steps):
            p = p + _combine(cols, xyz)
            m = [_combine(cols, turn[:, j]) for j in range(3)]
            if kind in ("revolute", "continuous"):
                c, s = cos[column], sin[column]
                m = [m[0] * c + m[1] * s, m[1] * c - m[0] * s, m[2]]
                if back is not None:
                    m = [_combine(m, back[:, j]) for j in range(3)]
            elif kind == "prismatic":
                p = p + _combine(m, axis) * flat[column]
            cols = [np.broadcast_to(c, (3, n)) if np.ndim(c) == 0 else c for c in m]
            pos[i] = p
            for k in range(3):
                rot[i, k] = cols[k]
        pos = np.moveaxis(pos, -1, 0)
        rot = rot.transpose(3, 0, 2, 1)
        if len(lead) != 1:
            return pos.reshape(lead + (count, 3)), rot.reshape(lead + (count, 3, 3))
        return pos, rot

    def _few_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forward_kinematics` of a few (n, dof) configurations by plain batched 3×3 products.

        For one pose (the dragged arm) numpy's per-call overhead is what counts, and
        these few products per joint beat the column blocks by about three times.
        """
        n = len(q)
        c, s = np.cos(q), np.sin(q)
        turns = np.zeros((n, self.dof, 3, 3))
        turns[..., 0, 0], turns[..., 0, 1], turns[..., 1, 0], turns[..., 1, 1] = c, -s, s, c
        turns[..., 2, 2] = 1.0
        pos = np.empty((n, len(self.joints), 3))
        rot = np.empty((n, len(self.joints), 3, 3))
        r, p = np.broadcast_to(np.eye(3), (n, 3, 3)), np.zeros((n, 3))
        for i, (kind, column, xyz, turn, back, axis) in enumerate(self._steps):
            p = p + r @ xyz
            r = r @ turn
            if kind in ("revolute", "continuous"):
                r = r @ turns[:, column]
                if back is not None:
                    r = r @ back
            elif kind == "prismatic":
                p = p + (r @ axis) * q[:, column, None]
            pos[:, i], rot[:, i] = p, r
        return pos, rot

    def tip_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The last link's position (3,) and rotation (3, 3) at one configuration ``q`` (dof,).

        By plain 3×3 products (:meth:`_few_frames`): a third of :meth:`forward_kinematics`' cost for one pose
        (about 80 against 250 us for the FR3 here), for a dragged arm's every pose. They agree with
        :meth:`forward_kinematics` to about 1e-15, not bit for bit."""
        pos, rot = self._few_frames(self.check(q).reshape(1, self.dof))
        return pos[0, -1], rot[0, -1]

    def link_index(self, link: str | None) -> int:
        """Column of ``link`` in FK's output (``None``: the tip)."""
        if link is None:
            return len(self.joints) - 1
        if link not in self.link_names:
            raise AsqError(f"link {link!r} is not on the chain; its links: {', '.join(self.link_names)}")
        return self.link_names.index(link)

    def _joint_axes(self, q: np.ndarray, few: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World axes (N, dof, 3) and origins (N, dof, 3) of the movable joints, and the FK of ``q`` (N, dof).

        ``few``: up to :data:`SMALL_BATCH` rows take plain 3×3 products (:meth:`_few_frames`), faster for a dragged
        arm's one pose; they agree with :meth:`forward_kinematics` to about 1e-15, not bit for bit, so only
        :meth:`track` asks for them: pools, features and the IK of recordings keep the one path whatever their
        batch size, and with it their bits."""
        pos, rot = self._few_frames(q) if few and len(q) <= SMALL_BATCH else self.forward_kinematics(q)
        frames, local = self._movable_frames, self._local_axes
        if local is None:
            axes = rot[:, frames][..., 2]  # the common case: every axis is its frame's z
        else:
            axes = np.einsum("nfij,fj->nfi", rot[:, frames], local)
        return axes, pos[:, frames], pos, rot

    def jacobian(self, q: np.ndarray, link: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Geometric Jacobian (N, 6, dof) of ``link``'s origin (linear rows first), with its FK."""
        q = self.check(q).reshape(-1, self.dof)
        target = self.link_index(link)
        axes, origins, pos, rot = self._joint_axes(q)
        upstream = self._upstream(target)
        linear = np.where(self.prismatic[None, :, None], axes, np.cross(axes, pos[:, target][:, None, :] - origins))
        angular = np.where(self.prismatic[None, :, None], 0.0, axes)
        jac = np.concatenate([linear, angular], axis=2) * upstream[None, :, None]
        return jac.transpose(0, 2, 1), pos, rot

    def _upstream(self, target: int) -> np.ndarray:
        """Which movable joints come before frame ``target`` (only they move it)."""
        columns = [step[1] for step in self._steps[: target + 1] if step[1] is not None]
        mask = np.zeros(self.dof)
        mask[columns] = 1.0
        return mask

    def _windows(self) -> tuple[np.ndarray, np.ndarray]:
        """For each revolute joint with limits, the start w of a 2π window [w, w + 2π) holding its range.

        w is the limit rounded down to a multiple of π/2 (0 for Jaco's ranges, which
        lie in [0, 2π); −π for the Franka's), so that wrapping into the window and
        clipping to the limits keeps an angle that is only off by whole turns.
        """
        revolute = ~self.continuous & ~self.prismatic & np.isfinite(self.lower)
        start = np.where(revolute, np.floor(np.where(revolute, self.lower, 0.0) / (np.pi / 2)) * (np.pi / 2), 0.0)
        windowed = revolute & (self.upper < start + 2 * np.pi)
        return windowed, start

    def wrap(self, q: np.ndarray) -> np.ndarray:
        """Continuous joints into [−π, π); limited revolute joints into their 2π window (whole turns only)."""
        q = np.asarray(q, dtype=float)
        windowed, start = self._windows()
        return np.where(windowed, np.mod(q - start, 2 * np.pi) + start,
                        np.where(self.continuous, np.mod(q + np.pi, 2 * np.pi) - np.pi, q))

    def random_configurations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` configurations drawn uniformly within the limits (continuous joints in [−π, π))."""
        low = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        high = np.where(np.isfinite(self.upper), self.upper, np.pi)
        return rng.uniform(low, high, size=(n, self.dof))

    def inverse_kinematics(
        self,
        targets: np.ndarray,
        q0: np.ndarray,
        link: str | None = None,
        axis: int | None = None,
        direction: np.ndarray | None = None,
        iterations: int = 150,
        damping: float = 0.05,
        axis_weight: float = 0.3,
        max_step: float = 0.3,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Damped least squares IK for many targets at once, inside the joint limits.

        Each iteration takes the step Jᵀ(JJᵀ + λ²I)⁻¹e (clipped to ``max_step`` rad per
        joint), then wraps limited revolute joints by whole turns into their window
        and clips them to their limits (continuous joints turn freely and are wrapped
        into [−π, π) at the end).

        Parameters
        ----------
        targets: (M, 3) positions of ``link`` (default: the tip) in the root frame.
        q0: (M, dof) starting configurations.
        axis, direction: optionally, the column (0 x, 1 y, 2 z) of ``link``'s
            rotation that should point along the world ``direction`` (e.g. the
            cup's up axis along world up), weighted by ``axis_weight``.

        Returns
        -------
        q (M, dof), within the limits, and the remaining position error (M,) in metres.
        """
        targets = np.asarray(targets, dtype=float)
        q = self.check(q0).reshape(-1, self.dof).copy()
        if targets.shape != (len(q), 3):
            raise AsqError(f"targets must be ({len(q)}, 3), got {targets.shape}")
        constrained = axis is not None and direction is not None
        if constrained:
            direction = np.asarray(direction, dtype=float)
        target = self.link_index(link)
        upstream = self._upstream(target)[None, :, None]
        windowed, start = self._windows()
        limited = np.isfinite(self.lower) & ~self.continuous
        eye = np.eye(6 if constrained else 3)
        for _ in range(iterations):
            axes, origins, pos, rot = self._joint_axes(q)
            tool = pos[:, target]
            j_pos = np.where(self.prismatic[None, :, None], axes, np.cross(axes, tool[:, None, :] - origins))
            err = targets - tool
            if constrained:
                current = rot[:, target, :, axis]
                j_axis = np.where(self.prismatic[None, :, None], 0.0, np.cross(axes, current[:, None, :]))
                jac = np.concatenate([j_pos, axis_weight * j_axis], axis=2)  # (M, dof, 6)
                err = np.concatenate([err, axis_weight * (direction - current)], axis=1)
            else:
                jac = j_pos
            if not np.all(upstream):
                jac = jac * upstream
            jac = jac.transpose(0, 2, 1)
            jjt = jac @ jac.transpose(0, 2, 1) + damping**2 * eye
            step = jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, err[..., None])
            q = q + np.clip(step[..., 0], -max_step, max_step)
            q = np.where(windowed, np.clip(np.mod(q - start, 2 * np.pi) + start, self.lower, self.upper),
                         np.where(limited, np.clip(q, self.lower, self.upper), q))
        q = self.wrap(q)
        q = np.where(limited, np.clip(q, self.lower, self.upper), q)  # undo a last-bit overshoot of the wrap
        return q, np.linalg.norm(targets - self.forward_kinematics(q)[0][:, target], axis=1)

    def track(
        self,
        q: np.ndarray,
        position: np.ndarray,
        direction: np.ndarray | None = None,
        *,
        link: str | None = None,
        axis: int = 2,
        tolerance: float = 1e-3,
        alignment: float = np.radians(0.5),
        max_iterations: int = 6,
        max_travel: float | np.ndarray = 0.5,
        min_step: float = 1e-4,
        damping: float = 0.05,
        axis_weight: float = 0.3,
        max_step: float = 0.3,
    ) -> Tracked:
        """Follow a moving target from the current pose: the IK for a dragged point, cheap and bounded.

        The same damped least squares step as :meth:`inverse_kinematics`, warm-started at
        ``q`` and stopped, row by row, as soon as ``link`` is within ``tolerance`` of
        ``position`` and its ``axis`` column within ``alignment`` of ``direction`` (a row
        already there takes no step: one FK). A target out of reach costs at most
        ``max_iterations`` steps, and a row stops early once a step would move no joint
        by ``min_step`` (it stalled: at the edge of the reach or against a limit).

        Unlike :meth:`inverse_kinematics`, joints are clipped to their limits, never
        wrapped by whole turns (a wrap near a limit would swing the arm across its
        range), and no joint moves further than ``max_travel`` from ``q`` in one call,
        so the arm cannot jump. The result is the best configuration met (the cost is
        the damped least squares one: squared position error plus ``axis_weight``² times
        the squared axis error), so it is never worse than ``q`` itself.

        Parameters
        ----------
        q: (dof,) or (M, dof) current configurations; first clipped into the limits.
        position: (3,) or (M, 3) targets of ``link`` (default: the tip) in the root frame.
        direction: optionally, (3,) or (M, 3) world directions for ``link``'s rotation
            column ``axis`` (0 x, 1 y, 2 z), e.g. the cup's up axis along the gizmo's.
        tolerance, alignment: converged within this distance (m) and angle (rad).
        max_travel: the most any joint may move in this call (rad or m; scalar or (dof,)).

        Returns
        -------
        A :class:`Tracked`, shaped like the input (no leading axis for a (dof,) ``q``).

        Example
        -------
        >>> arm = Chain.from_string('''<robot name="two"><link name="base"/><link name="upper"/><link name="hand"/>
        ...   <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
        ...     <origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1"/></joint>
        ...   <joint name="wrist" type="fixed"><parent link="upper"/><child link="hand"/><origin xyz="0.4 0 0"/></joint>
        ... </robot>''')
        >>> out = arm.track(np.zeros(1), [0.4 * np.cos(0.1), 0.0, 0.3 - 0.4 * np.sin(0.1)])  # 4 cm down the arc
        >>> bool(out.converged), int(out.iterations), round(float(out.q[0]), 3), bool(out.error < 1e-3)
        (True, 1, 0.098, True)
        """
        q = self.check(q)
        lead = q.shape[:-1]
        limited = np.isfinite(self.lower) & ~self.continuous
        low, high = np.where(limited, self.lower, -np.inf), np.where(limited, self.upper, np.inf)
        start = np.clip(q.reshape(-1, self.dof), low, high)
        m = len(start)
        goal = self._per_row(position, lead, m, "position")
        constrained = direction is not None
        if constrained:
            aim = self._per_row(direction, lead, m, "direction")
            norm = np.linalg.norm(aim, axis=1, keepdims=True)
            if np.any(norm == 0):
                raise AsqError("direction must not be zero")
            aim = aim / norm
        if axis not in (0, 1, 2):
            raise AsqError(f"axis must be 0, 1 or 2 (x, y, z), got {axis!r}")
        if max_iterations < 0:
            raise AsqError(f"max_iterations must be at least 0, got {max_iterations}")
        travel = np.broadcast_to(np.asarray(max_travel, dtype=float), (self.dof,))
        low, high = np.maximum(start - travel, low), np.minimum(start + travel, high)
        target = self.link_index(link)
        upstream = self._upstream(target)[None, :, None]
        eye = damping**2 * np.eye(6 if constrained else 3)

        best, best_cost = start.copy(), np.full(m, np.inf)
        error, tilt = np.zeros(m), np.zeros(m)
        iterations = np.zeros(m, dtype=int)
        rows, moving = np.arange(m), start
        # one pose tracked call after call starts where the last call ended: its frames are known already
        known = self._tracked.get(start.tobytes()) if m == 1 else None
        for done_steps in range(max_iterations + 1):
            axes, origins, pos, rot = (known if known is not None and done_steps == 0
                                       else self._joint_axes(moving, few=True))
            if m == 1:
                last = (moving, axes, origins, pos, rot)
            tool = pos[:, target]
            e = goal[rows] - tool
            cost = np.einsum("ij,ij->i", e, e)
            distance = np.sqrt(cost)
            if constrained:
                current = rot[:, target, :, axis]
                e_axis = aim[rows] - current
                sine = _cross(current, aim[rows])
                angle = np.arctan2(np.sqrt(np.einsum("ij,ij->i", sine, sine)), np.einsum("ij,ij->i", current, aim[rows]))
                cost = cost + axis_weight**2 * np.einsum("ij,ij->i", e_axis, e_axis)
            else:
                angle = np.zeros(len(rows))
            done = (distance <= tolerance) & (angle <= alignment)
            take = done | (cost < best_cost[rows])  # a converged pose is the answer even if another cost less
            kept = rows[take]
            best[kept], best_cost[kept], error[kept], tilt[kept] = moving[take], cost[take], distance[take], angle[take]
            going = ~done
            if done_steps == max_iterations or not going.any():
                break
            rows, moving, e = rows[going], moving[going], e[going]
            axes, origins, tool = axes[going], origins[going], tool[going]
            jac = np.where(self.prismatic[None, :, None], axes, _cross(axes, tool[:, None, :] - origins))
            if constrained:
                current = current[going]
                j_axis = np.where(self.prismatic[None, :, None], 0.0, _cross(axes, current[:, None, :]))
                jac = np.concatenate([jac, axis_weight * j_axis], axis=2)  # (M, dof, 6)
                e = np.concatenate([e, axis_weight * e_axis[going]], axis=1)
            jac = jac * upstream  # (M, dof, k): transposed Jacobian
            step = jac @ np.linalg.solve(jac.transpose(0, 2, 1) @ jac + eye, e[..., None])
            nxt = np.clip(moving + np.clip(step[..., 0], -max_step, max_step), low[rows], high[rows])
            moves = np.abs(nxt - moving).max(axis=1) >= min_step
            if not moves.any():
                break
            rows, moving = rows[moves], nxt[moves]
            iterations[rows] += 1
        if m == 1 and np.array_equal(last[0], best):
            if len(self._tracked) >= TRACKED_POSES:
                self._tracked.clear()
            self._tracked[best.tobytes()] = last[1:]
        converged = (error <= tolerance) & (tilt <= alignment)
        return Tracked(best.reshape(lead + (self.dof,)), error.reshape(lead), tilt.reshape(lead),
                       iterations.reshape(lead), converged.reshape(lead))

    @staticmethod
    def _per_row(values, lead: tuple[int, ...], m: int, name: str) -> np.ndarray:
        """(M, 3) rows of a (3,) or (..., 3) argument of :meth:`track`, checked finite and broadcast over q's rows."""
        values = np.asarray(values, dtype=float)
        try:
            rows = np.broadcast_to(values, lead + (3,)).reshape(m, 3)
        except ValueError:
            raise AsqError(f"{name} must be (3,) or {lead + (3,)}, got {values.shape}") from None
        if not np.all(np.isfinite(rows)):
            raise AsqError(f"{name} contains NaN or infinite numbers")
        return rows


@dataclass(frozen=True)
class Tracked:
    """What :meth:`Chain.track` reached, per row (arrays shaped like its ``q`` without the last axis).

    q: the configuration to show (the best met, within the limits and ``max_travel`` of the start).
    error: the link's remaining distance to the target (m); tilt: its axis' angle to the direction (rad).
    iterations: damped least squares steps taken; converged: error and tilt within their tolerances.
    """

    q: np.ndarray
    error: np.ndarray
    tilt: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a·b of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _rpy_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The wxyz quaternion of :func:`rpy_matrix` (Rz(yaw)·Ry(pitch)·Rx(roll))."""
    def about(k: int, angle: float) -> np.ndarray:
        out = np.zeros(4)
        out[0], out[1 + k] = np.cos(angle / 2), np.sin(angle / 2)
        return out

    return _quaternion_product(_quaternion_product(about(2, yaw), about(1, pitch)), about(0, roll))


class JointPoses:
    """Each URDF joint's child frame in its parent link's frame: what a scene graph of the robot (viser's frames,
    one per joint) is given to pose it, computed straight from the joints rather than through yourdfpy.

    A joint's transform depends on its own value only: the origin, then a turn about (or a slide along) its axis.
    Works for any tree of joints; q's columns name the joints that move (any other joint is held at 0). So only
    the frames of :attr:`turning` joints (their rotation) and :attr:`sliding` ones (their position) ever change:
    a view need not send the others again.

    Example
    -------
    >>> _, joints = parse_urdf('''<robot name="r"><link name="a"/><link name="b"/>
    ...   <joint name="j" type="continuous"><parent link="a"/><child link="b"/><origin xyz="0 0 1"/>
    ...   <axis xyz="0 0 1"/></joint></robot>''')
    >>> wxyz, xyz = JointPoses(joints, ["j"])(np.array([np.pi]))
    >>> np.round(wxyz, 6).tolist(), xyz.tolist()
    ([[0.0, 0.0, 0.0, 1.0]], [[0.0, 0.0, 1.0]])
    """

    def __init__(self, joints: list[Joint], columns: list[str] | tuple[str, ...]) -> None:
        self.names = tuple(j.name for j in joints)
        index = {name: k for k, name in enumerate(columns)}
        unknown = sorted(set(columns) - set(self.names))
        if unknown:
            raise AsqError(f"no joint named {', '.join(unknown)}")
        self.dof = len(columns)
        self._column = np.array([index.get(j.name, -1) if j.kind in MOVABLE else -1 for j in joints])
        turns = np.array([j.kind in ("revolute", "continuous") for j in joints]) & (self._column >= 0)
        slides = np.array([j.kind == "prismatic" for j in joints]) & (self._column >= 0)
        self._origin_wxyz = np.array([_rpy_quaternion(*j.rpy) for j in joints])
        self._xyz = np.array([j.xyz for j in joints], dtype=float)
        axes = np.array([j.axis for j in joints], dtype=float)
        self._half_turn = 0.5 * turns  # q / 2 is the half-angle of a turn; 0 for the rest
        self._turn_axis = axes * turns[:, None]
        self._slide = np.array([rpy_matrix(*j.rpy) @ a for j, a in zip(joints, axes)]) * slides[:, None]
        self._moving = self._column >= 0
        #: the joints whose rotation, and those whose position, follow q: the only frames a new q can move
        self.turning = tuple(int(k) for k in np.flatnonzero(turns))
        self.sliding = tuple(int(k) for k in np.flatnonzero(slides))

    @classmethod
    def from_urdf(cls, path: str | os.PathLike[str], columns: list[str] | tuple[str, ...]) -> "JointPoses":
        """Every joint of the URDF at ``path``, in the document's order (yourdfpy's ``joint_map`` order)."""
        text = Path(path).read_text(encoding="utf-8")
        if ET.fromstring(text).find("joint/mimic") is not None:
            raise AsqError(f"URDF {str(path)!r} has mimic joints, which JointPoses does not follow")
        return cls(parse_urdf(text, f"URDF {str(path)!r}")[1], columns)

    def __call__(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit quaternions wxyz (..., J, 4) and positions (..., J, 3) of every joint's child in its parent,
        at (..., dof) ``q``."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.dof,):
            raise AsqError(f"joint values must be (..., {self.dof}), got shape {q.shape}")
        value = np.where(self._moving, q[..., self._column], 0.0)  # (..., J)
        half = value * self._half_turn
        turn = np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * self._turn_axis], axis=-1)
        return _quaternion_product(self._origin_wxyz, turn), self._xyz + value[..., None] * self._slide
