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
* ``GET /api/ready``: whether every task's rollout is learned (participants get a 503
  until then; ``asq study serve`` learns them before it listens);
* ``POST /api/admin/participants/{n}/recording?kind=mcap|db3|zip``: a real arm's ROS 2
  bag as participant ``n``'s current demonstration; ``GET /api/admin/rollout/{task}
  ?format=csv|json|mcap``: the task's rollout as ``asq rollout`` writes it, for the
  lab's controller; ``GET /api/admin/export``: ``asq study export``'s files as a zip;
* ``GET /api/admin/study``: the study file the server runs;
* ``/join``, ``/api/join`` and ``/api/admin/recruitment``: online recruitment, see
  :mod:`asqrl.study.recruitment`.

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
import logging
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
from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt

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
    action: str = Field(pattern="^(start|stop|redo)$", description="start, stop or redo the take")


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


@contextmanager
def running(app: FastAPI, host: str = "127.0.0.1", port: int = 0) -> Iterator[str]:
    """Serve ``app`` with uvicorn in a background thread while the block runs (tests, benchmarks, notebooks);
    yields its URL. ``port`` 0 takes a free one."""
    import threading
    import time

    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False))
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


def create_app(protocol: Protocol, store: Store, arm, admin_token: str, protocol_text: str = "",
               env=None, view=None, bag_folder: Path | None = None) -> FastAPI:
    """The study app over an open store; ``admin_token`` guards the experimenter's endpoints.

    With ``env`` (the study's environment) the Rollout condition's requests carry the
    robot's current best trajectory; with ``view`` (an :class:`asqrl.study.arm_view.ArmView`)
    participants demonstrate on the arm in the browser; with ``bag_folder`` a real arm's
    bags dropped into ``bag_folder/participant-N/`` become participant N's demonstrations.
    """
    study = Study(protocol, store, arm, env)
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

    @app.middleware("http")
    async def limit_body(request: Request, call_next):
        declared = request.headers.get("content-length")
        path = request.url.path
        limit = MAX_UPLOAD if path.endswith("/recording") else MAX_BODY if path.endswith("/demonstration") \
            else MAX_ANSWER_BODY
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            return JSONResponse({"detail": f"the request body is over {limit} bytes"}, status_code=413)
        if declared is None and request.method in ("POST", "PUT", "PATCH"):
            return JSONResponse({"detail": "a request body needs a Content-Length"}, status_code=411)
        return await call_next(request)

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

    def admin(x_admin_token: str = Header(default="", max_length=200)) -> None:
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

    @app.get("/api/session")
    def get_session(who=Depends(participant)) -> dict:
        number, order = who
        return study.view(number, order)

    @app.post("/api/session")
    def post_session(submission: Submission, who=Depends(participant)) -> dict:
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

    @app.post("/api/arm")
    def open_arm(who=Depends(participant)) -> dict:
        """The participant's 3D view: where to load it, and the take's state."""
        v = arm_view()
        return {"view": f"/arm/{v.key_for(who[0])}/", **v.state(who[0])}

    @app.post("/api/arm/record")
    def record(body: Record, who=Depends(participant)) -> dict:
        return arm_view().record(who[0], body.action)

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
        """Whether the study is ready for participants (every task's rollout learned); no data, no token."""
        if not study.ready:
            prepare_in_background()
        return {"ready": study.ready, "rollout_tasks": len(study.rollout_tasks), "error": failed[0] if failed
                else None}

    def known(number: int) -> tuple[str, ...]:
        for p in store.participants():
            if p["participant"] == number:
                return tuple(p["conditions"])
        raise HTTPException(status_code=404, detail=f"no participant {number}")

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
