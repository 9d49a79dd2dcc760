"""The study's web layer: a thin FastAPI app over :class:`asqrl.study.session.Study`.

Pages: ``/`` is the participant's (their private link is ``/#token=…``: the token
stays in the browser, never in a request line), ``/admin`` the experimenter's.
Both talk to the JSON API under ``/api/`` (its schema at ``/openapi.json``):

* ``GET /api/session`` (participant token in ``X-Token``): the current screen;
* ``POST /api/session`` ``{"step": KEY, "answer": {...}}``: answer the current step (``KEY`` the
  screen's ``key``, the step's alias: :meth:`asqrl.study.protocol.Protocol.alias`);
  the reply is the next screen, sent only after the answer is committed; every
  answer is typed (:func:`asqrl.study.protocol.check_answer`); a demonstration is
  ``{"take": ID}``, the take the server holds for the 3D arm (refused with a 403 in
  a real-arm study, where the experimenter records it);
* ``POST /api/arm``, ``POST /api/arm/record``, ``POST /api/arm/target``,
  ``GET /api/arm/take``, ``POST /api/arm/play``, ``POST /api/arm/view`` (participant
  token; the tab in ``X-Tab``): the 3D arm of :mod:`asqrl.study.arm`, its take,
  the target, the robot's rollout and the camera; the view itself is viser's client
  at ``/arm/{key}/`` with its websocket relayed at ``/arm/{key}``, ``key`` a random
  capability of one participant;
* ``POST /api/admin/participants`` and ``GET /api/admin/participants`` (admin token
  in ``X-Admin-Token``): add a participant (a private token; their condition
  order is assigned when they consent), list everyone's progress;
* ``POST /api/admin/participants/{n}/demonstration`` ``{"step", "t", "q"}``: a simulated
  participant's demonstration as raw samples (admin token only);
* ``GET /api/ready``: whether every task's current reward and rollout is learned and the
  served rewards recorded (participants get a 503 until then; ``asq study serve`` learns
  them before it listens);
* ``POST /api/admin/participants/{n}/recording?kind=mcap|db3|zip``: a real arm's ROS 2
  bag as participant ``n``'s current demonstration; ``GET /api/admin/rollout/{task}
  ?format=csv|json|mcap``: the task's rollout as ``asq rollout`` writes it, for the
  lab's controller; ``GET /api/admin/export``: ``asq study export``'s files as a zip;
* ``GET /api/admin/study``: the study file the server runs;
* ``/join``, ``/api/join`` and ``/api/admin/recruitment``: online recruitment, see
  :mod:`asqrl.study.recruitment`.

Behind a reverse proxy at a path prefix (``https://lab.example.org/asq/``, the proxy
stripping ``/asq`` before forwarding): the pages use relative URLs only, and the URLs
the server hands out (the 3D view's) start with the ASGI ``root_path``, which
uvicorn's ``root_path`` (``serve --root-path /asq``) sets, or a trusted proxy's
``X-Forwarded-Prefix`` (:class:`BehindProxy`: forwarded headers count only from the
addresses in ``--forwarded-allow-ips``).

The routes are one router per role in :mod:`asqrl.study.routes` (public pages,
participant, 3D view, experimenter) and :mod:`asqrl.study.recruitment`; each reads
the app from ``request.app.state``, and what it returns is a response model, so
``/openapi.json`` documents it. Authentication is one dependency per role
(:mod:`asqrl.study.routes.guards`); tokens are compared in constant time and
never logged, and a request under ``/api/admin/`` without the admin token is a 401
before its body is read (:class:`asqrl.study.routes.guards.AdminFirst`). uvicorn
runs with :func:`asqrl.study.connections.guarded_protocol`: a request head within
10 s, at most 200 connections per client address (behind the proxy,
:class:`BehindProxy` caps requests in flight per forwarded address). A bad body is a 4xx naming the problem and changes nothing; bodies
over :data:`MAX_ANSWER_BODY` bytes (raw demonstrations: :data:`MAX_BODY`, uploads:
:data:`MAX_UPLOAD`) are refused before they are read whole; no path comes from a
request. The app is built by
:func:`create_app`, so tests make a fresh one.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from ..errors import AsqError
from . import recruitment
from .arm.workers import Unavailable
from .connections import HEAD_TIMEOUT, PER_ADDRESS, RETRY_AFTER, InFlight, client_key, guarded_protocol

#: s: what a SIGTERM gives open connections to finish before they are cancelled (then the 3D view's workers end, up
#: to :data:`~asqrl.study.arm.workers.CLOSE_TIMEOUT`, and the store closes)
SHUTDOWN_GRACE = 1.5
#: s: after SIGTERM (or Ctrl-C) :func:`serve`'s process ends by then whatever is still running: it kills the 3D
#: view's workers and ends itself (``os._exit``). Each answer was committed before it was acknowledged, and SQLite's
#: WAL keeps a commit across a killed process, so nothing acknowledged is lost; only the WAL is not folded back.
#: Before it, exits took up to 6.7 s under load and once hung past 33 s (docs/crowd.md)
EXIT_DEADLINE = 3.5
from .protocol import Protocol, printable
from .routes import arm as arm_routes
from .routes import experimenter, participant, public
from .routes.guards import MAX_ANSWER_BODY, MAX_BODY, MAX_UPLOAD, AdminFirst, LimitBody, Preparation
from .routes.security import SecurityHeaders
from .session import Conflict, Study
from .store import Store

__all__ = ["MAX_ANSWER_BODY", "MAX_BODY", "MAX_UPLOAD", "BehindProxy", "create_app", "proxy_prefix", "running",
           "serve", "trusted_proxies"]

ROUTERS = (public.router, participant.router, arm_routes.router, experimenter.router, recruitment.router)


_SEGMENT = re.compile(r"[A-Za-z0-9_~-][A-Za-z0-9._~-]*")


def proxy_prefix(value: str) -> str:
    """The path prefix a proxy serves the study under, as ``root_path`` takes it: ``/asq`` (``/asq/`` is the same;
    ``""`` or ``/`` is none). Segments are letters, digits and ``._~-``, never only dots; else an AsqError."""
    segments = value.strip().removesuffix("/").split("/")
    if segments == [""]:
        return ""
    if segments[0] != "" or not all(_SEGMENT.fullmatch(part) for part in segments[1:]):
        raise AsqError(f"a path prefix is like /asq or /lab/asq (letters, digits, '._~-'), not {value!r}")
    return "/".join(segments)


def trusted_proxies(value: str) -> str:
    """``--forwarded-allow-ips`` checked: comma-separated IP addresses or networks (``127.0.0.1``,
    ``10.0.0.0/8``), never a name or ``*``; returned normalised for uvicorn."""
    out = []
    for item in (part.strip() for part in value.split(",")):
        try:
            out.append(str(ipaddress.ip_network(item, strict=False) if "/" in item else ipaddress.ip_address(item)))
        except ValueError:
            raise AsqError(f"--forwarded-allow-ips takes IP addresses or networks (e.g. 127.0.0.1), "
                           f"comma-separated, not {item!r}") from None
    return ",".join(out)




class BehindProxy:
    """ASGI middleware: a reverse proxy's ``X-Forwarded-Proto``, ``X-Forwarded-For`` (uvicorn's
    ``ProxyHeadersMiddleware``) and ``X-Forwarded-Prefix`` (the ``root_path``) applied to requests whose direct peer
    is in ``trusted`` (see :func:`trusted_proxies`); from anyone else they are ignored, so nobody can change the
    URLs the server hands out by sending the headers themselves. Through the proxy, each client address (the
    forwarded one) has at most ``per_address`` requests and websockets in flight; one more is a 429 (a websocket:
    closed with 1013, try again later), and nobody else is affected (the proxy's own connections are not capped
    by address, :mod:`asqrl.study.connections`)."""

    def __init__(self, app, trusted: str, per_address: int = PER_ADDRESS) -> None:
        from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

        self.app = app
        self.forwarded = ProxyHeadersMiddleware(self._counted, trusted_hosts=trusted)
        self.in_flight = InFlight(per_address)

    async def _counted(self, scope, receive, send) -> None:
        """The request, counted against its (forwarded) client address's cap."""
        key = client_key((scope.get("client") or ("",))[0])
        if not self.in_flight.admit(key):
            if scope["type"] == "websocket":
                return await send({"type": "websocket.close", "code": 1013})
            detail = f"too many requests at once from your address (at most {self.in_flight.cap}); try again later"
            return await JSONResponse({"detail": detail}, status_code=429,
                                      headers={"Retry-After": str(RETRY_AFTER)})(scope, receive, send)
        try:
            await self.app(scope, receive, send)
        finally:
            self.in_flight.release(key)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        peer = (scope.get("client") or (None,))[0]
        if peer not in self.forwarded.trusted_hosts:
            return await self.app(scope, receive, send)
        values = [v for k, v in scope["headers"] if k == b"x-forwarded-prefix"]
        if values:
            try:
                prefix = proxy_prefix(values[-1].decode("latin-1"))
            except AsqError as exc:  # the proxy's configuration is wrong: say so, serve nothing under a wrong URL
                if scope["type"] == "websocket":
                    return await send({"type": "websocket.close", "code": 1008})
                return await JSONResponse({"detail": f"X-Forwarded-Prefix: {exc}"}, status_code=400)(scope, receive,
                                                                                                        send)
            old = scope.get("root_path", "")
            path, raw = scope["path"], scope.get("raw_path") or scope["path"].encode()
            if old and path.startswith(old):  # uvicorn's root_path is in the path (ASGI): the proxy's replaces it
                path, raw = path[len(old):], raw[len(old.encode()):]
            scope = {**scope, "root_path": prefix, "path": prefix + path, "raw_path": prefix.encode() + raw}
        await self.forwarded(scope, receive, send)


