"""The participant's API (``X-Token``): their session's screens and answers, and their takes on the 3D arm.

A demonstration on the 3D arm is the take the server holds (``{"take": ID}``); one
browser tab drives the arm at a time (``X-Tab``), and a request from another tab is a
409 that says so. In a Visual condition the 3D view shows the current screen's
explanation (its ``"visual"``) from the moment the page opens the arm (the trace is
recorded as shown with the screen), and "Show me" plays its counterfactual pair,
recorded as shown too (:meth:`asqrl.study.session.Study.shown`).
"""

from __future__ import annotations

import secrets

from fastapi import APIRouter, Depends, HTTPException, Request

from ...errors import AsqError
from ..session import Conflict
from .guards import arm_view_of, browser_tab, participant
from .models import ArmState, OpenedArm, Played, Problem, Record, Screen, Submission, Take, TargetChoice

router = APIRouter(responses={
    401: {"model": Problem, "description": "no participant has this token (X-Token)"},
    409: {"model": Problem, "description": "not now: another step is current, or another tab drives the arm"},
    503: {"model": Problem, "description": "the study is being prepared (Retry-After)"}})
NO_ARM = {404: {"model": Problem, "description": "this study has no arm in the browser"}}


@router.get("/api/session", response_model=Screen)
def get_session(request: Request, who=Depends(participant)) -> dict:
    """The participant's current screen."""
    number, order = who
    return given(request, number, request.app.state.study.view(number, order))


def given(request: Request, number: int, out: dict) -> dict:
    """The screen ``out`` the participant is given (by a GET, or as the reply to an answer), logged once when
    it is new to them: the time spent on each screen is the gap to the next one, and a screen's log also records
    the explanations it shows (:meth:`asqrl.study.session.Study.log`)."""
    shown, screen = request.app.state.shown, out.get("key") or out["kind"]
    if shown.get(number) != screen:
        shown[number] = screen
        request.app.state.study.log(number, "screen", screen)
    return out


@router.post("/api/session", response_model=Screen, responses={
    403: {"model": Problem, "description": "a demonstration in a real-arm study (the experimenter records it)"},
    **NO_ARM})
def post_session(request: Request, submission: Submission, who=Depends(participant),
                 tab: str | None = Depends(browser_tab)) -> dict:
    """Answer the current step; the reply, the next screen, comes only after the answer is committed."""
    number, order = who
    study = request.app.state.study
    current, _, _ = study.current(number, order)
    alias = study.protocol.alias(current) if current is not None else None
    if current is None or alias != submission.step or current.kind != "demonstration":
        return given(request, number, study.submit(number, order, submission.step, submission.answer))
    if study.protocol.arm == "real":
        raise HTTPException(status_code=403, detail="in this study your experimenter records your "
                                                    "demonstration on the robot; this page moves on by itself")
    answer = submission.answer
    if set(answer) != {"take"} or not isinstance(answer["take"], str):
        raise HTTPException(status_code=422, detail="demonstration: submit {\"take\": ID}, the id of the take "
                                                    "recorded on the 3D arm")
    driving(request, number, tab)
    arm_view = arm_view_of(request)
    take = arm_view.take(number)
    if take is None or not secrets.compare_digest(take["id"].encode(), answer["take"].encode()):
        if study.store.answer(number, current.key) is not None:  # already recorded: a retry
            return given(request, number, study.submit(number, order, alias, answer, source="browser"))
        raise Conflict("that take is no longer held (it was redone or replaced): record the demonstration "
                       "again")
    out = study.submit(number, order, alias, {"t": take["t"], "q": take["q"], "take": take["id"]},
                       source="browser")
    arm_view.submitted(number)  # the take is a demonstration now: the arm goes back to the start
    return given(request, number, out)


def arm_state(request: Request, number: int, order: tuple[str, ...], known: tuple[dict, dict | None] | None = None
              ) -> dict:
    """The take's state, with its checks against the study file's rules when one is held (``known``: the view's
    state and the take it holds, already asked for)."""
    study, arm_view = request.app.state.study, arm_view_of(request)
    state, held = known if known is not None else (arm_view.state(number), arm_view.take(number))
    step, _, _ = study.current(number, order)
    if state["take"] is not None and held is not None and step is not None and step.kind == "demonstration":
        checked = study.check(number, step, held["t"], held["q"])
        state["take"]["check"] = checked.as_dict()
        state["take"]["feedback"] = study.feedback(number, step, checked)
    return state


def driving(request: Request, number: int, tab: str | None) -> None:
    """A 409 unless ``tab`` is the tab that drives the participant's arm."""
    if not arm_view_of(request).drives(number, tab):
        raise Conflict("this study is open in another tab or window, which drives the arm now: go on there, "
                       "or use this one instead")


@router.post("/api/arm", responses=NO_ARM, response_model=OpenedArm, response_model_exclude_unset=True)
def open_arm(request: Request, who=Depends(participant), tab: str | None = Depends(browser_tab)) -> dict:
    """The participant's 3D view for this browser tab (``X-Tab``, the page's id for itself), which drives the
    arm from now on: where to load it (under the proxy's prefix, if any), and the take's state."""
    number, order = who
    screen = request.app.state.study.view(number, order)
    # the screen's explanation in the view (a Visual condition's; the trace is recorded with the screen), no cup's
    # handles at the robot's request (nothing to drag there), the rollout's path left drawn on its request only,
    # and the chosen target in gold
    key, state, held = arm_view_of(request).open_screen(
        number, tab, screen.get("visual"), screen["kind"] != "request",
        screen.get("target") if screen["kind"] == "demonstration" else None, screen["kind"] == "request")
    return {"view": f"{request.scope.get('root_path', '')}/arm/{key}/",
            **arm_state(request, number, order, (state, held))}


