"""The 3D view's websocket relay: one browser tab to the study's viser server, and only the page's own messages.

viser runs on 127.0.0.1 only (:class:`asqrl.study.arm.ArmView`); a participant's
tab reaches it through the study server at ``/arm/{key}``, ``key`` a random
capability of that participant. Five rules make the relay safe to put in front of
people:

* **A connection belongs to its participant by construction.** For every tab the
  relay mints a fresh secret, hands it to the view (:meth:`ArmView.admit`) and
  presents it in the :data:`RELAY_HEADER` of its own connection to viser; the view
  builds a participant's scene only for a connection that carries a secret it
  issued, and each secret is used once. A direct local connection to viser's port
  has no secret and is closed right after its handshake; tabs connecting at the
  same instant each get their own; nothing waits on another tab.
* **Only the page's own messages reach viser.** viser acts on many client
  messages the study never needs, one of them (``ShareUrlRequest``) opening a
  tunnel from viser's public share service to its 127.0.0.1 port. The relay reads
  each message's type and forwards only :data:`ALLOWED` (the camera and the cup's
  gizmo); everything else is dropped and logged once per type.
* **Only well-formed messages, and only so many, per participant.** An allowed
  message must match its schema (:data:`SCHEMAS`: viser 1.1.1's fields and types,
  finite numbers, a quaternion that is not zero), or it is dropped before viser,
  whose decoder would log a traceback for it. Whatever number of tabs they have
  open, a participant's gizmo updates reach viser at most :data:`UPDATE_RATE` a
  second, their camera at most :data:`CAMERA_RATE` and their drag starts and ends
  :data:`DRAG_RATE`, and a tab's next gizmo update only once viser has answered its
  last with a frame (or after :data:`ANSWER_WAIT`): only the latest pose matters, so
  one held back is sent when the budget and the answer allow, and always before its
  drag's end (the cup ends where it was let go). A tab that takes its participant's
  tabs past :data:`FRAME_LIMIT` frames a second of any kind together, or that sends
  more than a few that are dropped as not the page's, is no page: it is closed
  (1008). The relay yields to the event loop every few frames, so a tab's queue of
  frames never holds the server.
* **Only so many frames, for everyone together.** Each frame costs the server's event
  loop a read and a decode whatever becomes of it, so the server reads at most
  :data:`INTAKE_RATE` a second from all tabs together, an equal share for each
  participant sending (:class:`Intake`): many participants each under their own limit
  make it read no more. A tab over its share is not read until its share allows; its
  frames wait unread in its socket and TCP slows its sender. A participant at or
  under their share waits for nothing; one held back for :data:`HELD_FOR` seconds on
  end while the share is more than a page sends (:data:`PAGE_RATE`) is closed (1008).
* **A few sockets per participant.** At most :data:`MAX_SOCKETS` of a participant's
  tabs are relayed at once, whatever their view keys (the driving tab and a reload
  or two); one more is refused, and so is one opened beyond :data:`OPEN_BURST` at
  once and then :data:`OPEN_RATE` a second (each open costs a whole scene). When a key
  is revoked (the link re-issued, or another tab took over), the sockets on it are
  closed at once.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from pathlib import Path
from typing import Annotated

import msgspec

from ...errors import AsqError

log = logging.getLogger("asqrl.study")

#: the client messages the participant's page needs: its camera, and dragging the cup's gizmo
ALLOWED = frozenset({
    "ViewerCameraMessage",
    "TransformControlsUpdateMessage",
    "TransformControlsDragStartMessage",
    "TransformControlsDragEndMessage",
})
#: the header in which the relay presents a connection's secret to viser
RELAY_HEADER = "X-Asq-Relay"
MAX_FRAME = 64 * 1024  # bytes: the largest allowed message (a camera update) is about 300
#: a participant's gizmo updates a second that reach viser (a burst of as many), over all their tabs: the IK takes
#: the latest pose only and a take is sampled at 30 Hz (the gizmo itself moves in the page at the screen's rate), so
#: more would record nothing more and only cost the others: each update is decoded and handled by viser first
UPDATE_RATE = 30.0
#: a participant's camera updates a second that reach viser (the latest held back is sent after): the camera moves
#: in the page; the server reads only the tab's image size from it, and each update costs viser a decode
CAMERA_RATE = 4.0
#: s: once a gizmo update is sent on to viser, the next (the latest only) waits until viser has answered the tab with
#: a frame (the arm moved) or this long has passed. The IK takes the latest point only, so updates that arrive while
#: the arm is still catching up are never solved; they only cost viser a decode and a hand-over each, which was most
#: of a worker's time with 50 dragging (a profile: 70% in viser's event loop, 29% in the drags' turns)
ANSWER_WAIT = 0.2
DRAG_RATE = 10.0  # drag starts and ends a second (a burst of twice as many): a person makes a few drags a second
#: frames a second of any kind a participant's tabs may send together (a burst of twice as many), past which the tab
#: that goes over is closed: a page sends at most 50 camera updates and 20 gizmo updates a second whatever its
#: screen's rate (viser 1.1.1's client sends one per 20 and 50 ms, the latest), and every frame costs the relay a read
#: and a decode: six participants with three tabs at 380 a second each (the old limit, 400, was a tab's) slowed everyone's
#: requests 20-fold in the fourth attack trial
FRAME_LIMIT = 250.0
#: frames a second the server reads from all participants' tabs together. Each costs the server's event loop 30 to
#: 150 us whatever becomes of it (uvicorn's read of a websocket frame, the relay's decode; the less, the more frames
#: come at once), and the server's requests wait behind them: 18 participants at 249 a second each (4,482 in all,
#: each under :data:`FRAME_LIMIT`) slowed a bystander's ``GET /api/session`` from p50 6 ms to 0.9-1.8 s on a
#: loaded 2-core machine, read at 2,000 a second to 47-80 ms (18 dragging at 30 Hz: 20 ms). A participant reads an equal share of it among those sending (:class:`Intake`): 50 dragging at 30 Hz
#: have 40 a second each (a page sends 20 gizmo updates a second, see :data:`FRAME_LIMIT`)
INTAKE_RATE = 2000.0
SENDING_FOR = 1.0  # s: a participant counts as sending, for the shares of :data:`INTAKE_RATE`, this long after a frame
INTAKE_PAUSE = 0.02  # s: the least a tab over its share waits before it is read again (then it reads what it saved)
#: s: the most of a participant's share of :data:`INTAKE_RATE` they save while they send less, and read at once after
#: (a loaded event loop reads in bursts, and a tab whose saving filled up while it was read slower lost its share)
INTAKE_BURST = 0.25
#: frames a second a page sends at most (50 camera updates and 20 gizmo updates, see :data:`FRAME_LIMIT`, and a few
#: drag starts and ends): while their share of :data:`INTAKE_RATE` is at least this, a participant held back by it
#: for :data:`HELD_FOR` seconds on end sends what no page does, and their tab is closed; with a share under it, so
#: many are sending that they are only slowed. Read slowly, a flood went on for longer: its frames already sent
#: were read after it ended, and each participant's 30 gizmo updates a second went on to the workers meanwhile
PAGE_RATE = 80.0
HELD_FOR = 2.0
JUNK_LIMIT = 200  # frames dropped as not the page's (a burst; 5 a second after it) past which a tab is closed
MAX_SOCKETS = 3  # relayed at once per participant: the driving tab and a reload or two whose old socket lingers
#: websockets a participant may open a second, after a burst of :data:`OPEN_BURST`: each open has viser build and
#: send a whole scene (about 0.1 s of its worker), so a loop of opens and closes within :data:`MAX_SOCKETS` must not
#: hold up everyone's scenes; a page opens one per load, and viser's client retries a refused one by itself
OPEN_RATE = 0.5
OPEN_BURST = 6
YIELD_EVERY = 16  # frames taken in before the relay lets the event loop run others
LANES = {"TransformControlsUpdateMessage": "update", "ViewerCameraMessage": "camera",
         "TransformControlsDragStartMessage": "drag", "TransformControlsDragEndMessage": "drag"}
_logged: set[str] = set()

#: a finite float: msgspec rejects NaN and the infinities while it decodes (NaN fails every comparison), so a frame
#: costs no Python loop over its numbers
Finite = Annotated[float, msgspec.Meta(ge=-1e300, le=1e300)]
Float3 = tuple[Finite, Finite, Finite]
Float4 = tuple[Finite, Finite, Finite, Finite]


class _Camera(msgspec.Struct, tag_field="type", tag="ViewerCameraMessage", forbid_unknown_fields=True):
    wxyz: Float4
    position: Float3
    fov: Finite
    near: Finite
    far: Finite
    image_height: int
    image_width: int
    look_at: Float3
    up_direction: Float3


class _GizmoUpdate(msgspec.Struct, tag_field="type", tag="TransformControlsUpdateMessage",
                   forbid_unknown_fields=True):
    name: str
    wxyz: Float4
    position: Float3
    owner: str = ""


class _DragStart(msgspec.Struct, tag_field="type", tag="TransformControlsDragStartMessage",
                 forbid_unknown_fields=True):
    name: str
    owner: str = ""


class _DragEnd(msgspec.Struct, tag_field="type", tag="TransformControlsDragEndMessage", forbid_unknown_fields=True):
    name: str
    owner: str = ""


#: the schema of each allowed message, as viser 1.1.1 declares it (``viser._messages``); a test compares them
SCHEMAS = {cls.__struct_config__.tag: cls for cls in (_Camera, _GizmoUpdate, _DragStart, _DragEnd)}
_DECODER = msgspec.msgpack.Decoder(_Camera | _GizmoUpdate | _DragStart | _DragEnd)


def message_type(frame: bytes | str | None) -> str | None:
    """The viser message type of one client frame (msgpack with a ``type`` field), or None if it is not one."""
    if not isinstance(frame, bytes) or len(frame) > MAX_FRAME:
        return None
    import msgspec

    try:
        decoded = msgspec.msgpack.decode(frame)
    except (msgspec.DecodeError, ValueError, TypeError):
        return None
    kind = decoded.get("type") if isinstance(decoded, dict) else None
    return kind if isinstance(kind, str) else None


def allowed(frame: bytes | str | None) -> str | None:
    """The type of an allowed message that matches its schema (:data:`SCHEMAS`), its numbers all finite; None for
    any other frame. One typed decode, the numbers checked in it: about 1 us a frame."""
    if not isinstance(frame, bytes) or len(frame) > MAX_FRAME:
        return None
    try:
        message = _DECODER.decode(frame)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
        return None
    wxyz = getattr(message, "wxyz", None)
    if wxyz is not None and sum(x * x for x in wxyz) < 1e-6:  # no rotation: the IK would divide by zero
        return None
    return message.__struct_config__.tag


def _drop(kind: str | None, why: str = "not on the allow-list") -> None:
    name = f"{kind or '(not a viser message)'} ({why})"
    if name not in _logged:  # once per type and reason: a misbehaving client cannot flood the log
        _logged.add(name)
        log.warning("3D view relay: dropped a client message of type %s", name[:120])


class _Bucket:
    """A token bucket: :meth:`take` is True for at most ``rate`` a second, after a burst of ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst, self.tokens, self.stamp = rate, burst, burst, time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class Intake:
    """The frames the server reads from all tabs together: at most ``rate`` a second, an equal share of it for each
    participant who sent one in the last :data:`SENDING_FOR` seconds, and what the others leave to whoever takes it.
    :meth:`wait` says how long a tab waits before its next frame is read; meanwhile its frames stay in its socket
    unread (uvicorn reads a websocket only as its frames are taken), so they cost the server nothing and TCP slows
    the sender. The participants at or under their share are never slowed, those over it get their share and what
    is left (so one participant flooding alone is read at once, and closed for :data:`FRAME_LIMIT` as soon as
    before), and one held back for :data:`HELD_FOR` s on end with a share of at least :data:`PAGE_RATE` is no page
    (:meth:`no_page`): the relay closes their tab. A participant's share, saved while they send less, and what is left
    hold at most :data:`INTAKE_BURST` seconds' worth (at least a frame)."""

    def __init__(self, rate: float = INTAKE_RATE) -> None:
        self.rate = rate
        self.share = rate
        self.sent: dict[int, float] = {}  # participant -> when their last frame was read (monotonic)
        self.saved: dict[int, tuple[float, float]] = {}  # participant -> (frames they may read now, as of when)
        self.left, self.stamp = rate * INTAKE_BURST, time.monotonic()  # the frames anyone may read now beyond shares
        self.counted = 0.0  # when the share was last computed
        self.held: dict[int, float] = {}  # participant -> since when they have been held back, on end

    def _recount(self, now: float) -> None:
        """The share, from the participants sending now; the others are forgotten."""
        for who in [who for who, last in self.sent.items() if now - last > SENDING_FOR]:
            del self.sent[who]
            self.saved.pop(who, None)
            self.held.pop(who, None)
        self.share, self.counted = self.rate / max(1, len(self.sent)), now

    def wait(self, participant: int) -> float:
        """Seconds before ``participant``'s next frame may be read; 0: read it now (it is counted)."""
        now = time.monotonic()
        if participant not in self.sent or now - self.counted > 0.1:  # a newcomer counts at once
            self.sent[participant] = now
            self._recount(now)
        burst = max(1.0, self.rate * INTAKE_BURST)
        # every frame read is taken from what is left, which a frame within a share may take below zero: the
        # shares together are the rate, so beyond them only what the others leave is read
        self.left, self.stamp = min(burst, self.left + (now - self.stamp) * self.rate), now
        tokens, stamp = self.saved.get(participant, (1.0, now))
        most = max(1.0, self.share * INTAKE_BURST)
        tokens = min(most, tokens + (now - stamp) * self.share)
        if tokens >= most:  # they have sent less than their share for a while
            self.held.pop(participant, None)
        if tokens >= 1.0:
            tokens -= 1.0
        elif self.left < 1.0:
            self.saved[participant] = (tokens, now)
            self.held.setdefault(participant, now)
            return max(INTAKE_PAUSE, min((1.0 - tokens) / self.share, (1.0 - self.left) / self.rate))
        self.left = max(-burst, self.left - 1.0)
        self.sent[participant] = now
        self.saved[participant] = (tokens, now)
        return 0.0

    def no_page(self, participant: int) -> bool:
        """Has ``participant`` been held back for :data:`HELD_FOR` seconds on end with a share a page stays under?"""
        since = self.held.get(participant)
        return since is not None and self.share >= PAGE_RATE and time.monotonic() - since >= HELD_FOR


