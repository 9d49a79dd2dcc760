"""The study's web layer: a thin FastAPI app over :class:`asqrl.study.session.Study`.

Pages: ``/`` is the participant's (their private link is ``/#token=…``: the token
stays in the browser, never in a request line), ``/admin`` the experimenter's.
Both talk to the JSON API under ``/api/`` (its schema at ``/openapi.json``):

* ``GET /api/session`` (participant token in ``X-Token``): the current screen;
* ``POST /api/session`` ``{"step": KEY, "answer": {...}}``: answer the current step;
  the reply is the next screen, sent only after the answer is committed; every
  answer is typed (:func:`asqrl.study.protocol.check_answer`); a demonstration is
  ``{"take": ID}``, the take the server holds for the 3D arm (refused with a 403 in
  a real-arm study, where the experimenter records it);
* ``POST /api/arm``, ``POST /api/arm/record``, ``GET /api/arm/take``,
  ``POST /api/arm/play`` (participant token): the 3D arm of
  :mod:`asqrl.study.arm_view`, its take and the robot's rollout; the view itself is
  viser's client at ``/arm/{key}/`` with its websocket relayed at ``/arm/{key}``,
  ``key`` a random capability of one participant;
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

Authentication is one dependency per role; tokens are compared in constant time and
never logged. A bad body is a 4xx naming the problem and changes nothing; bodies
over :data:`MAX_ANSWER_BODY` bytes (raw demonstrations: :data:`MAX_BODY`, uploads:
:data:`MAX_UPLOAD`) are refused before they are read whole; no path comes from a
request. The app is built by
:func:`create_app`, so tests make a fresh one.
"""

from __future__ import annotations

import asyncio
import io
import ipaddress
import logging
import re
import secrets
import shutil
import threading
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path

from fastapi import Depends, FastAPI, Header, HTTPException, Query, Request, WebSocket
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt

from ..errors import AsqError
from .protocol import Protocol
from .relay import client_page, relay
from .recruitment import recruitment_routes
from .session import Conflict, Study
from .store import Store

log = logging.getLogger("asqrl.study")

MAX_BODY = 8 * 1024 * 1024  # bytes: a minute of joint samples at 1 kHz is about 5 MB of JSON
MAX_ANSWER_BODY = 64 * 1024  # bytes: any other request (a participant's answer is at most 16 KB of JSON)
MAX_UPLOAD = 256 * 1024 * 1024  # bytes: a real arm's bag (an hour of joint states at 1 kHz is about 200 MB)
WEB = Path(__file__).parent / "web"
PAGES = {"index.html": "text/html", "admin.html": "text/html", "app.js": "text/javascript",
         "admin.js": "text/javascript", "common.js": "text/javascript", "style.css": "text/css",
         "join.html": "text/html", "join.js": "text/javascript"}
UPLOAD_KINDS = ("mcap", "db3", "zip")
ROLLOUT_FORMATS = {"csv": "text/csv", "json": "application/json", "mcap": "application/octet-stream"}


class Submission(BaseModel):
    model_config = ConfigDict(extra="forbid")
    step: str = Field(max_length=200, description="the key of the step answered, as the screen gave it")
    answer: dict = Field(description="the answer; its fields depend on the step's kind")


class Trajectory(BaseModel):
    model_config = ConfigDict(extra="forbid")
    step: str = Field(max_length=200, description="the key of the demonstration step answered")
    t: list[StrictFloat | StrictInt] = Field(description="seconds since the start, increasing")
    q: list[list[StrictFloat | StrictInt]] = Field(description="joint positions per sample (radians)")


class Record(BaseModel):
    model_config = ConfigDict(extra="forbid")
    action: str = Field(pattern="^(start|stop|redo)$", description="start, stop or redo the take")
    discard: StrictBool = Field(False, description="start: throw away the take held (the page asked first)")


