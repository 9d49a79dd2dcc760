"""Playback: the robot's rollout on the participant's arm, and "Show me", the explanation's counterfactual pair
played one path after the other."""

from __future__ import annotations

import threading
import time

import numpy as np

from ...errors import AsqError
from .model import UP, ArmSession
from .scene import TRACE_WIDTH, path_segments

#: the counterfactual pair's paths: "if it mattered" purple, "if it did not" teal (neither on the trace's scale)
PAIR = {"matters": (118, 42, 131), "ignored": (0, 150, 140)}
PAIR_SECONDS = 4.0  # how long the arm takes along each path of the pair
#: seconds the arm holds the rollout's last pose before it goes back to the start (it jumped back after 0.5 s, and
#: a newcomer could not tell where the robot had taken the cup)
ROLLOUT_HOLD = 2.5
ROLLOUT = (40, 60, 120)  # the rollout's path: dark blue, drawn as the arm plays it and left until the screen changes


class Playback:
    """Playback: a part of :class:`~asqrl.study.arm.view.ArmView`."""

    def play(self, participant: int, t: list[float], q: list[list[float]]) -> None:
        """Play a timed trajectory on the participant's arm (the robot's rollout), the cup's path drawn as it goes;
        hold its last pose :data:`ROLLOUT_HOLD` s, then return to the start. The path stays drawn until it is played
        again or :meth:`forget_rollout` (the next screen)."""
        session = self.session(participant)
        with session.lock:
            if session.playing or session.recording:
                return
            session.playing = True
        cups = self.arm.tool_frames(np.asarray(q, dtype=float))[2]  # (n, 3): where the cup goes

        def run() -> None:
            begin = time.monotonic()
            try:
                for k, (ti, qi) in enumerate(zip(t, q)):
                    delay = begin + ti - t[0] - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    with session.lock:
                        session.q = np.asarray(qi, dtype=float)
                        self._show(session, session.q, move_gizmo=True)
                        self._draw_rollout(session, cups[:max(k + 1, 2)])
                time.sleep(ROLLOUT_HOLD)
            finally:
                with session.lock:
                    session.playing = False
                    session.q = self.start_q.copy()
                    self._show(session, session.q, move_gizmo=True)

        threading.Thread(target=run, daemon=True).start()

    def _draw_rollout(self, session: ArmSession, points: np.ndarray) -> None:
        """The rollout's path as far as the arm has come, in every tab (the caller holds the session's lock)."""
        segments = path_segments(points)
        colours = np.full(segments.shape, ROLLOUT, dtype=np.uint8)
        for client, _, _ in list(session.clients.values()):
            drawn = session.drawn.setdefault(client.client_id, {})
            if "rollout" in drawn:
                drawn["rollout"].points, drawn["rollout"].colors = segments, colours
            else:
                drawn["rollout"] = client.scene.add_line_segments("/rollout/path", segments, colours,
                                                                  thickness=TRACE_WIDTH)

    def forget_rollout(self, participant: int) -> None:
        """Take the rollout's path out of every tab of the participant's scene (another screen than its request)."""
        session = self.session(participant)
        with session.lock:
            for drawn in session.drawn.values():
                handle = drawn.pop("rollout", None)
                if handle is not None:
                    handle.remove()

    def show_pair(self, participant: int) -> None:
        """Play the explanation's counterfactual pair in the participant's scene: "if it mattered", then "if it
        did not", each path drawn as the arm moves along it (its joint path where the payload has one, else
        the cup's points reached by IK, upright), :data:`PAIR_SECONDS` each; the trace and the cup's handles are
        hidden meanwhile and back at the end, with the arm at the start. :meth:`state` says which path is showing."""
        session = self.session(participant)
        with session.lock:
            pair = (session.visual or {}).get("pair") or {}
            paths = [(which, pair[which]) for which in PAIR if isinstance(pair.get(which), dict)]
            if not paths:
                raise AsqError("the robot has no counterfactual pair to show here")
            if session.recording:
                raise AsqError("a take is being recorded: press Stop first")
            if session.playing:
                raise AsqError("wait until the robot has finished showing its trajectory")
            session.playing = True

        def run() -> None:
            try:
                with session.lock:  # nothing to drag while the robot shows it: the cup's handles hide
                    self._handles(session, False)
                for which, path in paths:
                    points = np.asarray(path.get("points") or [], dtype=float).reshape(-1, 3)
                    joints = path.get("q")
                    if len(points) < 2:
                        continue
                    q = self.start_q.copy()
                    for k in range(1, len(points) + 1):
                        q = (np.asarray(joints[k - 1], dtype=float) if joints and len(joints) == len(points)
                             else self.reach.solve(q, self._on_table(points[k - 1]), UP).q)
                        with session.lock:
                            session.showing, session.q = which, q
                            self._show(session, q, move_gizmo=True)
                            self._draw_path(session, which, points[:max(k, 2)])
                        time.sleep(PAIR_SECONDS / len(points))
                    time.sleep(0.8)
            finally:
                with session.lock:
                    session.playing, session.showing = False, None
                    session.q = self.start_q.copy()
                    self._show(session, session.q, move_gizmo=True)
                    self._handles(session, session.grab)
                    for client, _, _ in list(session.clients.values()):
                        self._draw_explanation(client, session)  # the pair's paths go, the trace comes back

        threading.Thread(target=run, daemon=True).start()

    def _draw_path(self, session: ArmSession, which: str, points: np.ndarray) -> None:
        """One path of the counterfactual pair, as far as the arm has come, in every tab (the trace hidden)."""
        words = {"matters": "if it mattered", "ignored": "if it did not matter"}[which]
        for client, _, _ in list(session.clients.values()):
            drawn = session.drawn.setdefault(client.client_id, {})
            for name in ("trace", "dots"):
                if name in drawn:
                    drawn[name].visible = False
            segments = path_segments(points)
            colours = np.full(segments.shape, PAIR[which], dtype=np.uint8)
            top = tuple(points[int(np.argmax(points[:, 2]))] + [0.0, 0.0, 0.03])  # its label: over its highest point
            if which in drawn:
                drawn[which].points, drawn[which].colors = segments, colours
                drawn[f"{which}-label"].position = top
            else:
                drawn[which] = client.scene.add_line_segments(f"/explanation/{which}", segments, colours,
                                                              thickness=1.5 * TRACE_WIDTH)
                drawn[f"{which}-label"] = client.scene.add_label(f"/explanation/{which}-label", words, position=top,
                                                                 font_screen_scale=1.3, anchor="bottom-center")