@router.post("/api/arm/record", responses=NO_ARM, response_model=ArmState, response_model_exclude_unset=True)
def record(request: Request, body: Record, who=Depends(participant), tab: str | None = Depends(browser_tab)) -> dict:
    """Start (from the start pose), stop or redo the take; a stopped take comes back with its checks."""
    number, order = who
    driving(request, number, tab)
    arm_view_of(request).record(number, body.action, discard=body.discard)
    state = arm_state(request, number, order)
    detail, check = "", {}
    if body.action == "stop" and state["take"] is not None:
        check = state["take"].get("check") or {}
        detail = f"{state['take']['duration_s']:.1f} s" + (
            f", refused: {check['problem']}" if check.get("problem") else ", passes the checks" if check else "")
    study = request.app.state.study
    study.log(number, {"start": "record", "stop": "stop", "redo": "redo"}[body.action], detail)
    if check.get("problem"):  # refused at Stop: an event of its own (the page never submits such a take)
        study.log(number, "refused", check["problem"])
    return state


@router.post("/api/arm/target", responses=NO_ARM, response_model=Screen)
def change_target(request: Request, body: TargetChoice, who=Depends(participant),
                  tab: str | None = Depends(browser_tab)) -> dict:
    """Choose another target for this task's demonstrations (the take held is thrown away); the new screen."""
    number, order = who
    driving(request, number, tab)
    out = request.app.state.study.change_target(number, order, body.target)
    arm_view_of(request).record(number, "redo")
    arm_view_of(request).choose(number, out.get("target"))
    return out


@router.post("/api/arm/preview", responses=NO_ARM, response_model=ArmState, response_model_exclude_unset=True)
def preview_target(request: Request, body: TargetChoice, who=Depends(participant),
                   tab: str | None = Depends(browser_tab)) -> dict:
    """On the screen that chooses the target, show the one clicked in the 3D view (gold, ringed) before it is
    the answer: nothing is stored (Continue answers the step)."""
    number, order = who
    driving(request, number, tab)
    study = request.app.state.study
    step, _, _ = study.current(number, order)
    if step is None or step.kind != "target":
        raise Conflict("a target is shown as it is clicked only on the screen that chooses it")
    if body.target not in study.protocol.targets:
        raise AsqError(f"target: {body.target[:20]!r} is not one of {', '.join(study.protocol.targets)}")
    arm_view = arm_view_of(request)
    arm_view.choose(number, body.target)
    return arm_view.state(number)


@router.get("/api/arm/take", response_model=Take,
            responses={404: {"model": Problem, "description": "no take held, or no arm in the browser"}})
def take(request: Request, who=Depends(participant)) -> dict:
    """The take held for the participant, its samples included."""
    recorded = arm_view_of(request).take(who[0])
    if recorded is None:
        raise HTTPException(status_code=404, detail="no take recorded (press Record, move the cup, press Stop)")
    return recorded


@router.post("/api/arm/play", responses=NO_ARM, response_model=ArmState, response_model_exclude_unset=True)
def play(request: Request, who=Depends(participant)) -> dict:
    """Play the robot's rollout for the participant's current step (a Rollout request)."""
    number, order = who
    arm_view = arm_view_of(request)
    screen = request.app.state.study.view(number, order)
    trajectory = screen.get("trajectory")
    if screen.get("kind") != "request" or not trajectory:
        raise Conflict("the robot shows a trajectory only at a Rollout request")
    if arm_view.state(number)["playing"]:
        raise Conflict("the robot is showing it already")
    arm_view.play(number, trajectory["t"], trajectory["q"])
    # "Show me", "Show it again": each an event (a repeat within a minute adds to its count, as every event's)
    request.app.state.study.log(number, "rollout played", f"target {trajectory['target']}, {trajectory['t'][-1]:.1f} s")
    return arm_view.state(number)


@router.post("/api/arm/counterfactual", responses=NO_ARM, response_model=ArmState, response_model_exclude_unset=True)
def counterfactual(request: Request, body: Played, who=Depends(participant)) -> dict:
    """Play the current screen's counterfactual pair on the participant's arm ("Show me" in a Visual
    condition: the best way if the feature mattered, then if it did not), and record that it was shown."""
    number, order = who
    arm_view, study = arm_view_of(request), request.app.state.study
    screen = study.view(number, order)
    if screen.get("key") != body.step:
        raise Conflict(f"step {body.step[:60]!r} is not the current one ({screen.get('key') or screen['kind']})")
    visual = screen.get("visual")
    if not visual or not visual.get("pair"):
        raise Conflict("the robot shows what it would do either way only with a Visual condition's explanation")
    if arm_view.state(number)["playing"]:
        raise Conflict("the robot is showing it already")
    arm_view.explain(number, visual)
    try:
        arm_view.show_pair(number)
    except AsqError as exc:  # a take being recorded, or another play begun meanwhile: not now
        raise Conflict(str(exc)) from None
    study.shown(number, "counterfactual", (visual["pair"].get("sentence") or visual.get("feature") or "")[:500])
    return arm_view.state(number)


@router.post("/api/arm/view", responses=NO_ARM, response_model=ArmState, response_model_exclude_unset=True)
def reset_view(request: Request, who=Depends(participant)) -> dict:
    """Every tab of the participant's 3D view back to the study's default camera (the page's Reset view)."""
    arm_view = arm_view_of(request)
    arm_view.reset_camera(who[0])
    request.app.state.study.log(who[0], "camera reset")
    return arm_view.state(who[0])