def _uvicorn_options(app: FastAPI, root_path: str = "", forwarded_allow_ips: str = "",
                     head_timeout: float = HEAD_TIMEOUT, per_address: int = PER_ADDRESS,
                     body_timeout: float | None = None, body_idle: float | None = None) -> tuple[object, dict]:
    """The app and uvicorn's options for :func:`running` and :func:`serve`: forwarded headers are trusted from
    ``forwarded_allow_ips`` only (by default from nobody, not even 127.0.0.1), the access log is off, and the
    connections are bounded (:func:`asqrl.study.connections.guarded_protocol`: a request head within
    ``head_timeout`` seconds and of at most 16 KB, a body's first 64 KB within ``body_timeout`` seconds of its
    head and no ``body_idle`` seconds without data after (None: the defaults, 10 and 20), at most
    ``per_address`` connections per client address)."""
    from .connections import BODY_IDLE, BODY_TIMEOUT

    body_timeout = BODY_TIMEOUT if body_timeout is None else body_timeout
    body_idle = BODY_IDLE if body_idle is None else body_idle

    trusted = trusted_proxies(forwarded_allow_ips) if forwarded_allow_ips else ""
    if trusted:
        app = BehindProxy(app, trusted, per_address)
    from .arm.relay import MAX_FRAME

    # the relay is the only websocket: a frame over its largest allowed message is closed (1009) as it comes,
    # before it is buffered whole (uvicorn's default, 16 MiB, let one tab push 200 such frames before its limit);
    # on SIGTERM, connections still open after SHUTDOWN_GRACE are cancelled (uvicorn waits for ever by default, and
    # tabs that flood and never answer a close held the exit for 25 s and more in the fourth attack trial); no
    # permessage-deflate, which browsers ask for: viser's frames are zstd already and a page's are 100-300 bytes of
    # msgpack, so it only cost the server's event loop a zlib call on every frame either way
    return app, {"root_path": proxy_prefix(root_path), "proxy_headers": False, "log_level": "warning",
                 "access_log": False, "ws_max_size": MAX_FRAME, "ws_per_message_deflate": False,
                 "timeout_graceful_shutdown": SHUTDOWN_GRACE,
                 "http": guarded_protocol(head_timeout, per_address, trusted, body_timeout, body_idle)}


