"""What the study's JSON API takes and returns, as pydantic models, so that ``/openapi.json`` documents it.

A reply built by :class:`asqrl.study.session.Study` (a screen) declares the fields every
one has and keeps the rest (``extra="allow"``): a screen's fields depend on its kind.
Fields that only some replies carry have a default and their routes leave unset
fields out (``response_model_exclude_unset``), so a reply is what the route returned.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Path
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, model_validator
from pydantic_core import PydanticCustomError

from ..protocol import UNSTORABLE, unencodable

#: the largest number a path may carry (``/api/admin/participants/{number}/…``): SQLite's largest integer, so
#: a larger one is a 422 that says so, never an OverflowError (a 500) when the store is asked for it
MAX_NUMBER = 2 ** 63 - 1
#: a participant's number in a path, as every route that takes one declares it
ParticipantNumber = Annotated[int, Path(ge=1, le=MAX_NUMBER, description="the participant's number")]


class Problem(BaseModel):
    """A refusal: a 4xx whose ``detail`` names the problem (the request changed nothing)."""
    detail: str


# what clients send

class Incoming(BaseModel):
    """Every JSON body a client sends: besides its own fields' checks, no text in it (a key, a value, however
    deep) that cannot be stored (:func:`~asqrl.study.protocol.unencodable`), so that nothing stored from it
    breaks a file or a reply later; the 422 names where it is (``answer.gender``) and never echoes it."""

    @model_validator(mode="before")
    @classmethod
    def _utf8(cls, data: object) -> object:
        where = unencodable(data)
        if where is not None:
            raise PydanticCustomError("unencodable", "{where}: " + UNSTORABLE, {"where": where})
        return data


class Submission(Incoming):
    model_config = ConfigDict(extra="forbid")
    step: str = Field(max_length=200, description="the key of the step answered, as the screen gave it")
    answer: dict = Field(description="the answer; its fields depend on the step's kind")


class Trajectory(Incoming):
    model_config = ConfigDict(extra="forbid")
    step: str = Field(max_length=200, description="the key of the demonstration step answered, as the screen gave "
                                                  "it")
    t: list[StrictFloat | StrictInt] = Field(description="seconds since the start, increasing")
    q: list[list[StrictFloat | StrictInt]] = Field(description="joint positions per sample (radians)")


class Record(Incoming):
    model_config = ConfigDict(extra="forbid")
    action: str = Field(pattern="^(start|stop|redo)$", description="start, stop or redo the take")
    discard: StrictBool = Field(False, description="start: throw away the take held (the page asked first)")


class Played(Incoming):
    model_config = ConfigDict(extra="forbid")
    step: str = Field(max_length=200, description="the key of the screen whose explanation is played (the "
                                                  "current one)")


class TargetChoice(Incoming):
    model_config = ConfigDict(extra="forbid")
    target: str = Field(max_length=40, description="another of the study's targets, for this task's demonstrations")


class Joining(Incoming):
    open: bool = Field(description="true: new participants may join by the entry link; false: only those who "
                                   "joined resume")


# what the participant's page is given

class Screen(BaseModel):
    """The participant's current screen (:meth:`asqrl.study.session.Study.view`): these fields, then those of
    its ``kind`` (``key``, ``text``, ``trajectory``, ``targets``, ...)."""
    model_config = ConfigDict(extra="allow")
    participant: int
    step: int = Field(description="the screen's index among the participant's steps")
    steps: int = Field(description="how many steps the session has")
    order: list[str] = Field(description="the participant's condition order ([] before consent)")
    kind: str = Field(description="consent, demographics, introduction, request, target, demonstration, "
                                  "emphasis, tlx, preference, done or declined")


class TakeChecks(BaseModel):
    """A take against the study file's rules (:class:`asqrl.study.takes.TakeCheck`)."""
    ok: bool
    problem: str | None = Field(description="why the take would be refused; null when it passes")
    path_m: float
    duration_s: float
    distance_m: float | None = Field(description="from the cup's end to the chosen target")
    tilt_deg: float = Field(description="the cup's largest tilt from upright")
    ended_at: str | None = Field(description="the target the cup ended at, if any")


