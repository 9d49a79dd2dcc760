"""Who may ask and how much: the tokens as FastAPI dependencies, the study's readiness, and the body limits.

The dependencies read the app's state (``request.app.state``), never a closure:
:func:`participant` (``X-Token``; a 503 until the study is prepared), :func:`browser_tab`
(``X-Tab``, the page's id for its browser tab) and :func:`admin`
(``X-Admin-Token``, compared in constant time). Tokens are never logged.

Two ASGI middlewares answer before any body is read: :class:`AdminFirst` (every
``/api/admin/`` request without the admin token is a 401, so an unauthenticated body
costs nothing) and :class:`LimitBody` (a body over its limit is a 413).
"""

from __future__ import annotations

import logging
import secrets
import threading

from fastapi import Header, HTTPException, Request
from fastapi.responses import JSONResponse

log = logging.getLogger("asqrl.study")

MAX_BODY = 8 * 1024 * 1024  # bytes: a minute of joint samples at 1 kHz is about 5 MB of JSON
MAX_ANSWER_BODY = 64 * 1024  # bytes: any other request (a participant's answer is at most 16 KB of JSON)
MAX_UPLOAD = 256 * 1024 * 1024  # bytes: a real arm's bag (an hour of joint states at 1 kHz is about 200 MB)


class Preparation:
    """Learning the study's rollouts in a thread, once, unless they are ready: nothing slow runs in a request.
    A failure is kept as :attr:`error` for ``/api/ready`` and participants, never a traceback."""

    def __init__(self, study) -> None:
        self.study = study
        self.error: str | None = None
        self._started = threading.Lock()

    def start(self) -> None:
        if self.study.ready or not self._started.acquire(blocking=False):
            return

        def run() -> None:
            try:
                self.study.prepare()
            except Exception as exc:  # reported by /api/ready and to participants, never a traceback
                log.exception("preparing the study")
                self.error = str(exc) or type(exc).__name__

        threading.Thread(target=run, name="asq-study-prepare", daemon=True).start()


def participant(request: Request, x_token: str = Header(default="", max_length=200,
                                                         description="the participant's private token")
                ) -> tuple[int, tuple[str, ...]]:
    """The participant whose token came (their number and condition order); a 401 for none, a 503 while the
    study is being prepared."""
    state = request.app.state
    found = state.study.store.participant_by_token(x_token) if x_token else None
    if found is None:
        raise HTTPException(status_code=401, detail="unknown or missing participant token (X-Token)")
    if not state.study.ready:
        state.preparation.start()
        error = state.preparation.error
        raise HTTPException(status_code=503, headers={"Retry-After": "5"},
                            detail=f"the study could not be prepared: {error}" if error else
                            "the study is being prepared (the robot is learning what to show); "
                            "try again in a minute")
    return found


def browser_tab(x_tab: str = Header(default="", max_length=64, description="the page's id for its browser tab")
        ) -> str | None:
    """The browser tab asking (None: not named), for the rule that one tab drives the 3D arm at a time."""
    return x_tab or None


async def admin(request: Request, x_admin_token: str = Header(default="", max_length=200,
                                                               description="the experimenter's token")) -> None:
    """A 401 unless the request carries the app's admin token."""
    if not secrets.compare_digest(x_admin_token.encode(), request.app.state.admin_token.encode()):
        raise HTTPException(status_code=401, detail="unknown or missing admin token (X-Admin-Token)")


def arm_view_of(request: Request):
    """The app's :class:`asqrl.study.arm.ArmView`; a 404 in a study without an arm in the browser."""
    arm_view = request.app.state.arm_view
    if arm_view is None:
        raise HTTPException(status_code=404, detail="this study has no arm in the browser "
                                                    "(demonstrations.arm is not 'simulated')")
    return arm_view


ADMIN_PREFIX = "/api/admin/"
_CLOSE = {"Connection": "close"}  # an answer before the body: the connection closes instead of reading it


def _has_body(scope) -> bool:
    return any(k == b"transfer-encoding" or (k == b"content-length" and v.strip() not in (b"", b"0"))
               for k, v in scope.get("headers", ()))


class AdminFirst:
    """ASGI middleware: a request under ``/api/admin/`` (below the ``root_path``) without the app's admin token in
    ``X-Admin-Token`` is a 401 before anything else runs and before its body is received; with a body, the
    connection is closed rather than read to its end. The token is compared in constant time (as :func:`admin`
    does again per route, which also documents it in the schema)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path, root = scope.get("path", ""), scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root):]
        if path.startswith(ADMIN_PREFIX):
            given = next((v for k, v in scope.get("headers", ()) if k == b"x-admin-token"), b"")
            token = scope["app"].state.admin_token.encode() if "app" in scope else b""
            if not token or not secrets.compare_digest(given, token):
                return await JSONResponse({"detail": "unknown or missing admin token (X-Admin-Token)"},
                                          status_code=401, headers=_CLOSE if _has_body(scope) else None
                                          )(scope, receive, send)
        return await self.app(scope, receive, send)


class LimitBody:
    """ASGI middleware: a request body over its limit (by ``Content-Length``) is a 413 before it is read, and a
    body without a declared length (chunked) is a 411 (pure ASGI: no per-request task or stream, unlike ``@app.middleware``)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path = scope.get("path", "")
        limit = MAX_UPLOAD if path.endswith("/recording") else MAX_BODY if path.endswith("/demonstration") \
            else MAX_ANSWER_BODY
        declared = next((v.decode("latin-1") for k, v in scope.get("headers", ()) if k == b"content-length"), None)
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            return await JSONResponse({"detail": f"the request body is over {limit} bytes"},
                                      status_code=413, headers=_CLOSE)(scope, receive, send)
        chunked = any(k == b"transfer-encoding" for k, _ in scope.get("headers", ()))
        if declared is None and chunked:  # a body of unknown length; no header at all is no body (curl -X POST)
            return await JSONResponse({"detail": "a request body needs a Content-Length"},
                                      status_code=411)(scope, receive, send)
        return await self.app(scope, receive, send)