def _budget(view, participant: int) -> dict[str, _Bucket]:
    """The participant's budgets, shared by all their tabs (every relay runs on the server's one event loop)."""
    inbound = view.inbound(participant)
    if not inbound:
        inbound.update(update=_Bucket(UPDATE_RATE, UPDATE_RATE), camera=_Bucket(CAMERA_RATE, CAMERA_RATE),
                       drag=_Bucket(DRAG_RATE, 2 * DRAG_RATE), open=_Bucket(OPEN_RATE, OPEN_BURST),
                       frames=_Bucket(FRAME_LIMIT, 2 * FRAME_LIMIT))
    return inbound


async def relay(socket, view, participant: int, key: str) -> None:
    """Relay one browser tab (a Starlette ``WebSocket``, not yet accepted, that came with the participant's view
    ``key``) to ``view``'s viser server, until either side closes, the key is revoked or the tab sends what no
    page does."""
    import websockets
    from starlette.websockets import WebSocketDisconnect

    requested = [p for p in socket.scope.get("subprotocols", []) if p.startswith("viser-")][:1]
    loop = asyncio.get_running_loop()
    revoked = asyncio.Event()
    budget = _budget(view, participant)
    if not budget["open"].take():  # opened and closed in a loop: each open would cost a whole scene
        _drop("a websocket", f"more than {OPEN_BURST} opened at once, then {OPEN_RATE:g} a second, for one participant")
        await socket.close(code=1008)
        return
    ticket = view.enter(participant, key, lambda: loop.call_soon_threadsafe(revoked.set))
    if ticket is None:  # as many of this participant's tabs as may be relayed at once are already
        _drop("a websocket", f"more than {MAX_SOCKETS} at once for one participant")
        await socket.close(code=1008)
        return
    upstream = None
    tasks: list[asyncio.Task] = []
    verdict: list[str] = []  # why the relay closes this tab, when it is the tab's doing
    held: dict[str, bytes] = {}  # lane -> the latest frame held back for its budget, sent when the budget allows
    waiting = asyncio.Event()
    unanswered = [0.0]  # when the last gizmo update went to viser with no frame back since (0: none waits)
    answered = asyncio.Event()  # viser answered while the update held had no budget: send_held takes it

    def may_update() -> bool:
        return not unanswered[0] or time.monotonic() - unanswered[0] >= ANSWER_WAIT

    async def send_update(frame: bytes) -> None:
        unanswered[0] = time.monotonic()
        await upstream.send(frame)

    async def to_browser() -> None:
        async for message in upstream:
            if not view.holds(key):  # the participant's link was re-issued: this tab is no longer theirs
                return
            unanswered[0] = 0.0
            if isinstance(message, bytes):
                await socket.send_bytes(message)
            else:
                await socket.send_text(message)
            if "update" in held:  # the arm has moved: the latest point, at once (or when the budget allows)
                if budget["update"].take():
                    await send_update(held.pop("update"))
                else:
                    answered.set()

    async def to_viser() -> None:
        frames, junk = budget["frames"], _Bucket(5.0, JUNK_LIMIT)
        taken = 0
        while True:
            pause = view.intake.wait(participant)
            while pause:  # over the participant's share of what the server reads: their frames wait unread
                if view.intake.no_page(participant):
                    verdict.append(f"over its share of the server's frames for {HELD_FOR:g} s")
                    return
                await asyncio.sleep(pause)
                pause = view.intake.wait(participant)
            message = await socket.receive()
            if message["type"] == "websocket.disconnect" or not view.holds(key):
                return
            taken += 1
            if taken % YIELD_EVERY == 0:  # frames already queued are taken without a pause: let others run
                await asyncio.sleep(0)
            if not frames.take():
                verdict.append(f"more than {FRAME_LIMIT:.0f} frames a second")
                return
            frame = message.get("bytes")
            kind = allowed(frame)
            if kind is None:
                kind = message_type(frame)  # only to say what was dropped
                _drop(kind, "not its schema" if kind in ALLOWED else "not on the allow-list")
                if not junk.take():
                    verdict.append("too many messages that are not the page's")
                    return
                continue
            lane = LANES[kind]
            if lane == "drag":
                if not budget["drag"].take():
                    _drop(kind, "too many a second")
                    continue
                last = held.pop("update", None)  # an update held from before: it belongs before a drag's end
                if last is not None and kind == "TransformControlsDragEndMessage":
                    await send_update(last)
                await upstream.send(frame)
            elif (lane != "update" or may_update()) and budget[lane].take():
                held.pop(lane, None)
                await (send_update(frame) if lane == "update" else upstream.send(frame))
            else:
                held[lane] = frame
                waiting.set()

    async def send_held() -> None:
        """What :func:`to_viser` held back, the latest of each lane, sent as the budget allows (a gizmo update
        also once viser has answered the last, or after :data:`ANSWER_WAIT`)."""
        while True:
            await waiting.wait()
            waiting.clear()
            while held:
                if set(held) == {"update"} and not may_update():  # no polling while viser works on the last:
                    try:  # to_browser sends it when viser answers, or says so here
                        await asyncio.wait_for(answered.wait(), unanswered[0] + ANSWER_WAIT - time.monotonic())
                    except asyncio.TimeoutError:
                        pass
                    answered.clear()
                await asyncio.sleep(1.0 / UPDATE_RATE)
                for lane in list(held):
                    if (lane != "update" or may_update()) and budget[lane].take():
                        frame = held.pop(lane, None)
                        if frame is not None:
                            await (send_update(frame) if lane == "update" else upstream.send(frame))

    secret = None
    try:
        # the secret from the process that hosts the participant's scene (a worker's: a call to it, off this loop)
        secret = await asyncio.to_thread(view.admit, participant, key)
        upstream = await websockets.connect(f"ws://127.0.0.1:{view.port_of(participant)}", subprotocols=requested or None,
                                            additional_headers={RELAY_HEADER: secret}, max_size=None,
                                            compression=None, open_timeout=10)
        await socket.accept(subprotocol=upstream.subprotocol)
        tasks = [asyncio.create_task(to_browser()), asyncio.create_task(to_viser()),
                 asyncio.create_task(send_held()), asyncio.create_task(revoked.wait())]
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (OSError, asyncio.TimeoutError, websockets.exceptions.WebSocketException, WebSocketDisconnect,
            AsqError):  # AsqError: the participant's worker process is restarting; the tab's viser reconnects
        pass
    finally:
        view.leave(participant, ticket)
        if secret is not None:
            view.forget(secret)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if upstream is not None:
            await upstream.close()
        if verdict:
            _drop("a websocket", f"closed: {verdict[0]}")
        try:
            await socket.close(code=1008 if verdict else 1000)
        except (RuntimeError, WebSocketDisconnect):  # already closed by the browser
            pass


