"""Online recruitment: participants join through an entry link, once per external ID (the ``[recruitment]`` section).

The platform (Prolific, by default) sends each person to
``/join?PROLIFIC_PID=…&STUDY_ID=…&SESSION_ID=…`` (the parameters' names are the
study file's). The page ``/join`` reads them from its query string and posts them,
as a query string again, to ``POST /api/join``, which

* validates them (:data:`EXTERNAL_ID`: 1–64 letters, digits, ``.``, ``_``, ``-``;
  the ID is required, the other two may be absent); none is ever used as a path;
* creates a participant bound to that external ID, at most once
  (:meth:`asqrl.study.store.Store.join`: one transaction, a UNIQUE index), with a
  fresh private token, which the joining browser keeps (``localStorage``); the same
  ID again with that token (``X-Token``) resumes the same participant;
* refuses the same ID without the token, or with another (409): from another
  browser the participant opens the private link the experimenter sends them, so
  knowing someone's ID is not enough to take over their session;
* refuses new participants while joining is closed (403); those who joined resume;
* bounds how fast participants are made: at most ``joins_per_minute_per_address``
  new participants a minute from one client address (behind a trusted proxy, its
  ``X-Forwarded-For``) and ``joins_per_minute`` from everyone (:class:`JoinRate`; a
  429 with ``Retry-After`` over either; resuming is not counted), and, with
  ``id_format``, refuses an ID of another format (422).

The experimenter (admin token) reads the recruitment's state, the entry link to
paste into the platform and the drop-outs (consented, not finished, no answer for
``dropout_after_minutes``) at ``GET /api/admin/recruitment``, opens or closes
joining with ``POST /api/admin/recruitment`` ``{"open": true|false}`` (kept in the
database's ``meta``, so it survives a restart), and re-issues a participant's
private link with ``POST /api/admin/participants/{n}/link`` (a fresh token: the old
link, and the token the joining browser kept, stop working).
"""

from __future__ import annotations

import math
import re
import threading
import time

from fastapi import APIRouter, Depends, Header, HTTPException, Request

from .connections import client_key
from .routes.guards import admin
from .routes.models import JoinInfo, Joined, Joining, JoiningState, NewLink, ParticipantNumber, Problem, Recruitment
from .routes.public import page
from .store import JoinRefused

#: an external ID, study ID or session ID as the entry link may carry it (Prolific's are 24 hexadecimal digits)
EXTERNAL_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
MAX_QUERY = 1000  # characters of the entry link's query string

#: the join page and API, and the experimenter's recruitment endpoints, for ``create_app`` to include; they read
#: the app's :class:`asqrl.study.session.Study` and 3D view from ``request.app.state``
router = APIRouter()
ADMIN = {401: {"model": Problem, "description": "unknown or missing admin token (X-Admin-Token)"}}
NOT_CONFIGURED = {404: {"model": Problem, "description": "the study file has no [recruitment] section"}}


#: the share of the study's bucket kept for addresses with a full bucket of their own (none of their joins taken
#: in the last minute or so): whoever polls fastest wins a first-come bucket, and 40 addresses joining as fast as
#: their own buckets allowed took every join of the study's for as long as they went on (the fourth attack trial:
#: 0 of 12 people arriving meanwhile got in); now they take only what is above the reserve
RESERVE = 1 / 3


class JoinRate:
    """Token buckets for new participants: one per client address (``per_address`` a minute, a burst of as many)
    and one for the study (``overall`` a minute), of which :data:`RESERVE` is only for an address's first join in
    a while. :meth:`take` takes a join from both or says in how many seconds to try again; :meth:`give_back`
    returns it (the request made nobody). Thread-safe; full buckets of addresses are forgotten, so memory stays
    bounded by the addresses seen within the last minute or so."""

    def __init__(self, per_address: int, overall: int) -> None:
        self.per_address, self.overall = per_address, overall
        self._lock = threading.Lock()
        self._study = (float(overall), time.monotonic())
        self._addresses: dict[str, tuple[float, float]] = {}

    @staticmethod
    def _level(bucket: tuple[float, float], size: int, now: float) -> float:
        return min(float(size), bucket[0] + (now - bucket[1]) * size / 60)

    def take(self, address: str) -> float:
        """0 if a join was taken for ``address``; else the seconds until one will be there (nothing taken)."""
        with self._lock:
            now = time.monotonic()
            if len(self._addresses) > 10_000:
                self._addresses = {k: b for k, b in self._addresses.items()
                                   if self._level(b, self.per_address, now) < self.per_address}
            mine = self._level(self._addresses.get(address, (self.per_address, now)), self.per_address, now)
            everyone = self._level(self._study, self.overall, now)
            # an address that joined someone lately (its bucket not full) leaves the reserve to those who did not
            floor = 1.0 if mine >= self.per_address else 1.0 + math.floor(RESERVE * self.overall)
            if mine < 1 or everyone < floor:
                return max((1 - mine) * 60 / self.per_address, (floor - everyone) * 60 / self.overall)
            self._addresses[address] = (mine - 1, now)
            self._study = (everyone - 1, now)
            return 0.0

    def give_back(self, address: str) -> None:
        with self._lock:
            now = time.monotonic()
            mine = self._level(self._addresses.get(address, (self.per_address, now)), self.per_address, now)
            self._addresses[address] = (min(float(self.per_address), mine + 1), now)
            self._study = (min(float(self.overall), self._level(self._study, self.overall, now) + 1), now)


def _parameter(request: Request, name: str, required: bool) -> str:
    """One parameter of the entry link, validated; "" when absent and not required."""
    if not name:
        return ""
    values = request.query_params.getlist(name)
    if not values and not required:
        return ""
    if len(values) != 1:
        raise HTTPException(status_code=422, detail=f"the entry link needs {name} once (open the link the study's "
                                                    "platform gave you)")
    if not EXTERNAL_ID.fullmatch(values[0]):
        raise HTTPException(status_code=422, detail=f"{name} must be 1 to 64 letters, digits, '.', '_' or '-'")
    return values[0]


