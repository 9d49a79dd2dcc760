"""Dragging the cup: the gizmo's position and tilt, through the chain's IK, move the participant's arm; the
arm's start pose; where the cup is (at a target or not)."""

from __future__ import annotations

import time

import numpy as np

from ...errors import AsqError
from ..takes import TakeRules
from .model import UP, ArmSession
from .recording import MAX_TAKE_S

#: how near (metres, tool position to target) the cup must be to count as at a target (:meth:`ArmView.at_target`),
#: unless the study file says otherwise (``[demonstrations] target_tolerance``, which the server hands the view)
TARGET_TOLERANCE = TakeRules().target_tolerance
IK_ITERATIONS = 25  # per round, warm-started from the previous configuration
IK_ROUNDS = 6
IK_TOLERANCE = 1e-3  # metres
MAX_LIFT = 0.4  # metres above the table top: the highest the cup is taken


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


class Drag:
    """Dragging the cup and the IK: a part of :class:`~asqrl.study.arm.view.ArmView`."""

    def at_target(self, participant: int) -> str | None:
        """The target the participant's cup is at: the nearest within :attr:`tolerance` of the tool's
        position (straight-line distance, height included), or None."""
        session = self.session(participant)
        with session.lock:
            return self._at(session.q)

    def _at(self, q: np.ndarray) -> str | None:
        targets = self.scene.endpoints.targets
        if not targets:
            return None
        names = list(targets)
        gap = np.linalg.norm(np.array([targets[n] for n in names], dtype=float) - self._tool(q), axis=1)
        nearest = int(np.argmin(gap))
        return names[nearest] if gap[nearest] <= self.tolerance else None

    def _ik(self, q: np.ndarray, position: np.ndarray, up: np.ndarray) -> np.ndarray:
        axis = "xyz".index(self.scene.upright)
        out = q[None]
        for _ in range(IK_ROUNDS):  # a few iterations at a time: small moves stop early, big jumps get more
            out, err = self.chain.inverse_kinematics(position[None], out, link=self.scene.tool, axis=axis,
                                                     direction=up, iterations=IK_ITERATIONS)
            if err[0] < IK_TOLERANCE:
                break
        return out[0]

    def _start_position(self) -> np.ndarray:
        ends = self.scene.endpoints
        return np.asarray(ends.start if ends.start is not None else ends.box.mean(axis=1), dtype=float)

    def _start_configuration(self, candidates: int = 32, steps: int = 20) -> np.ndarray:
        """The arm's pose at the start: of several IK solutions (tool at the start, upright), the one from which
        dragging the cup straight to every target keeps up best (joint limits stop some of them halfway)."""
        from ...envs.arm.pool import reach

        start = self._start_position()
        q, ok = reach(self.chain, self.scene, start[None].repeat(candidates, axis=0), np.random.default_rng(0))
        if not ok.any():
            raise AsqError("the arm cannot reach the scene's start position upright")
        q = q[ok]
        goals = np.array(list(self.scene.endpoints.targets.values()) or [start], dtype=float)
        n, m = len(q), len(goals)
        path_q = np.repeat(q, m, axis=0)
        goal = np.tile(goals, (n, 1))
        axis = "xyz".index(self.scene.upright)
        for s in np.linspace(0, 1, steps + 1)[1:]:
            path_q, err = self.chain.inverse_kinematics(start + s * (goal - start), path_q, link=self.scene.tool,
                                                        axis=axis, direction=UP, iterations=IK_ITERATIONS)
        worst = err.reshape(n, m).max(axis=1)
        return q[int(np.argmin(worst))]

    def _tool(self, q: np.ndarray) -> np.ndarray:
        return self.arm.tool_frames(q)[2]

    def _gizmo_wxyz(self, q: np.ndarray) -> np.ndarray:
        """The gizmo's orientation: its z axis along the cup's up axis, its red and green arrows level and 45
        degrees either side of the default camera's line of sight, so that from the default view both of its
        upright planes, with their squares and tilt rings, are seen half open rather than edge on."""
        back = self._view_axes()[0]
        yaw = np.arctan2(back[1], back[0]) - np.pi / 4
        w1, v1 = np.cos(yaw / 2), np.array([0.0, 0.0, np.sin(yaw / 2)])
        up = self.arm.tool_frames(q)[3][:, "xyz".index(self.scene.upright)]
        axis = np.cross(UP, up)
        s, c = np.linalg.norm(axis), float(np.dot(UP, up))
        if s < 1e-9:
            return np.array([w1, *v1])
        angle = np.arctan2(s, c)
        w0, v0 = np.cos(angle / 2), np.sin(angle / 2) * axis / s  # the tilt, after the yaw
        return np.array([w0 * w1 - v0 @ v1, *(w0 * v1 + w1 * v0 + np.cross(v0, v1))])

    def move(self, participant: int, position, wxyz=None) -> np.ndarray:
        """Move the participant's cup towards ``position`` (and the tilt ``wxyz``); returns the arm's q."""
        session = self.session(participant)
        with session.lock:
            if session.playing:
                return session.q
            axis = "xyz".index(self.scene.upright)
            up = _rotation(wxyz)[:, 2] if wxyz is not None else self.arm.tool_frames(session.q)[3][:, axis]
            q = self._ik(session.q, self._on_table(np.asarray(position, dtype=float)), up)
            session.q = q
            if session.recording:
                now = time.monotonic() - session.t0
                if now > MAX_TAKE_S:
                    self._stop(session)
                else:
                    session.t.append(now)
                    session.samples.append(q.tolist())
            self._show(session, q)
            return q

    def _on_table(self, position: np.ndarray) -> np.ndarray:
        """Where the cup is asked to go, kept over the table and at most :data:`MAX_LIFT` above it: a handle dragged
        at a grazing angle can ask for a point metres away, and the arm would swing off after it."""
        sc = self.scene
        low, high = sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2
        return np.array([*np.clip(position[:2], low, high),
                         np.clip(position[2], sc.table_top, sc.table_top + MAX_LIFT)])

    def _dragged(self, session: ArmSession, gizmo, phase: str = "update") -> None:
        """A drag of the cup's gizmo (``phase``: viser's start, update or end); grabs and releases are events."""
        if phase == "start" and self.on_event is not None:
            self.on_event(session.participant, "grab", "recording" if session.recording else "")
        self.move(session.participant, np.asarray(gizmo.position), np.asarray(gizmo.wxyz))
        if phase == "end":  # the gizmo goes back onto the cup: where the arm took it, if not quite where it was pulled
            with session.lock:
                q = session.q
                gizmo.position, gizmo.wxyz = tuple(self._tool(q)), tuple(self._gizmo_wxyz(q))
                at = self._at(q)
            if self.on_event is not None:
                self.on_event(session.participant, "release", f"at {at}" if at else "")