@contextmanager
def running(app: FastAPI, host: str = "127.0.0.1", port: int = 0, root_path: str = "",
            forwarded_allow_ips: str = "", head_timeout: float = HEAD_TIMEOUT,
            per_address: int = PER_ADDRESS) -> Iterator[str]:
    """Serve ``app`` with uvicorn in a background thread while the block runs (tests, benchmarks, notebooks);
    yields its URL. ``port`` 0 takes a free one; the rest as for :func:`serve`."""
    import threading
    import time

    import uvicorn

    app, options = _uvicorn_options(app, root_path, forwarded_allow_ips, head_timeout, per_address)
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, **options))
    thread = threading.Thread(target=server.run, name="asq-study-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise AsqError(f"the study server did not start on {host}:{port}")
        time.sleep(0.02)
    bound = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://{host}:{bound}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def serve(app: FastAPI, host: str, port: int, root_path: str = "", forwarded_allow_ips: str = "",
          head_timeout: float = HEAD_TIMEOUT, per_address: int = PER_ADDRESS,
          abandon: Callable[[], None] | None = None) -> None:
    """Serve ``app`` with uvicorn until interrupted (``asq study serve``). ``root_path``: the prefix a reverse proxy
    serves the study under, stripped by the proxy before forwarding (``/asq``); ``forwarded_allow_ips``: the proxy's
    addresses, whose ``X-Forwarded-*`` headers count; ``head_timeout``: seconds a connection has to send each
    request head; ``per_address``: connections per client address (behind the proxy: requests in flight per
    forwarded address). The first SIGTERM or Ctrl-C also starts a deadline: :data:`EXIT_DEADLINE` seconds later,
    if the process still runs (in uvicorn's shutdown, or in the caller's own after this returns), ``abandon`` is
    called (what must not outlive the process: the 3D view's workers) and the process ends (``os._exit``)."""
    import uvicorn

    app, options = _uvicorn_options(app, root_path, forwarded_allow_ips, head_timeout, per_address)

    class Bounded(uvicorn.Server):
        def handle_exit(self, sig: int, frame) -> None:
            if not self.should_exit:
                _end_by(EXIT_DEADLINE, abandon)
            super().handle_exit(sig, frame)

    server = Bounded(uvicorn.Config(app, host=host, port=port, **options))
    try:
        server.run()
    except KeyboardInterrupt:  # a second Ctrl-C
        pass
    if not server.started:  # as uvicorn.run: it could not listen (its error is above)
        import sys

        from uvicorn.server import STARTUP_FAILURE

        sys.exit(STARTUP_FAILURE)