class TargetChoice(BaseModel):
    model_config = ConfigDict(extra="forbid")
    target: str = Field(max_length=40, description="another of the study's targets, for this task's demonstrations")


def _unzip_bag(data: bytes, folder: Path) -> Path:
    """A zipped bag folder, unpacked under ``folder``; member names are never trusted as paths. A damaged
    member (a bad CRC, a broken or truncated compressed stream) or one that cannot be unpacked (encrypted,
    an unknown compression) is an :class:`AsqError` naming it, so the upload is a 422, never a 500."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        members = [m for m in archive.infolist() if not m.filename.endswith("/")]  # not is_dir(): a name may be ""
    except zipfile.BadZipFile:
        raise AsqError("the upload is not a zip file") from None
    except (NotImplementedError, ValueError, EOFError) as exc:  # a damaged directory (a bad offset or version)
        raise AsqError(f"the zip file is damaged ({exc}); zip the bag folder again") from None
    if not members or len(members) > 64:
        raise AsqError("a zipped bag holds metadata.yaml and its .db3 or .mcap files (at most 64 files)")
    bag = folder / "bag"
    bag.mkdir()
    total = 0
    for member in members:
        name = Path(member.filename).name  # flatten: no folder of the archive becomes a path here
        if not name or name.startswith(".") or (name != "metadata.yaml" and Path(name).suffix not in (".db3",
                                                                                                      ".mcap")):
            raise AsqError(f"unexpected file {name!r} in the zipped bag")
        total += member.file_size
        if total > MAX_UPLOAD:
            raise AsqError(f"the unpacked bag is over {MAX_UPLOAD} bytes")
        try:
            with archive.open(member) as source, open(bag / name, "wb") as target:
                shutil.copyfileobj(source, target, 1 << 20)
        except (zipfile.BadZipFile, zlib.error, EOFError, ValueError) as exc:
            raise AsqError(f"{name!r} in the zipped bag is damaged ({exc}); zip the bag folder again") from None
        except (NotImplementedError, RuntimeError) as exc:  # an unknown compression method, or encrypted
            raise AsqError(f"{name!r} in the zipped bag cannot be unpacked: {exc}") from None
    if not (bag / "metadata.yaml").is_file():
        raise AsqError("the zipped bag has no metadata.yaml")
    return bag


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
                                      status_code=413)(scope, receive, send)
        chunked = any(k == b"transfer-encoding" for k, _ in scope.get("headers", ()))
        if declared is None and chunked:  # a body of unknown length; no header at all is no body (curl -X POST)
            return await JSONResponse({"detail": "a request body needs a Content-Length"},
                                      status_code=411)(scope, receive, send)
        return await self.app(scope, receive, send)


class BehindProxy:
    """ASGI middleware: a reverse proxy's ``X-Forwarded-Proto``, ``X-Forwarded-For`` (uvicorn's
    ``ProxyHeadersMiddleware``) and ``X-Forwarded-Prefix`` (the ``root_path``) applied to requests whose direct peer
    is in ``trusted`` (see :func:`trusted_proxies`); from anyone else they are ignored, so nobody can change the
    URLs the server hands out by sending the headers themselves."""

    def __init__(self, app, trusted: str) -> None:
        from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

        self.app = app
        self.forwarded = ProxyHeadersMiddleware(app, trusted_hosts=trusted)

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


def _uvicorn_options(app: FastAPI, root_path: str = "", forwarded_allow_ips: str = "") -> tuple[object, dict]:
    """The app and uvicorn's options for :func:`running` and :func:`serve`: forwarded headers are trusted from
    ``forwarded_allow_ips`` only (by default from nobody, not even 127.0.0.1), the access log is off."""
    if forwarded_allow_ips:
        app = BehindProxy(app, trusted_proxies(forwarded_allow_ips))
    return app, {"root_path": proxy_prefix(root_path), "proxy_headers": False, "log_level": "warning",
                 "access_log": False}


@contextmanager
def running(app: FastAPI, host: str = "127.0.0.1", port: int = 0, root_path: str = "",
            forwarded_allow_ips: str = "") -> Iterator[str]:
    """Serve ``app`` with uvicorn in a background thread while the block runs (tests, benchmarks, notebooks);
    yields its URL. ``port`` 0 takes a free one; ``root_path`` and ``forwarded_allow_ips`` as for :func:`serve`."""
    import threading
    import time

    import uvicorn

    app, options = _uvicorn_options(app, root_path, forwarded_allow_ips)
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


def serve(app: FastAPI, host: str, port: int, root_path: str = "", forwarded_allow_ips: str = "") -> None:
    """Serve ``app`` with uvicorn until interrupted (``asq study serve``). ``root_path``: the prefix a reverse proxy
    serves the study under, stripped by the proxy before forwarding (``/asq``); ``forwarded_allow_ips``: the proxy's
    addresses, whose ``X-Forwarded-*`` headers count."""
    import uvicorn

    app, options = _uvicorn_options(app, root_path, forwarded_allow_ips)
    uvicorn.run(app, host=host, port=port, **options)


def create_app(protocol: Protocol, store: Store, arm, admin_token: str, protocol_text: str = "",
               env=None, view=None, bag_folder: Path | None = None) -> FastAPI:
    """The study app over an open store; ``admin_token`` guards the experimenter's endpoints.

    With ``env`` (the study's environment) the Rollout condition's requests carry the
    robot's current best trajectory; with ``view`` (an :class:`asqrl.study.arm_view.ArmView`)
    participants demonstrate on the arm in the browser; with ``bag_folder`` a real arm's
    bags dropped into ``bag_folder/participant-N/`` become participant N's demonstrations.
    """
    study = Study(protocol, store, arm, env)
    if view is not None:
        view.on_event = study.log  # what the 3D view sees (grabs, takes interrupted) goes into the events log
        view.tolerance = protocol.takes.target_tolerance  # "At C" where the checks say the cup is at C
    if protocol_text:
        store.set_meta("protocol", protocol_text)
    watcher = None
    if bag_folder is not None:
        from .watch import BagWatcher

        watcher = BagWatcher(study, Path(bag_folder))

    preparing = threading.Lock()
    failed: list[str] = []

    def prepare_in_background() -> None:
        """Learn the rollouts in a thread (once), unless they are ready: nothing slow runs in a request."""
        if study.ready or not preparing.acquire(blocking=False):
            return

        def run() -> None:
            try:
                study.prepare()
            except Exception as exc:  # reported by /api/ready and to participants, never a traceback
                log.exception("preparing the study")
                failed.append(str(exc) or type(exc).__name__)

        threading.Thread(target=run, name="asq-study-prepare", daemon=True).start()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        prepare_in_background()
        if watcher is not None:
            watcher.start()
        yield
        if watcher is not None:
            watcher.stop()

    app = FastAPI(title="asqrl study", version="1", docs_url=None, redoc_url=None, lifespan=lifespan)
    app.state.study = study

    app.add_middleware(LimitBody)

    @app.exception_handler(AsqError)
    async def bad_answer(request: Request, exc: AsqError):
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(Conflict)
    async def conflict(request: Request, exc: Conflict):
        return JSONResponse({"detail": str(exc)}, status_code=409)

    def participant(x_token: str = Header(default="", max_length=200)) -> tuple[int, tuple[str, ...]]:
        found = store.participant_by_token(x_token) if x_token else None
        if found is None:
            raise HTTPException(status_code=401, detail="unknown or missing participant token (X-Token)")
        if not study.ready:
            prepare_in_background()
            raise HTTPException(status_code=503, headers={"Retry-After": "5"},
                                detail=f"the study could not be prepared: {failed[0]}" if failed else
                                "the study is being prepared (the robot is learning what to show); "
                                "try again in a minute")
        return found

    async def admin(x_admin_token: str = Header(default="", max_length=200)) -> None:
        if not secrets.compare_digest(x_admin_token.encode(), admin_token.encode()):
            raise HTTPException(status_code=401, detail="unknown or missing admin token (X-Admin-Token)")

    def page(name: str) -> Response:
        return Response((WEB / name).read_bytes(), media_type=PAGES[name],
                        headers={"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff"})

    @app.get("/", include_in_schema=False)
    def participant_page() -> Response:
        return page("index.html")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/admin", include_in_schema=False)
    def admin_page() -> Response:
        return page("admin.html")

    @app.get("/static/{name}", include_in_schema=False)
    def static(name: str) -> Response:
        if name not in PAGES:  # a fixed set of files: the name is looked up, never used as a path
            raise HTTPException(status_code=404, detail="no such file")
        return page(name)

    shown: dict[int, str] = {}  # each participant's screen last shown, so that a screen is logged once

    @app.get("/api/session")
    def get_session(who=Depends(participant)) -> dict:
        number, order = who
        out = study.view(number, order)
        screen = out.get("key") or out["kind"]
        if shown.get(number) != screen:  # the time spent on each screen is the gap to the next one
            shown[number] = screen
            study.log(number, "screen", screen)
        return out

    @app.post("/api/session")
    def post_session(submission: Submission, who=Depends(participant),
                     x_tab: str = Header(default="", max_length=64)) -> dict:
        number, order = who
        current, _, _ = study.current(number, order)
        if current is None or current.key != submission.step or current.kind != "demonstration":
            return study.submit(number, order, submission.step, submission.answer)
        if protocol.arm == "real":
            raise HTTPException(status_code=403, detail="in this study your experimenter records your "
                                                        "demonstration on the robot; this page moves on by itself")
        answer = submission.answer
        if set(answer) != {"take"} or not isinstance(answer["take"], str):
            raise HTTPException(status_code=422, detail="demonstration: submit {\"take\": ID}, the id of the take "
                                                        "recorded on the 3D arm")
        driving(number, x_tab)
        take = arm_view().take(number)
        if take is None or not secrets.compare_digest(take["id"].encode(), answer["take"].encode()):
            if study.store.answer(number, current.key) is not None:  # already recorded: a retry
                return study.submit(number, order, current.key, answer, source="sim")
            raise Conflict("that take is no longer held (it was redone or replaced): record the demonstration "
                           "again")
        out = study.submit(number, order, current.key, {"t": take["t"], "q": take["q"], "take": take["id"]},
                           source="sim")
        view.submitted(number)  # the take is a demonstration now: the arm goes back to the start
        return out

    def arm_view():
        if view is None:
            raise HTTPException(status_code=404, detail="this study has no arm in the browser "
                                                        "(demonstrations.arm is not 'simulated')")
        return view

    def arm_state(number: int, order: tuple[str, ...]) -> dict:
        """The take's state, with its checks against the study file's rules when one is held."""
        state = arm_view().state(number)
        step, _, _ = study.current(number, order)
        held = view.take(number)
        if state["take"] is not None and held is not None and step is not None and step.kind == "demonstration":
            state["take"]["check"] = study.check(number, step, held["t"], held["q"]).as_dict()
        return state

    def driving(number: int, tab: str) -> None:
        if not arm_view().drives(number, tab or None):
            raise Conflict("this study is open in another tab or window, which drives the arm now: go on there, "
                           "or use this one instead")

    @app.post("/api/arm")
    def open_arm(request: Request, who=Depends(participant),
                 x_tab: str = Header(default="", max_length=64)) -> dict:
        """The participant's 3D view for this browser tab (``X-Tab``, the page's id for itself), which drives the
        arm from now on: where to load it (under the proxy's prefix, if any), and the take's state."""
        number, order = who
        key = arm_view().claim(number, x_tab or None)
        return {"view": f"{request.scope.get('root_path', '')}/arm/{key}/", **arm_state(number, order)}

    @app.post("/api/arm/record")
    def record(body: Record, who=Depends(participant), x_tab: str = Header(default="", max_length=64)) -> dict:
        """Start (from the start pose), stop or redo the take; a stopped take comes back with its checks."""
        number, order = who
        driving(number, x_tab)
        arm_view().record(number, body.action, discard=body.discard)
        state = arm_state(number, order)
        detail = ""
        if body.action == "stop" and state["take"] is not None:
            check = state["take"].get("check") or {}
            detail = f"{state['take']['duration_s']:.1f} s" + (
                f", refused: {check['problem']}" if check.get("problem") else ", passes the checks" if check else "")
        study.log(number, {"start": "record", "stop": "stop", "redo": "redo"}[body.action], detail)
        return state

    @app.post("/api/arm/target")
    def change_target(body: TargetChoice, who=Depends(participant),
                      x_tab: str = Header(default="", max_length=64)) -> dict:
        """Choose another target for this task's demonstrations (the take held is thrown away); the new screen."""
        number, order = who
        driving(number, x_tab)
        out = study.change_target(number, order, body.target)
        arm_view().record(number, "redo")
        return out

    @app.get("/api/arm/take")
    def take(who=Depends(participant)) -> dict:
        recorded = arm_view().take(who[0])
        if recorded is None:
            raise HTTPException(status_code=404, detail="no take recorded (press Record, move the cup, press Stop)")
        return recorded

    @app.post("/api/arm/play")
    def play(who=Depends(participant)) -> dict:
        """Play the robot's rollout for the participant's current step (a Rollout request)."""
        number, order = who
        v = arm_view()
        screen = study.view(number, order)
        trajectory = screen.get("trajectory")
        if screen.get("kind") != "request" or not trajectory:
            raise Conflict("the robot shows a trajectory only at a Rollout request")
        v.play(number, trajectory["t"], trajectory["q"])
        return v.state(number)

    @app.post("/api/arm/view")
    def reset_view(who=Depends(participant)) -> dict:
        """Every tab of the participant's 3D view back to the study's default camera (the page's Reset view)."""
        v = arm_view()
        v.reset_camera(who[0])
        study.log(who[0], "camera reset")
        return v.state(who[0])

    @app.get("/arm/{key}/", include_in_schema=False)
    def arm_client(key: str) -> Response:
        arm_view()
        if view.participant_for(key) is None:
            raise HTTPException(status_code=404, detail="no such view")
        return Response(client_page(), media_type="text/html", headers={"Cache-Control": "no-store"})

    @app.websocket("/arm/{key}")
    async def arm_socket(socket: WebSocket, key: str) -> None:
        """Relay one browser tab's viser connection to the internal viser server (:mod:`asqrl.study.relay`)."""
        who = view.participant_for(key) if view is not None else None
        if who is None:
            await socket.close(code=1008)
            return
        await relay(socket, view, who, key)

    @app.post("/api/admin/participants", dependencies=[Depends(admin)])
    def add_participant() -> dict:
        number, token = store.add_participant()  # their order is assigned when they consent
        order = store.participant_by_token(token)[1]
        return {"participant": number, "token": token, "order": list(order)}

    @app.get("/api/admin/participants", dependencies=[Depends(admin)])
    def list_participants() -> list[dict]:
        out = []
        for p in store.participants():
            step, index, total = study.current(p["participant"], tuple(p["conditions"]))
            out.append({**p, "step": index, "steps": total, "done": step is None,
                        "current": None if step is None else {"kind": step.kind, "key": step.key,
                                                              "condition": step.condition, "task": step.task}})
        return out

    @app.get("/api/ready")
    def ready() -> dict:
        """Whether the study is ready for participants (every task's reward and rollout learned); no data, no
        token."""
        if not study.ready:
            prepare_in_background()
        return {"ready": study.ready, "rollout_tasks": len(study.rollout_tasks), "error": failed[0] if failed
                else None}

    def known(number: int) -> tuple[str, ...]:
        person = store.person(number)
        if person is None:
            raise HTTPException(status_code=404, detail=f"no participant {number}")
        return tuple(person["conditions"])

    @app.post("/api/admin/participants/{number}/recording", dependencies=[Depends(admin)])
    async def upload_recording(number: int, request: Request,
                               kind: str = Query(pattern="^(mcap|db3|zip)$",
                                                 description="the upload: one .mcap or .db3 file, or a zipped "
                                                             "bag folder")) -> dict:
        """A real arm's bag as the participant's current demonstration (the same reading as ``asq demos import``)."""
        order = known(number)
        data = bytearray()
        async for chunk in request.stream():
            data += chunk
            if len(data) > MAX_UPLOAD:
                raise HTTPException(status_code=413, detail=f"the upload is over {MAX_UPLOAD} bytes")
        if not data:
            raise HTTPException(status_code=422, detail="the upload is empty")

        def imported() -> dict:
            with tempfile.TemporaryDirectory(prefix="asq-upload-") as folder:
                folder = Path(folder)
                if kind == "zip":
                    path = _unzip_bag(bytes(data), folder)
                else:
                    path = folder / f"recording.{kind}"
                    path.write_bytes(data)
                return study.import_recording(number, order, path)

        return await asyncio.to_thread(imported)

    @app.post("/api/admin/participants/{number}/demonstration", dependencies=[Depends(admin)])
    def post_demonstration(number: int, body: Trajectory) -> dict:
        """A simulated participant's demonstration as raw samples (recorded with ``source`` = simulated)."""
        order = known(number)
        return study.submit(number, order, body.step, {"t": body.t, "q": body.q}, source="simulated")

    @app.get("/api/admin/rollout/{task}", dependencies=[Depends(admin)])
    def rollout_file(task: str, format: str = Query("csv", pattern="^(csv|json|mcap)$")) -> Response:
        """The task's rollout (what Rollout shows), as ``asq rollout`` writes it, for a real arm's controller."""
        import numpy as np

        from ..rollout import write_trajectory

        if task not in {t.name for t in protocol.tasks}:
            raise HTTPException(status_code=404, detail=f"no task {task!r}")
        trajectory = study.rollout(task)
        if trajectory is None:
            raise HTTPException(status_code=404, detail="this server has no environment to roll out in")
        with tempfile.TemporaryDirectory(prefix="asq-rollout-") as folder:
            path = write_trajectory(Path(folder) / f"rollout.{format}", np.asarray(trajectory["t"]),
                                    np.asarray(trajectory["q"]), trajectory["joint_names"])
            data = path.read_bytes()
        return Response(data, media_type=ROLLOUT_FORMATS[format],
                        headers={"Content-Disposition": f'attachment; filename="rollout-{task}.{format}"'})

    @app.get("/api/admin/export", dependencies=[Depends(admin)])
    def export_zip() -> Response:
        """``asq study export``'s files, zipped."""
        from .export import export

        with tempfile.TemporaryDirectory(prefix="asq-export-") as folder:
            export(store, folder)
            buffer = io.BytesIO()
            with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
                for path in sorted(Path(folder).rglob("*")):
                    if path.is_file():
                        archive.write(path, path.relative_to(folder).as_posix())
        return Response(buffer.getvalue(), media_type="application/zip",
                        headers={"Content-Disposition": 'attachment; filename="study-export.zip"'})

    @app.get("/api/admin/study", dependencies=[Depends(admin)])
    def get_study() -> dict:
        return {"protocol": store.meta("protocol") or "", "environment": protocol.environment,
                "features": list(study.features), "arm": protocol.arm,
                "tasks": [t.name for t in protocol.tasks],
                "rollout_tasks": [t.name for t in protocol.tasks] if any(c.rollout for c in protocol.conditions)
                else [], "bag_folder": str(bag_folder) if bag_folder else None}

    app.include_router(recruitment_routes(study, admin, page, view))
    return app