class TakeSummary(BaseModel):
    """The take held for the participant, as the page shows it."""
    id: str
    samples: int
    duration_s: float
    interrupted: str | None = Field(description="why the take ended without Stop, if it did")
    check: TakeChecks | None = Field(None, description="present at a demonstration step")
    feedback: str | None = Field(None, description="what the page says of it at a demonstration step: why it is "
                                                   "refused, or that it reached its target (at a practice, how "
                                                   "upright the cup stayed)")


class ArmState(BaseModel):
    """The participant's 3D arm: recording or playing, how many tabs view it, the take held."""
    recording: bool
    playing: bool
    showing: str | None = Field(None, description="the path of the counterfactual pair being shown (matters or "
                                                  "ignored), while the robot shows it")
    views: int
    take: TakeSummary | None


class OpenedArm(BaseModel):
    """Where to load the tab's 3D view (under the proxy's prefix, if any), and the arm's state."""
    view: str = Field(description="the view's URL path, /arm/{key}/ (the key is this participant's capability)")
    recording: bool
    playing: bool
    showing: str | None = Field(None, description="the path of the counterfactual pair being shown, if any")
    views: int
    take: TakeSummary | None


class Take(BaseModel):
    """The take held: its id and samples."""
    id: str
    t: list[float] = Field(description="seconds since the take started")
    q: list[list[float]] = Field(description="joint positions per sample (radians)")
    interrupted: str | None


class Readiness(BaseModel):
    ready: bool = Field(description="every task's reward and rollout learned: participants may start")
    rollout_tasks: int = Field(description="how many tasks the Rollout condition shows a rollout for")
    error: str | None = Field(description="why the study could not be prepared, if it could not")


# what the experimenter's page is given

class NewParticipant(BaseModel):
    participant: int
    token: str = Field(description="their private token: their link is /#token=TOKEN")
    order: list[str] = Field(description="their condition order ([] until they consent)")


class CurrentStep(BaseModel):
    kind: str
    key: str
    condition: str
    task: str


class Progress(BaseModel):
    """One participant and how far they are (the store's fields, then the session's)."""
    model_config = ConfigDict(extra="allow")
    participant: int
    token: str
    conditions: list[str]
    answered: int
    last_answer: float | None
    external_id: str | None
    study_id: str | None
    session_id: str | None
    consent: str | None
    created: float
    step: int
    steps: int
    done: bool
    current: CurrentStep | None


class StudyInfo(BaseModel):
    protocol: str = Field(description="the study file the server runs (TOML)")
    environment: str
    features: list[str]
    arm: str = Field(description="simulated (the 3D arm in the browser) or real")
    tasks: list[str]
    rollout_tasks: list[str]
    bag_folder: str | None = Field(description="where a real arm's bags are watched for, if anywhere")
    placeholders: list[str] = Field(description="the study file's texts still holding the template's placeholder "
                                                "(information: what the consent screen shows)")


class NewLink(BaseModel):
    participant: int
    token: str = Field(description="the fresh private token; the old one no longer works")


# recruitment

class JoinInfo(BaseModel):
    title: str
    platform: str
    id_parameter: str
    open: bool


class Joined(BaseModel):
    participant: int
    token: str
    resumed: bool = Field(description="the same external ID with its token: the same participant again")
    external_id: str


class Dropout(BaseModel):
    participant: int
    idle_minutes: float


class Recruitment(BaseModel):
    """Joining's state and the drop-outs; with a [recruitment] section, the entry link too."""
    configured: bool
    open: bool
    dropout_after_minutes: float
    dropouts: list[Dropout]
    platform: str | None = None
    parameters: list[str] | None = None
    placeholders: list[str] | None = None
    link: str | None = Field(None, description="the entry link's path and query, to paste into the platform")


class JoiningState(BaseModel):
    open: bool