def _end_by(seconds: float, abandon: Callable[[], None] | None) -> None:
    """End this process ``seconds`` from now if it still runs, after ``abandon()``; a daemon thread waits for it."""
    import os
    import sys
    import threading
    import time

    def watch() -> None:
        time.sleep(seconds)
        try:
            print(f"asq: the server had not stopped {seconds:.1f} s after it was told to: ending it now (every "
                  "acknowledged answer is in the database)", file=sys.stderr, flush=True)
            if abandon is not None:
                abandon()
            sys.stdout.flush()
        finally:
            os._exit(0)

    threading.Thread(target=watch, name="asq-exit-deadline", daemon=True).start()


def create_app(protocol: Protocol, store: Store, arm, admin_token: str, protocol_text: str = "",
               env=None, arm_view=None, bag_folder: Path | None = None) -> FastAPI:
    """The study app over an open store; ``admin_token`` guards the experimenter's endpoints.

    With ``env`` (the study's environment) the Rollout condition's requests carry the
    robot's current best trajectory; with ``arm_view`` (an :class:`asqrl.study.arm.ArmView`)
    participants demonstrate on the arm in the browser; with ``bag_folder`` a real arm's
    bags dropped into ``bag_folder/participant-N/`` become participant N's demonstrations.
    """
    study = Study(protocol, store, arm, env)
    if arm_view is not None:
        arm_view.on_event = study.log  # what the 3D view sees (grabs, takes interrupted) goes into the events log
        arm_view.tolerance = protocol.takes.target_tolerance  # "At C" where the checks say the cup is at C
    if protocol_text:
        store.set_meta("protocol", protocol_text)
    watcher = None
    if bag_folder is not None:
        from .watch import BagWatcher

        watcher = BagWatcher(study, Path(bag_folder))

    app = FastAPI(title="asqrl study", version="1", docs_url=None, redoc_url=None, lifespan=_lifespan)
    app.state.study = study
    app.state.admin_token = admin_token
    app.state.arm_view = arm_view
    app.state.bag_folder = bag_folder
    app.state.watcher = watcher
    app.state.preparation = Preparation(study)
    app.state.shown = {}  # each participant's screen last shown, so that a screen is logged once
    joining = protocol.recruitment
    app.state.join_rate = recruitment.JoinRate(joining.joins_per_minute_per_address, joining.joins_per_minute) \
        if joining is not None else None
    app.add_middleware(LimitBody)
    app.add_middleware(AdminFirst)  # runs before LimitBody: no admin token, no body read, no limit checked
    app.add_middleware(SecurityHeaders)  # outermost: every response, the refusals of both above too, gets its headers
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(HTTPException, _http)
    app.add_exception_handler(Unavailable, _unavailable)
    app.add_exception_handler(AsqError, _unprocessable)
    app.add_exception_handler(Conflict, _conflict)
    for router in ROUTERS:
        app.include_router(router)
    return app