def _configured(request: Request):
    """The study file's [recruitment] section; a 404 without one."""
    recruitment = request.app.state.study.protocol.recruitment
    if recruitment is None:
        raise HTTPException(status_code=404, detail="this study takes no participants by link (its study file "
                                                    "has no [recruitment] section)")
    return recruitment


def _is_open(request: Request) -> bool:
    """Whether new participants may join: the experimenter's last choice, else the study file's."""
    study = request.app.state.study
    state = study.store.meta("joining")
    return state == "open" if state is not None else bool(study.protocol.recruitment and
                                                         study.protocol.recruitment.open)


@router.get("/join", include_in_schema=False)
def join_page():
    return page("join.html")


@router.get("/api/join", response_model=JoinInfo, responses=NOT_CONFIGURED)
def join_info(request: Request) -> dict:
    """What the join page needs before joining: the study's title, the ID parameter's name, whether open."""
    r = _configured(request)
    return {"title": request.app.state.study.protocol.title, "platform": r.platform, "id_parameter": r.id_parameter,
            "open": _is_open(request)}


@router.post("/api/join", response_model=Joined, responses={
    **NOT_CONFIGURED, 403: {"model": Problem, "description": "joining is closed"},
    429: {"model": Problem, "description": "too many new participants this minute, from this address or in all"},
    409: {"model": Problem, "description": "this external ID joined already, from another browser"}})
def join(request: Request, x_token: str = Header(default="", max_length=200)) -> dict:
    """Join with the entry link's parameters (this request's query string): a new participant bound to the
    external ID, or, with the token the joining browser kept (``X-Token``), the same one again."""
    r = _configured(request)
    if len(request.url.query) > MAX_QUERY:
        raise HTTPException(status_code=422, detail=f"the entry link's query is over {MAX_QUERY} characters")
    external = _parameter(request, r.id_parameter, True)
    if r.id_pattern is not None and not r.id_pattern.fullmatch(external):
        raise HTTPException(status_code=422, detail=f"{r.id_parameter} is not an ID of this study's platform "
                                                    "(open the link the study's platform gave you)")
    study_id = _parameter(request, r.study_parameter, False)
    session_id = _parameter(request, r.session_parameter, False)
    rate, address = request.app.state.join_rate, client_key(request.client.host if request.client else "")
    wait = math.ceil(rate.take(address))
    over = f"too many people are joining at once; try again in {wait} s" if wait else ""
    if over and not x_token:  # over the rate, and no token that could resume someone: refused before any SQL
        raise HTTPException(status_code=429, headers={"Retry-After": str(wait)}, detail=over)
    joined = None
    try:
        joined = request.app.state.study.store.join(external, study_id, session_id, x_token, r.open, over)
    except JoinRefused as exc:
        raise HTTPException(status_code=exc.status, detail=str(exc),
                            headers={"Retry-After": str(wait)} if exc.status == 429 else None) from None
    finally:
        if not wait and (joined is None or joined["resumed"]):  # only a new participant is counted
            rate.give_back(address)
    return {**joined, "external_id": external}


@router.get("/api/admin/recruitment", dependencies=[Depends(admin)], response_model=Recruitment,
            response_model_exclude_unset=True, responses=ADMIN)
def recruitment_state(request: Request) -> dict:
    """Joining's state, the entry link's query, the placeholder codes left, and the drop-outs: consented,
    not finished, no answer for ``dropout_after_minutes`` (30 without a [recruitment] section)."""
    study = request.app.state.study
    r = study.protocol.recruitment
    minutes = r.dropout_after_minutes if r else 30.0
    now, dropouts = time.time(), []
    for p in study.store.participants():
        if p["consent"] != "agreed":
            continue
        step, _, _ = study.current(p["participant"], tuple(p["conditions"]))
        idle = (now - (p["last_answer"] or p["created"])) / 60
        if step is not None and idle >= minutes:
            dropouts.append({"participant": p["participant"], "idle_minutes": round(idle, 1)})
    out = {"configured": r is not None, "open": _is_open(request), "dropout_after_minutes": minutes,
           "dropouts": dropouts}
    if r is not None:
        names = [n for n in (r.id_parameter, r.study_parameter, r.session_parameter) if n]
        out.update(platform=r.platform, parameters=names, placeholders=r.placeholders,
                   link="/join?" + "&".join(f"{n}={{{{%{n}%}}}}" for n in names))
    return out


@router.post("/api/admin/recruitment", dependencies=[Depends(admin)], response_model=JoiningState,
             responses={**ADMIN, **NOT_CONFIGURED})
def set_joining(request: Request, body: Joining) -> dict:
    """Open or close joining by link (kept in the database); those who joined resume either way."""
    _configured(request)
    request.app.state.study.store.set_meta("joining", "open" if body.open else "closed")
    return {"open": body.open}


@router.post("/api/admin/participants/{number}/link", dependencies=[Depends(admin)], response_model=NewLink,
             responses={**ADMIN, 404: {"model": Problem, "description": "no such participant"}})
def reissue(request: Request, number: ParticipantNumber) -> dict:
    """A fresh private link for participant ``number``; the old one stops working."""
    token = request.app.state.study.store.rotate_token(number)
    if token is None:
        raise HTTPException(status_code=404, detail=f"no participant {number}")
    arm_view = request.app.state.arm_view
    if arm_view is not None:
        arm_view.revoke(number)  # and the 3D view's key: whoever held the old link loses the arm too
    return {"participant": number, "token": token}
