"""The 3D view's websocket relay: one browser tab to the study's viser server, and only the page's own messages.

viser runs on 127.0.0.1 only (:class:`asqrl.study.arm_view.ArmView`); a participant's
tab reaches it through the study server at ``/arm/{key}``, ``key`` a random
capability of that participant. Two rules make the relay safe to put in front of
people:

* **A connection belongs to its participant by construction.** For every tab the
  relay mints a fresh secret, hands it to the view (:meth:`ArmView.admit`) and
  presents it in the :data:`RELAY_HEADER` of its own connection to viser; the view
  builds a participant's scene only for a connection that carries a secret it
  issued, and each secret is used once. A direct local connection to viser's port
  has no secret and gets an empty scene; tabs connecting at the same instant each
  get their own; nothing waits on another tab.
* **Only the page's own messages reach viser.** viser acts on many client
  messages the study never needs, one of them (``ShareUrlRequest``) opening a
  tunnel from viser's public share service to its 127.0.0.1 port. The relay reads
  each message's type and forwards only :data:`ALLOWED` (the camera and the cup's
  gizmo); everything else is dropped and logged once per type.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from pathlib import Path

from ..errors import AsqError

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
_logged: set[str] = set()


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


def _drop(kind: str | None) -> None:
    name = kind or "(not a viser message)"
    if name not in _logged:  # once per type: a misbehaving client cannot flood the log
        _logged.add(name)
        log.warning("3D view relay: dropped a client message of type %s (not on the allow-list)", name[:80])


async def relay(socket, view, participant: int, key: str) -> None:
    """Relay one browser tab (a Starlette ``WebSocket``, not yet accepted, that came with the participant's view
    ``key``) to ``view``'s viser server, until either side closes or the key is revoked."""
    import websockets
    from starlette.websockets import WebSocketDisconnect

    requested = [p for p in socket.scope.get("subprotocols", []) if p.startswith("viser-")][:1]
    secret = view.admit(participant, key)
    upstream = None
    tasks: list[asyncio.Task] = []

    async def to_browser() -> None:
        async for message in upstream:
            if not view.holds(key):  # the participant's link was re-issued: this tab is no longer theirs
                return
            if isinstance(message, bytes):
                await socket.send_bytes(message)
            else:
                await socket.send_text(message)

    async def to_viser() -> None:
        while True:
            message = await socket.receive()
            if message["type"] == "websocket.disconnect" or not view.holds(key):
                return
            frame = message.get("bytes")
            kind = message_type(frame)
            if kind in ALLOWED:
                await upstream.send(frame)
            else:
                _drop(kind)

    try:
        upstream = await websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=requested or None,
                                            additional_headers={RELAY_HEADER: secret}, max_size=None,
                                            compression=None, open_timeout=10)
        await socket.accept(subprotocol=upstream.subprotocol)
        tasks = [asyncio.create_task(to_browser()), asyncio.create_task(to_viser())]
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (OSError, asyncio.TimeoutError, websockets.exceptions.WebSocketException, WebSocketDisconnect):
        pass
    finally:
        view.forget(secret)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        if upstream is not None:
            await upstream.close()
        try:
            await socket.close()
        except (RuntimeError, WebSocketDisconnect):  # already closed by the browser
            pass


#: added to viser's client page: participants see the scene only, none of viser's developer controls (the
#: control panel with the connection URL, Dev Settings and the scene tree whose eye icons hide objects)
PARTICIPANT_STYLE = """<style id="asq-participant-view">
[data-testid="floating-panel"], [data-testid="floating-panel-handle"], [data-dock-strip], [data-dock-group],
.mantine-Notifications-root { display: none !important; }
</style>"""


@functools.cache
def client_page() -> bytes:
    """viser's web client (its wheel's single-file build) with :data:`PARTICIPANT_STYLE` in its head."""
    from viser import __file__ as viser_init

    html = (Path(viser_init).parent / "client" / "build" / "index.html").read_bytes()
    head = html.find(b"</head>")
    if head < 0:
        raise AsqError("viser's client page has no </head>: this viser is not the pinned version")
    return html[:head] + PARTICIPANT_STYLE.encode() + html[head:]