@asynccontextmanager
async def _lifespan(app: FastAPI):
    """Start learning the rollouts (unless ready) and watching the bag folder; stop watching on shutdown."""
    app.state.preparation.start()
    watcher = app.state.watcher
    if watcher is not None:
        watcher.start()
    yield
    if watcher is not None:
        watcher.stop()


MAX_DETAIL = 1000  # characters of a refusal's message


def one_line(text: str) -> str:
    """A refusal's message as a reply can carry it: one line, at most :data:`MAX_DETAIL` characters, and what
    UTF-8 cannot encode escaped (:func:`asqrl.study.protocol.printable`), so no message can turn a 4xx into a
    500 however odd the input it names."""
    text = " ".join(printable(text).split())
    return text if len(text) <= MAX_DETAIL else text[:MAX_DETAIL - 1] + "…"


def _where(loc: tuple) -> str:
    """Where a request's validation error is: ``answer.gender`` in the body, ``query kind``, ``path number``."""
    parts = [printable(str(p))[:40] for p in loc]
    if parts[:1] == ["body"]:
        return ".".join(parts[1:])
    return " ".join([parts[0], ".".join(parts[1:])]) if len(parts) > 1 else "".join(parts)


async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
    """A body, query, header or path that fails its model is a 422 whose ``detail`` is one line naming each
    field and what it must be. FastAPI's own handler echoes the input, which for a text UTF-8 cannot encode is
    a 500, and is a list where every other refusal here gives a text (:class:`asqrl.study.routes.models.Problem`)."""
    said = []
    for error in exc.errors()[:3]:
        if error.get("type") == "json_invalid":
            said.append(f"the body is not valid JSON ({(error.get('ctx') or {}).get('error', 'a decode error')})")
            continue
        message = str(error.get("msg", "is not valid")).removeprefix("Value error, ")
        where = _where(tuple(error.get("loc", ())))
        said.append(f"{where}: {message}" if where else message)
    more = len(exc.errors()) - len(said)
    return JSONResponse({"detail": one_line("; ".join(said) + (f" (and {more} more)" if more > 0 else ""))},
                        status_code=422)


async def _http(request: Request, exc: HTTPException) -> JSONResponse:
    """FastAPI's own reply to an HTTPException (its status and headers), its message made safe by
    :func:`one_line`."""
    if isinstance(exc.detail, str):
        exc = HTTPException(exc.status_code, one_line(exc.detail), exc.headers)
    return await http_exception_handler(request, exc)


async def _unprocessable(request: Request, exc: AsqError) -> JSONResponse:
    """A library error (a bad answer, a bad upload) is a 422 naming it."""
    return JSONResponse({"detail": one_line(str(exc))}, status_code=422)


async def _unavailable(request: Request, exc: Unavailable) -> JSONResponse:
    """The participant's 3D view is starting again (:mod:`asqrl.study.arm.workers`): a 503, to retry shortly."""
    return JSONResponse({"detail": one_line(str(exc))}, status_code=503, headers={"Retry-After": "5"})


async def _conflict(request: Request, exc: Conflict) -> JSONResponse:
    """Not now (another step is current, another tab drives the arm): a 409."""
    return JSONResponse({"detail": one_line(str(exc))}, status_code=409)
