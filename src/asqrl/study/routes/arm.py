"""The 3D view (``/arm/{key}/``, ``key`` a random capability of one participant): viser's client page, and the
websocket at ``/arm/{key}`` that :func:`asqrl.study.arm.relay.relay` relays to the study's viser server."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import Response

from ..arm.relay import client_page, relay
from .guards import arm_view_of

router = APIRouter()


@router.get("/arm/{key}/", include_in_schema=False)
def arm_client(request: Request, key: str) -> Response:
    """viser's client page, for a key that is some participant's."""
    if arm_view_of(request).participant_for(key) is None:
        raise HTTPException(status_code=404, detail="no such view")
    return Response(client_page(), media_type="text/html", headers={"Cache-Control": "no-store"})


@router.websocket("/arm/{key}")
async def arm_socket(socket: WebSocket, key: str) -> None:
    """Relay one browser tab's viser connection to the internal viser server (:mod:`asqrl.study.arm.relay`); an
    unknown key is closed with 1008 (policy violation)."""
    arm_view = socket.app.state.arm_view
    who = arm_view.participant_for(key) if arm_view is not None else None
    if who is None:
        await socket.close(code=1008)
        return
    await relay(socket, arm_view, who, key)
