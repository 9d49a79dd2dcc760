"""Recording takes: start, stop and redo, and the take held until the page submits it by its id (the server
records the take it holds, never samples the page sends)."""

from __future__ import annotations

import secrets
import time

import numpy as np

from ...errors import AsqError
from .model import ArmSession

MAX_TAKE_S = 120.0
#: Hz: a take's samples, on a fixed grid from its start, each the latest solved pose at its time, however many or
#: few IK solutions came between (under load fewer come, and the grid holds the pose reached)
SAMPLE_RATE = 30.0
#: metres: the take's path drawn in the scene gets a point each time the cup has moved this far from the last one
#: (a 120 s take at 30 Hz would be 3600 points, each update sent whole; a path round the table is about 300)
TRAIL_STEP = 0.01
#: the most points the drawn path keeps: past it every other point is dropped (the path's shape stays, at half its
#: detail), so a cup shaken back and forth for a whole take cannot make each update of it megabytes
TRAIL_POINTS = 600
TRAIL = (25, 25, 30)  # the participant's own path: near black, unlike the robot's dark blue rollout
TRAIL_WIDTH = 0.006  # metres: thinner than the rollout's (0.008), which it may run beside


class Recording:
    """Recording takes: a part of :class:`~asqrl.study.arm.view.ArmView`."""

    def record(self, participant: int, action: str, discard: bool = False) -> dict:
        """``start``, ``stop`` or ``redo`` (forget the take, back to the start) the participant's take.

        A take always starts with the cup at the start (the arm is put back there). Starting while a take is
        held throws that take away, so it needs ``discard`` (the page asks the participant first). The cup's path
        is drawn as the take is recorded and stays drawn after Stop, so that the participant sees which way their
        take went, until the take is redone, submitted or another is started.
        """
        session = self.session(participant)
        with session.lock:
            if action == "start":
                if session.playing:
                    raise AsqError("wait until the robot has finished showing its trajectory")
                if session.recording:
                    raise AsqError("a take is being recorded already: press Stop first")
                if session.take is not None and not discard:
                    raise AsqError("a recorded take is held: submit it, or confirm that it is to be thrown away")
                session.q = self.start_q.copy()
                self._show(session, session.q, move_gizmo=True)
                session.recording, session.t0, session.take = True, time.monotonic(), None
                session.t, session.samples = [0.0], [session.q.tolist()]
                self._forget_trail(session)
                session.trail = [self._tool(session.q)]
            elif action == "stop":
                if not session.recording:
                    raise AsqError("nothing is being recorded")
                self._stop(session)
            elif action == "redo":
                session.recording, session.take, session.t, session.samples = False, None, [], []
                session.q = self.start_q.copy()
                self._show(session, session.q, move_gizmo=True)
                self._forget_trail(session)
            else:
                raise AsqError("action must be start, stop or redo")
            return self.state(participant)

    def _hold(self, session: ArmSession, now: float) -> None:
        """Fill the take's grid (every 1/:data:`SAMPLE_RATE` s from its start) up to ``now`` (seconds into the
        take) with the pose held until then, the latest solved one (the caller holds the session's lock)."""
        first, last = len(session.t), int(now * SAMPLE_RATE)
        if last >= first:
            q = session.q.tolist()
            session.t.extend(k / SAMPLE_RATE for k in range(first, last + 1))
            session.samples.extend(list(q) for _ in range(first, last + 1))

    def _stop(self, session: ArmSession, interrupted: str | None = None) -> None:
        """End the take being recorded; ``interrupted`` says why, when the participant did not press Stop."""
        now = time.monotonic() - session.t0
        self._hold(session, min(now, MAX_TAKE_S))
        if now > session.t[-1]:  # the pose at the end, off the grid
            session.t.append(now)
            session.samples.append(session.q.tolist())
        session.recording = False
        self._trail(session, last=True)
        session.take = {"id": secrets.token_urlsafe(12), "t": session.t, "q": session.samples,
                        "interrupted": interrupted}
        session.t, session.samples = [], []
        if interrupted and self.on_event is not None:
            self.on_event(session.participant, "take interrupted", interrupted)

    def _trail(self, session: ArmSession, last: bool = False) -> None:
        """Add the cup's position to the take's path where it has moved :data:`TRAIL_STEP` from the path's last
        point (``last``: the take's end, always), and draw the path in every tab (the caller holds the lock)."""
        if not session.trail:
            return
        cup = self._tool(session.q)
        if not last and np.linalg.norm(cup - session.trail[-1]) < TRAIL_STEP:
            return
        if not np.array_equal(cup, session.trail[-1]):
            session.trail.append(cup)
            if len(session.trail) > TRAIL_POINTS:
                session.trail = session.trail[-1::-2][::-1]  # every other point, the latest kept
        for client, _, _ in list(session.clients.values()):
            self._draw_trail(client, session)

    @staticmethod
    def _draw_trail(client, session: ArmSession) -> None:
        """The take's path in one tab, as far as it has come (nothing before the cup has moved)."""
        if len(session.trail) < 2:
            return
        points = np.asarray(session.trail, dtype=float)
        segments = np.stack([points[:-1], points[1:]], axis=1)
        colours = np.full(segments.shape, TRAIL, dtype=np.uint8)
        handle = session.trails.get(client.client_id)
        if handle is None:
            session.trails[client.client_id] = client.scene.add_line_segments("/take/path", segments, colours,
                                                                              thickness=TRAIL_WIDTH)
        else:
            handle.points, handle.colors = segments, colours

    @staticmethod
    def _forget_trail(session: ArmSession) -> None:
        """Take the take's path out of every tab (the caller holds the session's lock)."""
        for handle in session.trails.values():
            handle.remove()
        session.trails.clear()
        session.trail = []

    def state(self, participant: int) -> dict:
        """What the page shows of the take: recording or not, and the take's length."""
        session = self.session(participant)
        with session.lock:
            take = session.take
            return {"recording": session.recording, "playing": session.playing, "showing": session.showing,
                    "views": len(session.clients),
                    "take": None if take is None else {"id": take["id"], "samples": len(take["t"]),
                                                       "duration_s": take["t"][-1] - take["t"][0],
                                                       "interrupted": take.get("interrupted")}}

    def take(self, participant: int) -> dict | None:
        """The recorded take (its id, t and q), if any."""
        session = self.session(participant)
        with session.lock:
            return None if session.take is None else dict(session.take)

    def submitted(self, participant: int) -> None:
        """The take is a demonstration now: forget it and put the arm back at the start."""
        self.record(participant, "redo")
