"""What anyone may fetch: the fixed pages and static files, and whether the study is ready (no data, no token)."""

from __future__ import annotations

import mimetypes
import re
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import Response

from ..protocol import is_address
from ..session import INFORMATION_SHEET
from .models import Readiness

WEB = Path(__file__).parents[1] / "web"
PAGES = {"index.html": "text/html", "admin.html": "text/html", "app.js": "text/javascript",
         "admin.js": "text/javascript", "common.js": "text/javascript", "style.css": "text/css",
         "join.html": "text/html", "join.js": "text/javascript"}

router = APIRouter()


def page(name: str) -> Response:
    """One of the fixed files of :data:`PAGES`, never cached."""
    return Response((WEB / name).read_bytes(), media_type=PAGES[name],
                    headers={"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff"})


@router.get("/", include_in_schema=False)
def participant_page() -> Response:
    return page("index.html")


@router.get("/favicon.ico", include_in_schema=False)
def favicon() -> Response:
    return Response(status_code=204)


@router.get("/admin", include_in_schema=False)
def admin_page() -> Response:
    return page("admin.html")


@router.get("/static/{name}", include_in_schema=False)
def static(name: str) -> Response:
    if name not in PAGES:  # a fixed set of files: the name is looked up, never used as a path
        raise HTTPException(status_code=404, detail="no such file")
    return page(name)


@router.get(f"/{INFORMATION_SHEET}", include_in_schema=False)
def information_sheet(request: Request) -> Response:
    """The study file's information sheet, where it is a file (its path comes from the study file only), as a
    download: a PDF or a document opens in the participant's own viewer, whatever this server's page policy."""
    sheet = request.app.state.study.protocol.information_sheet
    if not sheet or is_address(sheet) or not Path(sheet).is_file():
        raise HTTPException(status_code=404, detail="this study has no information sheet here")
    path = Path(sheet)
    kind = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    suffix = re.sub(r"[^A-Za-z0-9.]", "", path.suffix)[:10]  # the header's file name: nothing to escape
    return Response(path.read_bytes(), media_type=kind, headers={
        "Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
        "Content-Disposition": f'attachment; filename="information-sheet{suffix}"'})


@router.get("/api/ready", response_model=Readiness)
def ready(request: Request) -> dict:
    """Whether the study is ready for participants (every task's reward and rollout learned); no data, no
    token."""
    study, preparation = request.app.state.study, request.app.state.preparation
    if not study.ready:
        preparation.start()
    return {"ready": study.ready, "rollout_tasks": len(study.rollout_tasks), "error": preparation.error}
