"""Dragging the cup: the gizmo's position and tilt, through the chain's IK, move the participant's arm; the
arm's start pose; where the cup is (at a target or not)."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...errors import AsqError
from ..takes import TakeRules
from .model import UP, ArmSession
from .reach import TOLERANCE, Reached
from .recording import MAX_TAKE_S

#: how near (metres, tool position to target) the cup must be to count as at a target (:meth:`ArmView.at_target`),
#: unless the study file says otherwise (``[demonstrations] target_tolerance``, which the server hands the view)
TARGET_TOLERANCE = TakeRules().target_tolerance
IK_ITERATIONS = 25  # for the start pose's trial drags (a drag itself: Reach.solve, in tiers)
IK_TOLERANCE = TOLERANCE  # metres
MAX_LIFT = 0.4  # metres above the table top: the highest the cup is taken
#: metres: the cup's gizmo sits this far above the cup, so that at a target its handles are drawn clear of the
#: target's disc and letter on the table below (from the default camera they would lie right over them)
GIZMO_LIFT = 0.16
#: the most the gizmo's rings may tilt the cup from upright (radians): on its side at most, never upside down (a
#: ring turned on had it at 111 degrees); a practice take can still spill (beyond the scene's 15 degrees)
MAX_TILT = np.radians(90.0)
SETTLING = 1e-3  # metres: a turn that brought the cup this much nearer its target is followed by another
SETTLE_TURNS = 20  # at most, for one target (a bounded IK converges in a few; out of reach, it stalls at once)
DRAG_THREADS = 2  # our threads that solve drags: one slow turn (a target out of reach) never stops everyone's
TOOL_POSES = 256  # the tool poses remembered by the arm's configuration (a turn asks for the same pose 4-5 times)

log = logging.getLogger("asqrl.study")


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def capped_tilt(up: np.ndarray) -> np.ndarray:
    """The cup's up axis ``up`` (unit), turned back towards upright, about the same level axis, to at most
    :data:`MAX_TILT` from it."""
    c = float(up @ UP)
    if c >= np.cos(MAX_TILT):
        return up
    level = up - c * UP
    n = float(np.linalg.norm(level))
    side = level / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])  # straight down: over any side
    return np.cos(MAX_TILT) * UP + np.sin(MAX_TILT) * side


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

    def _solve(self, session: ArmSession, goal: np.ndarray, up: np.ndarray) -> Reached:
        """The arm's pose for the cup at ``goal`` (over the table already) with its up axis along ``up``: the
        drag's IK in tiers, warm from the arm's pose, each result checked (:meth:`asqrl.study.arm.reach.Reach.solve`)."""
        return self.reach.solve(session.q, goal, up, session.missed)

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
        return self._tool_pose(q)[0]

    def _tool_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tool's position (3,) and rotation (3, 3) with the arm at ``q``, read-only.

        A drag's turn needs them for its pose four or five times (how near the target, the markers, the gizmo's
        tilt, the next turn's start), and one pose's forward kinematics was a quarter of the turn's time in a
        profile of twelve dragging: each pose is computed once, by the chain's FK for one pose
        (:meth:`~asqrl.robots.Chain.tip_pose`, which agrees with the features' to about 1e-15), and remembered (the
        last :data:`TOOL_POSES`, cleared when full; dict reads and writes are atomic)."""
        key = np.asarray(q, dtype=float).tobytes()
        pose = self._tool_poses.get(key)
        if pose is None:
            position, rotation = self.chain.tip_pose(q)
            position.flags.writeable = rotation.flags.writeable = False
            if len(self._tool_poses) >= TOOL_POSES:
                self._tool_poses.clear()
            pose = self._tool_poses[key] = (position, rotation)
        return pose

    def _handle(self, q: np.ndarray) -> tuple[float, float, float]:
        """Where the cup's gizmo sits for the arm at ``q``: :data:`GIZMO_LIFT` above the cup."""
        return tuple(self._tool(q) + [0.0, 0.0, GIZMO_LIFT])

    def _gizmo_wxyz(self, q: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
        """The gizmo's orientation: its z axis along the cup's up axis (or ``up``, the one the rings asked for), its
        red and green arrows level and 45 degrees either side of the default camera's line of sight, so that from
        the default view both of its upright planes, with their squares and tilt rings, are seen half open rather
        than edge on."""
        back = self._view_axes()[0]
        yaw = np.arctan2(back[1], back[0]) - np.pi / 4
        w1, v1 = np.cos(yaw / 2), np.array([0.0, 0.0, np.sin(yaw / 2)])
        if up is None:
            up = self._tool_pose(q)[1][:, "xyz".index(self.scene.upright)]
        axis = np.cross(UP, up)
        s, c = np.linalg.norm(axis), float(np.dot(UP, up))
        if s < 1e-9:
            return np.array([w1, *v1])
        angle = np.arctan2(s, c)
        w0, v0 = np.cos(angle / 2), np.sin(angle / 2) * axis / s  # the tilt, after the yaw
        return np.array([w0 * w1 - v0 @ v1, *(w0 * v1 + w1 * v0 + np.cross(v0, v1))])

    def move(self, participant: int, position, wxyz=None) -> np.ndarray:
        """Move the participant's cup towards ``position`` (and the tilt ``wxyz``, at most :data:`MAX_TILT`; None:
        the tilt last asked for); returns the arm's q. Where the arm cannot take the cup, it stays at the edge of its reach, or where it was,
        and the view shows a sign (:meth:`_sign`) until the cup can follow again."""
        session = self.session(participant)
        with session.lock:
            if session.playing:
                return session.q
            if wxyz is not None and not np.linalg.norm(wxyz) > 1e-6:  # no rotation (or NaN): the tilt last asked
                wxyz = None
            up = capped_tilt(_rotation(wxyz)[:, 2]) if wxyz is not None else session.up
            goal = self._on_table(np.asarray(position, dtype=float))
            reached = self._solve(session, goal, up)
            session.up, session.missed = up, reached.missed
            q = reached.q
            now = time.monotonic() - session.t0
            if session.recording:  # the take's samples until now are the pose held until now
                self._hold(session, min(now, MAX_TAKE_S))
            session.q = q
            if session.recording:
                self._trail(session)
            if session.recording and now > MAX_TAKE_S:
                self._stop(session)
            self._show(session, q)
            if not reached.reached or session.beyond:
                self._sign(session, None if reached.reached else goal)
            return q

    def _on_table(self, position: np.ndarray) -> np.ndarray:
        """Where the cup is asked to go, kept over the table and at most :data:`MAX_LIFT` above it: a handle dragged
        at a grazing angle can ask for a point metres away, and the arm would swing off after it."""
        return self.reach.on_table(position)

    def _reach_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box the cup stays in: over the table, from its top to :data:`MAX_LIFT` above it."""
        sc = self.scene
        return (np.array([*(sc.table_center - sc.table_size / 2), sc.table_top]),
                np.array([*(sc.table_center + sc.table_size / 2), sc.table_top + MAX_LIFT]))

    def _dragged(self, session: ArmSession, gizmo, phase: str = "update") -> None:
        """A drag of the cup's gizmo (``phase``: viser's start, update or end), on viser's event loop: cheap, it
        only hands the gizmo's latest pose to :attr:`drags`, which moves the arm when the participant's turn
        comes (:meth:`_drag_turn`). The cup is pulled to :data:`GIZMO_LIFT` below the gizmo."""
        self.drags.submit(session, gizmo, np.array(gizmo.position, dtype=float) - [0.0, 0.0, GIZMO_LIFT],
                          np.array(gizmo.wxyz, dtype=float), phase)

    def _drag_turn(self, turn: Turn) -> None:
        """One participant's turn on :attr:`drags`: the arm to the latest target; a drag's grab and release are
        events, once per drag however many starts and ends came."""
        session = turn.session
        if turn.began and not session.dragging and self.on_event is not None:
            self.on_event(session.participant, "grab", "recording" if session.recording else "")
        session.dragging = session.dragging or turn.began
        target = self._on_table(np.asarray(turn.position, dtype=float))
        before = float(np.linalg.norm(self._tool(session.q) - target))
        self.move(session.participant, turn.position, turn.wxyz)
        after = float(np.linalg.norm(self._tool(session.q) - target))
        # the IK is bounded (a few steps a turn), so a far jump (updates coalesced under load) takes a few turns:
        # the same target again after everyone else's turn, while each gets the cup nearer
        if after > IK_TOLERANCE and before - after > SETTLING and turn.tries < SETTLE_TURNS \
                and self.drags.again(turn):
            return
        if turn.ended:  # the gizmo goes back above the cup: where the arm took it, if not quite where it was pulled
            with session.lock:
                q = session.q
                turn.gizmo.position, turn.gizmo.wxyz = self._handle(q), tuple(self._gizmo_wxyz(q, session.up))
                at = self._at(q)
                if session.beyond:  # the gizmo is back above the cup: no point left that it cannot reach
                    self._sign(session, None)
            if session.dragging and self.on_event is not None:
                self.on_event(session.participant, "release", f"at {at}" if at else "")
            session.dragging = False


@dataclass
class Turn:
    """What one participant's next turn on a :class:`DragQueue` does: the gizmo's latest pose, and whether a drag
    began or ended since the last turn."""

    session: ArmSession
    gizmo: object
    position: np.ndarray
    wxyz: np.ndarray
    began: bool = False
    ended: bool = False
    tries: int = 0  # turns already taken towards this same target (see :meth:`DragQueue.again`)


class DragQueue:
    """The cup's drags, solved by a few threads of our own rather than viser's pool.

    Per participant only the latest gizmo pose is kept (an update replaces the one not yet solved, so a flood
    of updates costs one IK, not one each), at most one turn per participant runs at a time, and participants
    wait in one round-robin line, each in it once, so nobody's backlog delays anyone else's drag. :meth:`close`
    drops what is waiting (never solved) and lets the threads end; they are daemons, so no exit waits on them.
    """

    def __init__(self, work: Callable[[Turn], None], threads: int = DRAG_THREADS) -> None:
        self._work = work
        self._waiting: dict[int, Turn] = {}  # participant -> their next turn
        self._line: deque[int] = deque()  # participants with a turn waiting and none running, in order
        self._running: set[int] = set()
        self._ready = threading.Condition()
        self._closed = False
        self.turns = 0  # turns taken (tests and benchmarks read it)
        self._threads = [threading.Thread(target=self._serve, name=f"asq-drag-{i}", daemon=True)
                         for i in range(threads)]
        for thread in self._threads:
            thread.start()

    def submit(self, session: ArmSession, gizmo, position: np.ndarray, wxyz: np.ndarray, phase: str) -> None:
        """The gizmo's pose now, in a drag's ``phase`` (start, update or end): the participant's next turn."""
        who = session.participant
        with self._ready:
            if self._closed:
                return
            turn = self._waiting.get(who)
            if turn is None:
                turn = self._waiting[who] = Turn(session, gizmo, position, wxyz)
                if who not in self._running:
                    self._line.append(who)
                    self._ready.notify()
            turn.gizmo, turn.position, turn.wxyz = gizmo, position, wxyz
            if phase == "start":  # a new drag: a release still waiting belongs to the one before, already over
                turn.began, turn.ended = True, False
            elif phase == "end":
                turn.ended = True

    def again(self, turn: Turn) -> bool:
        """Queue ``turn``'s target once more for its participant (its grab is logged already), behind everyone
        waiting; False where it cannot be: the queue is closed, or a new drag has begun since (whose own turn
        comes next). A newer pose of the same drag waiting already supersedes it and takes over its release."""
        who = turn.session.participant
        with self._ready:
            if self._closed:
                return False
            waiting = self._waiting.get(who)
            if waiting is not None:
                if waiting.began:
                    return False
                waiting.ended = waiting.ended or turn.ended
                return True
            self._waiting[who] = Turn(turn.session, turn.gizmo, turn.position, turn.wxyz, ended=turn.ended,
                                      tries=turn.tries + 1)
            return True  # the participant's turn is running: _serve puts them at the back of the line after it

    def _serve(self) -> None:
        while True:
            with self._ready:
                while not self._line and not self._closed:
                    self._ready.wait()
                if self._closed:
                    return
                who = self._line.popleft()
                turn = self._waiting.pop(who)
                self._running.add(who)
            try:
                self._work(turn)
            except Exception:  # one participant's failed turn must not stop the drags of everyone else
                log.exception("3D view: a drag of participant %s", who)
            finally:
                with self._ready:
                    self.turns += 1
                    self._running.discard(who)
                    if who in self._waiting and not self._closed:  # more came meanwhile: to the back of the line
                        self._line.append(who)
                        self._ready.notify()

    def close(self, timeout: float = 1.0) -> None:
        """Drop every waiting turn and stop the threads (a turn being solved finishes: one IK, well under 1 s)."""
        with self._ready:
            self._closed = True
            self._waiting.clear()
            self._line.clear()
            self._ready.notify_all()
        for thread in self._threads:
            thread.join(timeout)
