"""The study's web layer: a thin FastAPI app over :class:`asqrl.study.session.Study`.

JSON API under ``/api/`` (its schema at ``/openapi.json``):

* ``GET /api/session`` (participant token in ``X-Token``): the current screen;
* ``POST /api/session`` ``{"step": KEY, "answer": {...}}``: answer the current step;
  the reply is the next screen, sent only after the answer is committed;
* ``POST /api/admin/participants`` and ``GET /api/admin/participants`` (admin token
  in ``X-Admin-Token``): add a participant (the next condition order, a private
  token), list everyone's progress;
* ``GET /api/admin/study``: the study file the server runs.

Authentication is one dependency per role; tokens are compared in constant time and
never logged. A bad body is a 4xx naming the problem and changes nothing; bodies
over :data:`MAX_BODY` bytes are refused before they are read whole; no path comes
from a request. The app is built by :func:`create_app`, so tests make a fresh one.
"""

from __future__ import annotations

import secrets

from fastapi import Depends, FastAPI, Header, HTTPException, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from ..errors import AsqError
from .protocol import Protocol
from .session import Conflict, Study
from .store import Store

MAX_BODY = 8 * 1024 * 1024  # bytes: a minute of joint samples at 1 kHz is about 5 MB of JSON


class Submission(BaseModel):
    step: str = Field(max_length=200, description="the key of the step answered, as the screen gave it")
    answer: dict = Field(description="the answer; its fields depend on the step's kind")


def create_app(protocol: Protocol, store: Store, arm, admin_token: str, protocol_text: str = "",
               env=None) -> FastAPI:
    """The study app over an open store; ``admin_token`` guards the experimenter's endpoints.

    With ``env`` (the study's environment) the Rollout condition's requests carry the
    robot's current best trajectory.
    """
    study = Study(protocol, store, arm, env)
    if protocol_text:
        store.set_meta("protocol", protocol_text)
    app = FastAPI(title="asqrl study", version="1", docs_url=None, redoc_url=None)

    @app.middleware("http")
    async def limit_body(request: Request, call_next):
        declared = request.headers.get("content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > MAX_BODY):
            return JSONResponse({"detail": f"the request body is over {MAX_BODY} bytes"}, status_code=413)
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
        return found

    def admin(x_admin_token: str = Header(default="", max_length=200)) -> None:
        if not secrets.compare_digest(x_admin_token.encode(), admin_token.encode()):
            raise HTTPException(status_code=401, detail="unknown or missing admin token (X-Admin-Token)")

    @app.get("/api/session")
    def get_session(who=Depends(participant)) -> dict:
        number, order = who
        return study.view(number, order)

    @app.post("/api/session")
    def post_session(submission: Submission, who=Depends(participant)) -> dict:
        number, order = who
        return study.submit(number, order, submission.step, submission.answer)

    @app.post("/api/admin/participants", dependencies=[Depends(admin)])
    def add_participant() -> dict:
        number, token = store.add_participant(order_for=protocol.order_for)
        order = store.participant_by_token(token)[1]
        return {"participant": number, "token": token, "order": list(order)}

    @app.get("/api/admin/participants", dependencies=[Depends(admin)])
    def list_participants() -> list[dict]:
        out = []
        for p in store.participants():
            step, index, total = study.current(p["participant"], tuple(p["conditions"]))
            out.append({**p, "step": index, "steps": total, "done": step is None})
        return out

    @app.get("/api/admin/study", dependencies=[Depends(admin)])
    def get_study() -> dict:
        return {"protocol": store.meta("protocol") or "", "environment": protocol.environment,
                "features": list(study.features)}

    return app