#: added to viser's client page: participants see the scene only, none of viser's developer controls (the
#: control panel with the connection URL, Dev Settings and the scene tree whose eye icons hide objects)
PARTICIPANT_STYLE = """<style id="asq-participant-view">
[data-testid="floating-panel"], [data-testid="floating-panel-handle"], [data-dock-strip], [data-dock-group],
.mantine-Notifications-root { display: none !important; }
</style>"""


#: added to viser's client page before viser's own code runs: the camera orbits damped, gently, and never under
#: the table. viser 1.1.1's camera is yomotsu's camera-controls (behind drei's ``<CameraControls>``, in its
#: bundled client), which can bound the polar angle and the orbit centre, but viser's API sets only the orbit
#: distance, and the instance lives inside React, out of the page's reach. Its constructor assigns
#: ``this.maxPolarAngle``, though, so a setter on ``Object.prototype`` meets the instance as it is made and pins
#: the study's settings on it as accessors that ignore later writes (viser's own ``smoothTime`` and
#: ``draggingSmoothTime`` props among them): the camera stays within 80 degrees of straight down, and its orbit
#: centre (a box in three.js's frame, viser's z-up world turned y-up) stays above the table top, so no drag, pan
#: or zoom takes the camera below the table. A client-side bound, unlike one the server imposes by moving the
#: camera back after each reported update, never lets the camera dip under and jump back. A test drags the
#: view and fails if this stops working.
PARTICIPANT_SCRIPT = """<script id="asq-camera">
(() => {
  "use strict";
  const pinned = { maxPolarAngle: 80 * Math.PI / 180, smoothTime: 0.25, draggingSmoothTime: 0.12,
                   azimuthRotateSpeed: 0.6, polarRotateSpeed: 0.6 };
  const boundary = { min: { x: -5, y: 0, z: -5 }, max: { x: 5, y: 2, z: 5 } };
  Object.defineProperty(Object.prototype, "maxPolarAngle", {
    configurable: true,
    get() { return undefined; },
    set(value) {
      const controls = this;
      for (const [key, pin] of Object.entries(pinned)) {
        Object.defineProperty(controls, key, { get: () => pin, set: () => {}, configurable: true, enumerable: true });
      }
      setTimeout(() => { if (controls.setBoundary) controls.setBoundary(boundary); }, 0);
      window.asqCameraControls = controls;
    },
  });
})();
</script>"""


@functools.cache
def client_page() -> bytes:
    """viser's web client (its wheel's single-file build) with :data:`PARTICIPANT_SCRIPT` first in its head and
    :data:`PARTICIPANT_STYLE` last."""
    from viser import __file__ as viser_init

    html = (Path(viser_init).parent / "client" / "build" / "index.html").read_bytes()
    start, head = html.find(b"<head>"), html.find(b"</head>")
    if start < 0 or head < 0:
        raise AsqError("viser's client page has no <head> and </head>: this viser is not the pinned version")
    start += len(b"<head>")
    return (html[:start] + PARTICIPANT_SCRIPT.encode() + html[start:head] + PARTICIPANT_STYLE.encode()
            + html[head:])
