"""The experimenter's API (``X-Admin-Token`` on every route): participants, a real arm's recordings, rollout files
for the lab's controller, the export, and the study file the server runs.

No path comes from a request: an upload goes to a fresh temporary folder under a
fixed name (a zipped bag's member names are flattened and checked), and the size
of an upload is counted as it streams in (:data:`asqrl.study.routes.guards.MAX_UPLOAD`).
"""

from __future__ import annotations

import asyncio
import io
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import Response

from ...errors import AsqError
from ..export import file_names
from .guards import MAX_UPLOAD, admin
from .models import NewParticipant, ParticipantNumber, Problem, Progress, Screen, StudyInfo, Trajectory

ROLLOUT_FORMATS = {"csv": "text/csv", "json": "application/json", "mcap": "application/octet-stream"}

router = APIRouter(dependencies=[Depends(admin)], responses={
    401: {"model": Problem, "description": "unknown or missing admin token (X-Admin-Token)"}})
UNKNOWN = {404: {"model": Problem, "description": "no such participant"}}


def known(request: Request, number: int) -> tuple[str, ...]:
    """Participant ``number``'s condition order; a 404 if there is no such participant."""
    person = request.app.state.study.store.person(number)
    if person is None:
        raise HTTPException(status_code=404, detail=f"no participant {number}")
    return tuple(person["conditions"])


@router.post("/api/admin/participants", response_model=NewParticipant)
def add_participant(request: Request) -> dict:
    """A new participant with a private token; their condition order is assigned when they consent."""
    store = request.app.state.study.store
    number, token = store.add_participant()
    order = store.participant_by_token(token)[1]
    return {"participant": number, "token": token, "order": list(order)}


@router.get("/api/admin/participants", response_model=list[Progress])
def list_participants(request: Request) -> list[dict]:
    """Everyone's progress: the step they are at, of how many."""
    study = request.app.state.study
    out = []
    for p in study.store.participants():
        step, index, total = study.current(p["participant"], tuple(p["conditions"]))
        out.append({**p, "step": index, "steps": total, "done": step is None,
                    "current": None if step is None else {"kind": step.kind, "key": step.key,
                                                          "condition": step.condition, "task": step.task}})
    return out


@router.post("/api/admin/participants/{number}/recording", response_model=Screen, responses={
    **UNKNOWN, 413: {"model": Problem, "description": "the upload is too large"}},
    openapi_extra={"requestBody": {"required": True, "content": {"application/octet-stream": {}}}})
async def upload_recording(request: Request, number: ParticipantNumber,
                           kind: str = Query(pattern="^(mcap|db3|zip)$",
                                             description="the upload: one .mcap or .db3 file, or a zipped "
                                                         "bag folder")) -> dict:
    """A real arm's bag as the participant's current demonstration (the same reading as ``asq demos import``);
    the participant's next screen."""
    study = request.app.state.study
    order = known(request, number)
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


@router.post("/api/admin/participants/{number}/demonstration", response_model=Screen, responses=UNKNOWN)
def post_demonstration(request: Request, number: ParticipantNumber, body: Trajectory) -> dict:
    """A simulated participant's demonstration as raw samples (recorded with ``source`` = simulated); their next
    screen."""
    order = known(request, number)
    return request.app.state.study.submit(number, order, body.step, {"t": body.t, "q": body.q}, source="simulated")


@router.get("/api/admin/rollout/{task}", response_class=Response, responses={
    200: {"description": "the rollout file, as an attachment",
          "content": {media: {"schema": {"type": "string", "format": "binary"}} for media in
                      dict.fromkeys(ROLLOUT_FORMATS.values())}},
    404: {"model": Problem, "description": "no such task, or no environment to roll out in"}})
def rollout_file(request: Request, task: str, format: str = Query("csv", pattern="^(csv|json|mcap)$")) -> Response:
    """The task's rollout (what Rollout shows), as ``asq rollout`` writes it, for a real arm's controller."""
    import numpy as np

    from ...rollout import write_trajectory

    study = request.app.state.study
    if task not in {t.name for t in study.protocol.tasks}:
        raise HTTPException(status_code=404, detail=f"no task {task!r}")
    trajectory = study.rollout(task)
    if trajectory is None:
        raise HTTPException(status_code=404, detail="this server has no environment to roll out in")
    with tempfile.TemporaryDirectory(prefix="asq-rollout-") as folder:
        path = write_trajectory(Path(folder) / f"rollout.{format}", np.asarray(trajectory["t"]),
                                np.asarray(trajectory["q"]), trajectory["joint_names"])
        data = path.read_bytes()
    return Response(data, media_type=ROLLOUT_FORMATS[format],
                    headers={"Content-Disposition": f'attachment; filename="rollout-{file_names([task])[task]}.{format}"'})


@router.get("/api/admin/export", response_class=Response, responses={
    200: {"description": "study-export.zip, as an attachment",
          "content": {"application/zip": {"schema": {"type": "string", "format": "binary"}}}}})
def export_zip(request: Request) -> Response:
    """``asq study export``'s files, zipped."""
    from ..export import export

    with tempfile.TemporaryDirectory(prefix="asq-export-") as folder:
        export(request.app.state.study.store, folder)
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(Path(folder).rglob("*")):
                if path.is_file():
                    archive.write(path, path.relative_to(folder).as_posix())
    return Response(buffer.getvalue(), media_type="application/zip",
                    headers={"Content-Disposition": 'attachment; filename="study-export.zip"'})


@router.get("/api/admin/study", response_model=StudyInfo)
def get_study(request: Request) -> dict:
    """The study file the server runs, and what it makes of it."""
    study, bag_folder = request.app.state.study, request.app.state.bag_folder
    protocol = study.protocol
    return {"protocol": study.store.meta("protocol") or "", "environment": protocol.environment,
            "features": list(study.features), "arm": protocol.arm,
            "tasks": [t.name for t in protocol.tasks],
            "rollout_tasks": [t.name for t in protocol.tasks] if any(c.rollout for c in protocol.conditions)
            else [], "bag_folder": str(bag_folder) if bag_folder else None, "placeholders": protocol.placeholders}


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
