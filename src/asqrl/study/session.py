"""A running study: the protocol over the store, step by step, for every participant (no HTTP here).

:class:`Study` answers two questions for the web layer: what does this participant
see now (:meth:`Study.view`), and does this answer fit, and if so record it
(:meth:`Study.submit`). A participant's place is the first step of their session
that has no recorded answer, so a session resumes anywhere (a reload, another
browser, a restarted server). Demonstrations arrive as timed joint positions; they
are checked and turned into features by the same code as ``asq demos import``.

A participant's condition order is assigned when they consent (the k-th to consent
gets ``protocol.order_for(k)``), so those who decline or never consent leave the
orders balanced; until then their order is ``()`` and their screen is the consent.
Declining (``{"agree": false}``) ends the session: their screen is ``declined``.
A participant who joined by link (an external ID) is given the study file's
completion code and address on the ``done`` screen, its no-consent code on the
``declined`` one (``"ending"``).

The steps depend on the answers: under an ask-first condition a ``{"matters": false}``
to a task's question ends that task (:func:`asqrl.study.protocol.session_steps`), so a
participant's steps are computed from their stored answers each time, and a resumed
session has the same steps. The robot's words are the request's ``text`` and stay in
view (``said``) on its question and its demonstrations; a visual condition's task
screens carry the explanation's 3D data
(``visual``), an ask step its question (``question``); neither reaches a condition
that must not name the feature. Every explanation shown is an event
(:meth:`Study.shown`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from ..errors import AsqError
from ..recordings import Recording, read_recording, resample
from .protocol import TLX_ANCHORS, TLX_SCALES, Protocol, Step, check_answer, is_address, session_steps
from .store import Store
from .takes import TakeCheck, check_take, landmarks

MAX_SAMPLES = 200_000  # one demonstration: well over a minute at 1 kHz
#: how a demonstration arrived, set by the server from the path it came by (never by the client): ``browser`` a
#: person's take on the browser's 3D arm, ``bag`` a real arm's recording, ``simulated`` a simulated participant's
#: (admin token)
SOURCES = ("browser", "bag", "simulated")
#: what earlier versions recorded under another name (read back as the name of today)
RENAMED_SOURCES = {"sim": "browser"}
MIN_ROLLOUT_S = 6.0  # the robot's rollout lasts at least this long when shown (within half its velocity limits)
#: what :meth:`Study.shown` records: the robot's sentence naming the feature, the 3D view's trace coloured by it, the
#: "Show me" counterfactual pair played (each an ``explanation WHAT`` event; ``asq study export``'s explanations.csv)
SHOWN = ("text", "trace", "counterfactual")
EXPLANATION_EVENT = "explanation "  # + what
#: the screens of a task that show the explanation (its words beside them, its 3D data in a visual condition)
TASK_SCREENS = ("request", "target", "demonstration")
EXPLAINED_TASK = "move the mug to the edge of the table"  # the task as the explanation's sentences word it
SAID_SCREENS = ("request", "demonstration")  # those that show the robot's words (the request, then beside the arm)
INFORMATION_SHEET = "information-sheet"  # where the page finds a study file's information sheet that is a file


class Conflict(Exception):
    """The submission is for a step that is not the participant's current one."""


class Study:
    """The protocol, the store and the environment's arm, together."""

    def __init__(self, protocol: Protocol, store: Store, arm, env=None) -> None:
        self.protocol, self.store, self.arm, self.env = protocol, store, arm, env
        self.features = tuple(arm.names)
        self.descriptions = {f.name: f.description for f in arm.features}
        self._rollouts: dict[str, dict] = {}
        self._served: dict[str, object] = {}  # task → baseline.Served
        self._pool = None  # the environment's pool, built on first need
        self._recorded = False  # the served rewards are in the store
        self._rollout_lock = threading.Lock()  # the rollouts are learned once, outside the store's lock
        self._locks: dict[int, threading.Lock] = {}
        self._sessions: dict[tuple[tuple[str, ...], frozenset], list[Step]] = {}
        self._visuals: dict[str, dict | None] = {}  # task → the 3D view's explanation (visual conditions)
        self._locks_lock = threading.Lock()

    @property
    def rollout_tasks(self) -> list[str]:
        """The tasks whose request shows the robot's rollout (none without an environment or a Rollout condition)."""
        if self.env is None or not any(c.rollout for c in self.protocol.conditions):
            return []
        return [t.name for t in self.protocol.tasks]

    def prepare(self, say: Callable[[str], None] | None = None) -> None:
        """Learn every task's served reward and rollout (and build the pool they need) now, so no request ever
        waits for them, and record the served rewards in the store (``asq study export`` writes them for the
        analysis); ``say`` is told each stage as it begins (``asq study serve`` prints them: a cold first start
        takes a minute or more)."""
        if self.env is None:
            return
        say = say or (lambda stage: None)
        say("the trajectory pool (built on a first start, read from the cache after)")
        self._pool_built()
        for i, task in enumerate(self.protocol.tasks, start=1):
            say(f"the robot's current reward for task {i} of {len(self.protocol.tasks)} ({task.name})")
            self.served(task.name)
        if self.rollout_tasks:
            say("the robot's rollouts")
        for name in self.rollout_tasks:
            self.rollout(name)
        if self.visual_tasks:
            say("the 3D explanations")
        for name in self.visual_tasks:
            self.visual(name)
        self._record_served()

    @property
    def ready(self) -> bool:
        """Is every served reward learned and recorded, and every rollout a participant may be shown?"""
        if self.env is None:
            return True
        return self._recorded and all(name in self._rollouts for name in self.rollout_tasks) \
            and all(name in self._visuals for name in self.visual_tasks)

    @property
    def visual_tasks(self) -> list[str]:
        """The tasks whose screens carry the 3D explanation (none without an environment or a visual condition)."""
        if self.env is None or not any(c.visual for c in self.protocol.conditions):
            return []
        return [t.name for t in self.protocol.tasks]

    def visual(self, task_name: str) -> dict | None:
        """What a visual condition's 3D view shows for a task (:func:`explanation_payload`: the current trajectory's
        trace coloured by the task's feature, the region where it matters, the counterfactual pair), from the
        task's served reward; None without an environment or where the explanation has none. Computed once per
        task (:meth:`prepare` does it before anyone is served)."""
        if self.env is None:
            return None
        if task_name not in self._visuals:
            served = self.served(task_name)
            with self._rollout_lock:
                if task_name not in self._visuals:
                    task = self.protocol.task(task_name)
                    self._visuals[task_name] = explanation_payload(self.env, self._pool, served.theta,
                                                                   task.underspecified)
        return self._visuals[task_name]

    def served(self, task_name: str):
        """The robot's current reward for a task (:func:`asqrl.study.baseline.served_reward`), learned once and
        kept while the server runs."""
        from .baseline import served_reward

        self._pool_built()
        with self._rollout_lock:
            if task_name not in self._served:
                self._served[task_name] = served_reward(self.protocol, self.env, self._pool,
                                                        self.protocol.task(task_name))
            return self._served[task_name]

    def _pool_built(self) -> None:
        """The environment's pool, built (or read from the cache) on first need."""
        with self._rollout_lock:
            if self._pool is None:
                self._pool = self.env.make_pool()

    def _record_served(self) -> None:
        """Write the served rewards into the store's ``served`` record (replacing one from an earlier run only
        if it differs, so the record always says what this server holds, and saying so: participants before
        this run were shown another reward)."""
        import json
        import logging

        from .baseline import record

        text = json.dumps(record(self.protocol, self.env, self._pool,
                                 [self._served[t.name] for t in self.protocol.tasks]))
        earlier = self.store.meta("served")
        if earlier != text:
            if earlier:
                logging.getLogger("asqrl.study").warning(
                    "the robot's rewards differ from those this study's database recorded when it was served before "
                    "(another pool or study file?): participants until now were shown the earlier ones, and the "
                    "export will hold these")
            self.store.set_meta("served", text)
        self._recorded = True

    def rollout(self, task_name: str) -> dict | None:
        """What the robot shows under Rollout for a task: its current best trajectory, timed.

        The current reward is the task's served reward (:meth:`served`: plain MaxEnt IRL,
        every feature weighted alike, on the initial demonstrations of a simulated person
        who neglects the task's feature, drawn with the study file's seed), and the
        trajectory is the pool's best under it. Computed once per task and kept while the
        server runs (:meth:`prepare` does it before anyone is served).
        """
        if self.env is None:
            return None
        if task_name in self._rollouts:
            return self._rollouts[task_name]
        served = self.served(task_name)
        with self._rollout_lock:
            if task_name not in self._rollouts:
                self._rollouts[task_name] = self._show(served)
        return self._rollouts[task_name]

    def _show(self, served) -> dict:
        from ..rollout import time_scale

        pool = self._pool
        best = int(np.argmax(pool.phi_all @ served.theta))
        q = pool.info["q"][best]
        t = time_scale(q, self.arm.chain.velocity)
        if t[-1] < MIN_ROLLOUT_S:  # slower than the arm can go, so that a participant sees what it does
            t = t * (MIN_ROLLOUT_S / t[-1])
        # not the reward's weights: the task's feature is the one the served reward neglects, and this goes to
        # the page of a condition that must not name it
        return {"target": str(pool.info["target"][best]), "t": t.tolist(), "q": q.tolist(),
                "joint_names": list(self.arm.chain.joint_names)}

    def _steps(self, order: tuple[str, ...], declined: frozenset = frozenset()) -> list[Step]:
        """The session's steps, ``declined`` the (condition, task) pairs answered "no" (:meth:`declined`); before
        consent (no order yet) those of any order: the first, consent, is the same for all, and so is their
        number."""
        order = tuple(order or self.protocol.condition_names)
        if (order, declined) not in self._sessions:  # a few orders (6 for three conditions), each built once
            self._sessions[order, declined] = session_steps(self.protocol, order, declined)
        return self._sessions[order, declined]

    def declined(self, participant: int) -> frozenset:
        """The (condition, task) pairs whose ask-first question the participant answered "no" (from the store,
        so a resumed session has the same steps)."""
        if not any(c.ask for c in self.protocol.conditions):
            return frozenset()
        return frozenset((a["condition"], a["task"]) for a in self.store.answers_of_kind(participant, "ask")
                         if a["answer"].get("matters") is False)

    def steps(self, participant: int, order: tuple[str, ...]) -> list[Step]:
        """The participant's steps as their answers so far make them."""
        return self._steps(order, self.declined(participant) if order else frozenset())

    def task_label(self, task_name: str) -> str:
        """What the page calls a task: "Practice", or "Task 1", "Task 2"… in the study file's order, never its
        name (a task is named for its underspecified feature, which Unguided and Rollout must not give away)."""
        if not task_name:
            return ""
        tasks = self.protocol.tasks
        task = next(t for t in tasks if t.name == task_name)
        if task.practice:
            return "Practice"
        return f"Task {[t.name for t in tasks if not t.practice].index(task_name) + 1}"

    def current(self, participant: int, order: tuple[str, ...]) -> tuple[Step | None, int, int]:
        """The participant's current step (None when done), its index and the number of steps."""
        steps = self.steps(participant, order)
        if not order:  # no order: not consented yet (or declined), so nothing is answered
            return steps[0], 0, len(steps)
        done = self.store.answered_steps(participant)
        for i, step in enumerate(steps):
            if step.key not in done:
                return step, i, len(steps)
        return None, len(steps), len(steps)

    def view(self, participant: int, order: tuple[str, ...]) -> dict:
        """What the participant's screen shows now, as plain data."""
        step, index, total = self.current(participant, order)
        out: dict = {"participant": participant, "step": index, "steps": total, "order": list(order),
                     "title": self.protocol.title}
        person = self.store.person(participant) or {}
        recruitment = self.protocol.recruitment if person.get("external_id") else None
        if person.get("consent") == "declined":
            out.update(kind="declined", text="You did not agree to take part, so the study ends here. Thank you "
                                             "for your time.")
            return {**out, "ending": recruitment.ending(False)} if recruitment else out
        if step is None:
            out.update(kind="done", text="Thank you: you have finished the study.")
            return {**out, "ending": recruitment.ending(True)} if recruitment else out
        # the step's alias, never its key, and no task name: a task is named for its feature
        out.update(kind=step.kind, key=self.protocol.alias(step), position=step.position, condition=step.condition,
                   task_label=self.task_label(step.task), demo=step.demo)
        p = self.protocol
        if step.kind == "consent":  # the information first, then what the participant agrees to
            out.update(text=p.consent, information=p.information)
            if p.information_sheet:  # an address, or the file the server hands out
                out["information_sheet"] = p.information_sheet if is_address(p.information_sheet) \
                    else INFORMATION_SHEET
        elif step.kind == "introduction":
            out.update(text=p.condition(step.condition).introduction, objectives=list(p.objectives),
                       instructions=p.instructions)
        elif step.kind == "ask":  # the robot's question is its words on this screen
            out.update(question=self._question(step), said=self._question(step))
        elif step.kind == "request":
            condition = p.condition(step.condition)
            task = next(t for t in p.tasks if t.name == step.task)
            out.update(text=self._request_text(step), rollout=condition.rollout,
                       before_rollout=condition.before_rollout)
            if condition.rollout:
                out["trajectory"] = self.rollout(task.name)
        elif step.kind == "target":
            out["targets"] = list(p.targets)
        elif step.kind == "demonstration":  # the target chosen for this task, so that a resumed client knows it
            out["target"] = self.chosen_target(participant, step)
            out["targets"] = list(p.targets)
            out["arm"] = p.arm
            out["demonstrations"] = p.demonstrations_per_task
            out["practice"] = next(t for t in p.tasks if t.name == step.task).practice
            out["tolerance_m"] = p.takes.target_tolerance
            # the robot's words stay beside the arm while the participant demonstrates
            out["said"] = self._request_text(step)
        if step.kind in TASK_SCREENS and p.condition(step.condition).visual:
            out["visual"] = self.visual(step.task)
        if step.kind == "emphasis":
            out["features"] = [{"name": f, "description": self.descriptions[f]} for f in self.features]
        elif step.kind == "tlx":
            out["scales"] = [{"name": s, "title": TLX_ANCHORS[s][0], "question": TLX_ANCHORS[s][1],
                              "low": TLX_ANCHORS[s][2], "high": TLX_ANCHORS[s][3]} for s in TLX_SCALES]
        elif step.kind == "preference":
            out["conditions"] = list(p.condition_names)
        return out

    def _request_text(self, step: Step) -> str:
        """What the robot says for this condition and task (Explanation names the task's feature; the others
        do not)."""
        task = next(t for t in self.protocol.tasks if t.name == step.task)
        words = self.descriptions.get(task.underspecified, task.underspecified)
        return self.protocol.condition(step.condition).request(words)

    def _question(self, step: Step) -> str:
        """The ask-first question for this step's task ({feature} filled in with its description)."""
        task = self.protocol.task(step.task)
        return self.protocol.condition(step.condition).question(self.descriptions.get(task.underspecified,
                                                                                      task.underspecified))

    def chosen_target(self, participant: int, step: Step) -> str:
        """The target the participant chose for this step's task ("" before choosing)."""
        chosen = self.store.answer(participant, Step("target", step.position, step.condition, step.task).key)
        return (chosen or {}).get("target", "")

    def upright_limit(self, task_name: str) -> float | None:
        """How far (degrees) the cup may tilt before a full mug spills, where the task's feature is the cup's
        orientation (an ``alignment`` feature: the paper's practice, "coffee"): the scene's upright tolerance, else
        the explanation's tilt cone; None for a task whose feature is another."""
        from ..envs.arm.explain import TILT_DEGREES

        scene = self.arm.scene
        feature = self.protocol.task(task_name).underspecified
        if not any(f["name"] == feature and f["kind"] == "alignment" for f in scene.features):
            return None
        return float(scene.upright_tolerance) if 0 < scene.upright_tolerance < 180 else TILT_DEGREES

    def feedback(self, participant: int, step: Step, checked: TakeCheck) -> str:
        """What the page says of a take at ``step``: why it is refused, or that it reached its target, and at a
        practice task whose feature is the cup's tilt (:meth:`upright_limit`) whether the cup stayed upright:
        the practice's feature can be got wrong (a ring tilts the cup) and the participant is told so."""
        if not checked.ok:
            return checked.problem or ""
        target = self.chosen_target(participant, step)
        limit = self.upright_limit(step.task) if self.protocol.task(step.task).practice else None
        if limit is None:
            return f"The cup reached target {target}."
        tilt = round(checked.tilt_deg)
        if checked.tilt_deg <= limit:
            return f"The cup reached target {target} and stayed upright (it tilted at most {tilt}°)."
        return (f"The cup reached target {target}, but it tilted up to {tilt}°: a full mug spills beyond "
                f"{limit:g}°. Keep the cup upright (a ring tilts it).")

    def check(self, participant: int, step: Step, t, q) -> TakeCheck:
        """A take (t seconds, q joint positions) against the study file's rules, for this step's target."""
        cup_up = self.arm.tool_frames(np.asarray(q, dtype=float))
        up = cup_up[3][..., :, "xyz".index(self.arm.scene.upright)]
        targets = {name: np.asarray(xyz) for name, xyz in self.arm.scene.endpoints.targets.items()}
        return check_take(np.asarray(t, dtype=float), cup_up[2], up, self.chosen_target(participant, step), targets,
                          self.protocol.takes, landmarks(self.arm.scene))

    def log(self, participant: int, event: str, detail: str = "") -> None:
        """Keep an event on the participant's current screen (see :meth:`asqrl.study.store.Store.log`); a
        ``screen`` event (the screen shown) also records the explanations that screen shows (:meth:`shown`): the
        robot's words where they name the task's feature (``text``), the 3D trace (``trace``)."""
        person = self.store.person(participant)
        if person is None:
            return
        step, _, _ = self.current(participant, tuple(person["conditions"]))
        screen = event == "screen"  # once per step (the web layer logs a screen when it is new): never coalesced
        if screen and step is not None:  # the data names the step by its key (the page, by its alias)
            detail = step.key
        self.store.log(participant, step, event, detail, coalesce=not screen)
        if screen and step is not None and step.kind in TASK_SCREENS:
            condition = self.protocol.condition(step.condition)
            if condition.says_feature and step.kind in SAID_SCREENS:
                self.store.log(participant, step, EXPLANATION_EVENT + "text", self._request_text(step), coalesce=False)
            if condition.visual and self.visual(step.task) is not None:
                self.store.log(participant, step, EXPLANATION_EVENT + "trace", self.visual(step.task)["feature"],
                               coalesce=False)

    def shown(self, participant: int, what: str, detail: str = "") -> None:
        """Record that an explanation was shown to the participant on their current screen: ``what`` one of
        :data:`SHOWN` (the page reports ``counterfactual`` when "Show me" played the pair; the server records
        ``text`` and ``trace`` with each screen), ``detail`` what of it (at most 500 characters kept).
        ``asq study export`` writes them to explanations.csv."""
        if what not in SHOWN:
            raise AsqError(f"shown: what must be one of {', '.join(SHOWN)}, not {str(what)[:40]!r}")
        if not isinstance(detail, str):
            raise AsqError("shown: detail must be a text")
        person = self.store.person(participant)
        if person is None:
            raise AsqError(f"no participant {participant}")
        step, _, _ = self.current(participant, tuple(person["conditions"]))
        condition = self.protocol.condition(step.condition) if step is not None and step.condition else None
        shows = condition is not None and step.task != "" and (
            condition.names_feature if what == "text" else condition.visual and step.kind in TASK_SCREENS)
        if not shows:  # nothing names the feature where the condition must not
            raise Conflict(f"no {what} is shown on this screen ({self._name(step)})")
        self.store.log(participant, step, EXPLANATION_EVENT + what, detail)

    def change_target(self, participant: int, order: tuple[str, ...], target: str) -> dict:
        """At a demonstration, choose another target for the rest of this task's demonstrations (one that
        could not be reached); returns the new view."""
        with self._lock(participant):
            step, _, _ = self.current(participant, order)
            if step is None or step.kind != "demonstration":
                raise Conflict("the target can be changed only while demonstrating")
            if target not in self.protocol.targets:
                raise AsqError(f"target: {str(target)[:20]!r} is not one of {', '.join(self.protocol.targets)}")
            self.store.change_target(participant, Step("target", step.position, step.condition, step.task), target)
        return self.view(participant, order)

    def _demonstration(self, participant: int, step: Step, answer: dict, source: str | None) -> dict:
        """A demonstration's stored record: the samples checked against the arm, resampled and featurised."""
        if source not in SOURCES:
            raise AsqError("demonstration: submit the take the server holds (a browser's demonstration), or "
                           "the experimenter's recording")
        unknown = sorted(str(k)[:40] for k in answer if k not in ("t", "q", "take"))
        if unknown:
            raise AsqError(f"demonstration: unexpected field {unknown[0]!r} (a demonstration is t and q)")
        t, q = answer.get("t"), answer.get("q")
        if not isinstance(t, list) or not isinstance(q, list) or len(t) != len(q) or len(t) > MAX_SAMPLES:
            raise AsqError(f"demonstration: t and q must be lists of the same length (at most {MAX_SAMPLES} samples)")
        try:  # as numpy reads them: numbers give an int or float array; a text, a bool or a ragged row do not
            t_arr, q_arr = np.asarray(t), np.asarray(q)
        except ValueError:
            raise AsqError("demonstration: every q sample must hold one position per joint") from None
        if t_arr.dtype.kind not in "if" or q_arr.dtype.kind not in "if":
            raise AsqError("demonstration: t and q must hold numbers (t a list of seconds, q a list of joint "
                           "position lists)")
        t_arr, q_arr = t_arr.astype(float), q_arr.astype(float)
        chain = self.arm.chain
        if q_arr.ndim != 2 or q_arr.shape[1] != chain.dof:
            raise AsqError(f"demonstration: q must be samples × {chain.dof} joint positions")
        if not (np.isfinite(t_arr).all() and np.isfinite(q_arr).all()):
            raise AsqError("demonstration: t and q must be finite numbers")
        recording = Recording(t_arr, q_arr, chain.joint_names, "demonstration")
        outside = ~chain.within_limits(q_arr, tolerance=1e-6)
        if np.any(outside):
            raise AsqError(f"demonstration: sample {int(np.argmax(outside))} is outside the joint limits")
        from ..envs.arm.pool import N_WAYPOINTS

        if source != "bag":  # a take on the 3D arm or a simulated one; a real arm's bag keeps its import checks
            checked = self.check(participant, step, t_arr, q_arr)
            if not checked.ok:
                self.store.log(participant, step, "refused", checked.problem)
                raise AsqError(checked.problem)
        path = resample(recording, N_WAYPOINTS)
        features, _ = self.arm.trajectory_features(path[None])
        target = self.chosen_target(participant, step)
        out = {"t": t_arr.tolist(), "q": q_arr.tolist(), "source": source, "target": target,
               "waypoints": path.tolist(), "duration_s": float(t_arr[-1] - t_arr[0]),
               "features": dict(zip(self.arm.names, features[0].tolist()))}
        if isinstance(answer.get("take"), str):
            out["take"] = answer["take"]
        return out

    def import_recording(self, participant: int, order: tuple[str, ...], path, joint_map=None) -> dict:
        """A real arm's recording (a ROS 2 bag, or any file ``asq demos import`` reads) as the participant's
        current demonstration, through the same reading and checks as ``asq demos import``."""
        from ..envs.arm.demos import check_limits

        step, _, _ = self.current(participant, order)
        if step is None or step.kind != "demonstration":
            raise Conflict(f"participant {participant} is not at a demonstration ({self._name(step)})")
        recording = read_recording(path, self.arm.chain.joint_names, self.protocol.bag_topic, joint_map)
        recording, _ = check_limits(self.arm, recording)  # a few mrad past a limit is clipped, as on import
        t = (recording.t - recording.t[0]).tolist()
        return self.submit(participant, order, self.protocol.alias(step), {"t": t, "q": recording.q.tolist()},
                           source="bag")

    @staticmethod
    def _same(step: Step, stored: dict, answer: dict) -> bool:
        """Is ``answer`` the one already recorded (a retried submission)?"""
        if step.kind != "demonstration":
            return stored == answer
        if answer.get("take") is not None:
            return stored.get("take") == answer["take"]
        return stored.get("t") == answer.get("t") and stored.get("q") == answer.get("q")

    def _name(self, step: Step | None) -> str:
        """A step as a message to the page names it: its alias (never its key, which names the task)."""
        return self.protocol.alias(step) if step is not None else "the study is finished"

    def _lock(self, participant: int) -> threading.Lock:
        with self._locks_lock:
            return self._locks.setdefault(participant, threading.Lock())

    def submit(self, participant: int, order: tuple[str, ...], key: str, answer: dict,
               source: str | None = None) -> dict:
        """Check and record the answer to step ``key`` (its alias, the screen's ``key``:
        :meth:`asqrl.study.protocol.Protocol.alias`); returns the next view.

        A demonstration's ``source`` says how it arrived (:data:`SOURCES`); its caller
        sets it, never the client. The same answer sent again (a retry after a lost
        reply) is acknowledged without a second record; an answer for any other step
        than the current one is a :class:`Conflict`. One participant's submissions
        go one at a time; nobody waits for anyone else's, and the store's lock is
        held only for database work.
        """
        with self._lock(participant):  # two tabs of one participant submit one after the other
            order = self._submit(participant, order, key, answer, source)
        return self.view(participant, order)

    def _submit(self, participant: int, order: tuple[str, ...], key: str, answer: dict,
                source: str | None) -> tuple[str, ...]:
        """Record the answer (see :meth:`submit`); returns the participant's order (consent assigns it)."""
        person = self.store.person(participant) or {}
        order = order or tuple(person.get("conditions", ()))  # consent in another tab may have assigned it since
        steps = {self.protocol.alias(s): s for s in self.steps(participant, order)}
        if key not in steps:
            raise AsqError(f"no step {key[:60]!r} in this session")
        if not isinstance(answer, dict):
            raise AsqError(f"{steps[key].kind}: the answer must be a JSON object")
        if person.get("consent") == "declined":
            if steps[key].kind == "consent" and answer.get("agree") is False:
                return order  # the refusal, sent again
            raise Conflict("consent was declined: this session has ended")
        recorded = self.store.answer(participant, steps[key].key)
        if recorded is not None:
            if self._same(steps[key], recorded, answer):
                return order
            raise Conflict(f"step {key!r} is already answered")
        step, _, _ = self.current(participant, order)
        if step is None or self.protocol.alias(step) != key:
            raise Conflict(f"step {key!r} is not the current one ({self._name(step)})")
        check_answer(self.protocol, step, answer, self.features)
        if step.kind == "consent":
            if answer["agree"] is False:
                self.store.decline(participant)
                return order
            assigned = self.store.consent(participant, step, dict(answer), self.protocol.order_for)
            if assigned is None:
                raise Conflict(f"step {key!r} is already answered")
            return tuple(assigned)
        stored = self._demonstration(participant, step, answer, source) if step.kind == "demonstration" \
            else dict(answer)
        if not self.store.record(participant, step, stored):
            raise Conflict(f"step {key!r} is already answered")
        if step.kind == "demonstration":
            self.store.log(participant, step, "submitted", f"{stored['source']}, {stored['duration_s']:.1f} s, "
                                                           f"target {stored['target']}")
        return order


def explanation_payload(env, pool, theta: np.ndarray, feature: str) -> dict | None:
    """The 3D view's data for one task (:func:`asqrl.explanation.visual_payload` of the explanation of ``feature``
    under the reward ``theta``), or None where there is none (an environment without an explainer)."""
    from ..explanation import explain, visual_payload

    if getattr(env, "explainer", None) is None:
        return None
    explanation = explain(env, pool, theta, (feature,), EXPLAINED_TASK, feature=feature)
    return visual_payload(env, pool, explanation)
