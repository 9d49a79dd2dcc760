"""The user study's protocol as data and as a state machine: which step comes next, what it must contain.

The protocol is a file (:func:`default_protocol` writes the paper's, appendix "User
Study Details", word for word): the conditions with their introductions and the
robot's prompts, the objectives read before each condition, the tasks (each with
its underspecified feature), the number of demonstrations per task, the targets
and the environment. A lab edits the file to run another study (a fourth
condition, another robot) without touching code.

A participant's session is the list of :class:`Step` of their condition order
(:func:`session_steps`): consent, demographics, then for each condition its
introduction (with the objectives), for each task the robot's request, the choice
of a target, the demonstrations and the question which features they emphasised,
NASA-TLX after the condition, and at the end the forced-choice preference. A
condition with ``ask`` (Ask-first) puts a yes/no question before each task's
request; a "no" ends the task there, so the steps depend on the answers. A
condition with ``visual = true`` shows the explanation in the 3D view.
``asq study init --conditions`` writes any of :data:`CONDITION_TEMPLATES`; the
orders are counterbalanced for any number of conditions (:func:`balanced_orders`).
:func:`check_answer` says whether an answer fits its step. A step's
:attr:`Step.key` names it in the store; the participant's page knows it only by
:meth:`Protocol.alias`, which names the task by its place in the file, never by its
name (a task is named for its feature). Nothing here knows of HTTP or SQL; the web
layer and the store sit on top.

An optional ``[recruitment]`` section (:class:`Recruitment`; ``asq study init
--recruitment prolific`` writes one) lets participants join online through an entry
link, and names the codes and addresses they are sent back to at the end.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import os
import re
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote, urlsplit

from ..errors import AsqError
from .takes import DEFAULTS as TAKE_DEFAULTS
from .takes import TakeRules

TLX_SCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
#: NASA-TLX subscales with their standard anchors (Hart & Staveland 1988), rated 0–100 in steps of 5
TLX_ANCHORS = {
    "mental": ("Mental demand", "How mentally demanding was the task?", "Very low", "Very high"),
    "physical": ("Physical demand", "How physically demanding was the task?", "Very low", "Very high"),
    "temporal": ("Temporal demand", "How hurried or rushed was the pace of the task?", "Very low", "Very high"),
    "performance": ("Performance", "How successful were you in accomplishing what you were asked to do?",
                    "Perfect", "Failure"),
    "effort": ("Effort", "How hard did you have to work to accomplish your level of performance?",
               "Very low", "Very high"),
    "frustration": ("Frustration", "How insecure, discouraged, irritated, stressed, and annoyed were you?",
                    "Very low", "Very high"),
}
EXPERIENCE_SCALE = (1, 7)
ARMS = ("simulated", "real")

# The paper's protocol (appendix "User Study Details"), word for word.
_PROTOCOL_HEAD = '''\
# The user study of the ASQ paper (appendix "User Study Details"), as asqrl runs it.
# Edit freely: add or remove conditions and tasks, change the words, the targets or the robot.

[study]
title = "Teaching a robot to carry a mug of coffee"
environment = "franka"
demonstrations_per_task = 3
targets = ["A", "B", "C", "D", "E", "F", "G", "H"]
objectives = [
  "keeping the mug upright",
  "staying close to the table",
  "staying away from electronics",
  "staying away from people",
]
instructions = "The robot is learning to carry a mug of coffee across the table, and it is bad at this task. \
You will teach it in three modes. Your job is to provide the most specific demonstration that you possibly can \
that explicitly focuses on just what the robot doesn't understand."
consent = "I have read the information about this study and agree to take part. I know that I can stop at any time."
# what participants read on the consent screen before they agree: replace it with your study's information (the
# experimenter's page warns while it starts with REPLACE-WITH-); information_sheet, optional, is an http(s) address
# or a file beside this study file (a PDF, say), linked from the consent screen
information = "REPLACE-WITH-the information about this study: what participants do and for how long, what is \
recorded and how it is kept, that taking part is voluntary, and whom to contact."
information_sheet = ""

'''
#: the conditions ``asq study init --conditions`` names, each a ``[[conditions]]`` table: the paper's three word for
#: word, and the two of issue 24 (Visual: the 3D view shows the explanation; Ask-first: a yes/no question first)
CONDITION_TEMPLATES = {
    'unguided': '''\
[[conditions]]
name = "Unguided"
introduction = "The robot will ask you to show it how to move the mug to the edge of the table. It won't say or \
show you anything. Choose any target, from the positions A through H, that allows you to best demonstrate the task."
prompt = "Show me how to move the mug to the edge of the table."

''',
    'rollout': '''\
[[conditions]]
name = "Rollout"
introduction = "The robot will show you how it thinks it should move, and then ask you to demonstrate. You should \
focus your demonstration on just what it seems the robot doesn't understand. Choose any target, from the positions \
A through H, that allows you to best demonstrate to the robot just what it doesn't understand."
before_rollout = "This is how I think I should do it"
rollout = true
prompt = "Show me how best to move to the edge of the table."

''',
    'explanation': '''\
[[conditions]]
name = "Explanation"
introduction = "The robot will provide an explanation that specifies the part of the task that it doesn't \
understand. You should focus your demonstration on just what the robot says that it doesn't understand. Choose any \
target, from the positions A through H, that allows you to best demonstrate to the robot what it doesn't understand."
prompt = "I am uncertain how to handle {feature}. Show me how best to move to the edge of the table, focusing on \
{feature}."

''',
    'visual': '''\
[[conditions]]
name = "Visual"
introduction = "The robot will show you in the 3D view how it thinks it should move, coloured by the part of the \
task that it doesn't understand, with the place where that part matters highlighted. Press \\"Show me\\" to see how it \
would move if that part mattered and how it would move if it did not. You should focus your demonstration on just \
what the robot shows that it doesn't understand. Choose any target, from the positions A through H, that allows you \
to best demonstrate to the robot what it doesn't understand."
prompt = "I am uncertain how to handle {feature}: my path is coloured by it. Show me how best to move to the edge of \
the table, focusing on {feature}."
visual = true

''',
    'askfirst': '''\
[[conditions]]
name = "Ask-first"
introduction = "Before each task, the robot will ask you whether a part of the task matters. If you answer no, the \
robot will leave that part out and the task ends. If you answer yes, the robot will ask you to demonstrate, and you \
should focus your demonstration on just what the robot says that it doesn't understand. Choose any target, from the \
positions A through H, that allows you to best demonstrate to the robot what it doesn't understand."
ask = "Does {feature} matter for this task?"
prompt = "I am uncertain how to handle {feature}. Show me how best to move to the edge of the table, focusing on \
{feature}."

''',
}
PAPER_CONDITIONS = ('unguided', 'rollout', 'explanation')
_PROTOCOL_TAIL = '''\
[[tasks]]
name = "familiarisation"
underspecified = "coffee"
practice = true

[[tasks]]
name = "human"
underspecified = "human"

[[tasks]]
name = "laptop"
underspecified = "laptop"

[demonstrations]
# "simulated": the participant drags the arm's cup in the browser's 3D view; "real": the lab's arm records a ROS 2
# bag, which the experimenter uploads on their page or drops into folder/participant-N/ (relative to this file)
arm = "simulated"
folder = "bags"
topic = "/joint_states"
# a take on the 3D arm becomes a demonstration only if the cup moved at least min_path metres, for at least
# min_seconds, and ended within target_tolerance metres of the chosen target (a real arm's bags are not checked)
min_path = 0.10
min_seconds = 1.0
target_tolerance = 0.04

[current_reward]
# each task's "current reward" (what Rollout shows) is learned from these initial demonstrations of a simulated
# person who neglects the task's feature
initial_demonstrations = 10
seed = 0
'''
PAPER_PROTOCOL = _PROTOCOL_HEAD + ''.join(CONDITION_TEMPLATES[c] for c in PAPER_CONDITIONS) + _PROTOCOL_TAIL

#: ``asq study init --recruitment NAME``: a ``[recruitment]`` section for an online platform, joining open and
#: placeholder codes to replace with the platform's
RECRUITMENT_TEMPLATES = {"prolific": '''
[recruitment]
# Participants join online through the entry link (the experimenter's page shows it, to paste into Prolific):
#   http://HOST:PORT/join?PROLIFIC_PID={{%PROLIFIC_PID%}}&STUDY_ID={{%STUDY_ID%}}&SESSION_ID={{%SESSION_ID%}}
# Each ID makes one participant, once; the browser that joined resumes, any other needs the private link from
# the experimenter's page. Replace the two placeholder codes with your study's codes on Prolific.
platform = "Prolific"
open = true  # joining at the first start; the experimenter's page closes and reopens it (kept in the database)
id_parameter = "PROLIFIC_PID"
study_parameter = "STUDY_ID"
session_parameter = "SESSION_ID"
completion_code = "REPLACE-WITH-COMPLETION-CODE"
completion_url = "https://app.prolific.com/submissions/complete?cc={code}"
no_consent_code = "REPLACE-WITH-NO-CONSENT-CODE"
no_consent_url = "https://app.prolific.com/submissions/complete?cc={code}"
redirect_after_seconds = 5
dropout_after_minutes = 30  # the experimenter's page marks a consented participant idle this long as dropped out
joins_per_minute_per_address = 10  # new participants a minute from one address (then a 429 with Retry-After)
joins_per_minute = 300  # new participants a minute from everyone together
id_format = "prolific"  # refuse an ID that is not Prolific's 24 hexadecimal digits ("" takes any)
'''}
PLACEHOLDER = "REPLACE-WITH-"  # the templates' codes start with this: the experimenter's page warns while they do
_PARAMETER = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,39}")
_CODE = re.compile(r"[A-Za-z0-9_-]{1,64}")


@dataclass(frozen=True)
class Recruitment:
    """How participants join online (``[recruitment]``): the entry link's query parameters, and where they go at
    the end. A URL's ``{code}`` is replaced by its code; the URLs come from the study file only."""

    platform: str = ""
    open: bool = True  # joining at the first start (afterwards the experimenter's switch, kept in the database)
    id_parameter: str = "PROLIFIC_PID"
    study_parameter: str = "STUDY_ID"  # "" when the link carries none
    session_parameter: str = "SESSION_ID"
    completion_code: str = ""
    completion_url: str = ""
    no_consent_code: str = ""
    no_consent_url: str = ""
    redirect_after_seconds: float = 5.0
    dropout_after_minutes: float = 30.0
    #: new participants a minute by link from one client address (a burst of this many, then one every
    #: 60/N s; a lab or campus behind one address gets its first N at once), and from everyone together (a
    #: platform's launch is tens within seconds); a join over either is a 429 with Retry-After
    joins_per_minute_per_address: int = 10
    joins_per_minute: int = 300
    id_format: str = ""  # "" any ID; "prolific": 24 hexadecimal digits (Prolific's IDs); else a regular expression

    def ending(self, finished: bool) -> dict:
        """What a joined participant is given at the end (``finished``) or on declining consent: the code, the
        address to go to with the code filled in ("" for none), and after how many seconds."""
        code = self.completion_code if finished else self.no_consent_code
        url = self.completion_url if finished else self.no_consent_url
        return {"code": code, "url": url.replace("{code}", quote(code, safe="")),
                "after_seconds": self.redirect_after_seconds, "platform": self.platform}

    @property
    def id_pattern(self) -> re.Pattern | None:
        """What an external ID must match in whole (:attr:`id_format`), or None for any."""
        return _id_pattern(self.id_format) if self.id_format else None

    @property
    def placeholders(self) -> list[str]:
        """The codes still holding the template's placeholder."""
        return [name for name in ("completion_code", "no_consent_code")
                if getattr(self, name).startswith(PLACEHOLDER)]


#: the named ID formats of ``id_format``
ID_FORMATS = {"prolific": r"[0-9a-fA-F]{24}"}


@functools.lru_cache(maxsize=16)
def _id_pattern(id_format: str) -> re.Pattern:
    return re.compile(ID_FORMATS.get(id_format, id_format))


def _url(value: object, where: str) -> str:
    if not isinstance(value, str) or len(value) > 2000 or any(c.isspace() or ord(c) < 32 for c in value):
        raise AsqError(f"{where} must be an http(s) address of at most 2000 characters, without spaces")
    if value:
        parts = urlsplit(value)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise AsqError(f"{where} must be an http(s) address (e.g. https://app.prolific.com/submissions/"
                           f"complete?cc={{code}}), not {value!r}")
    return value


def parse_recruitment(spec: object, label: str) -> Recruitment:
    """Validate a study file's ``[recruitment]`` section; every problem names its field."""
    where = f"{label}: recruitment"
    if not isinstance(spec, dict):
        raise AsqError(f"{where} must be a table")
    defaults = Recruitment()
    unknown = sorted(set(spec) - set(defaults.__dataclass_fields__))
    if unknown:
        raise AsqError(f"{where}: unknown settings {', '.join(unknown)}")
    values = {**defaults.__dict__, **spec}
    if not isinstance(values["platform"], str) or len(values["platform"]) > 100:
        raise AsqError(f"{where}.platform must be a text of at most 100 characters")
    if not isinstance(values["open"], bool):
        raise AsqError(f"{where}.open must be true or false")
    for name in ("id_parameter", "study_parameter", "session_parameter"):
        value = values[name]
        if not isinstance(value, str) or not (_PARAMETER.fullmatch(value) or (value == "" and name != "id_parameter")):
            raise AsqError(f"{where}.{name} must be a query parameter's name (letters, digits, _; at most 40)"
                           + ("" if name == "id_parameter" else ", or \"\" for none"))
    named = [values[n] for n in ("id_parameter", "study_parameter", "session_parameter") if values[n]]
    if len(set(named)) != len(named):
        raise AsqError(f"{where}: id_parameter, study_parameter and session_parameter must differ")
    for name in ("completion_code", "no_consent_code"):
        if not isinstance(values[name], str) or not (values[name] == "" or _CODE.fullmatch(values[name])):
            raise AsqError(f"{where}.{name} must be letters, digits, - and _ (at most 64)")
        url = name.replace("_code", "_url")
        if "{code}" in _url(values[url], f"{where}.{url}") and not values[name]:
            raise AsqError(f"{where}.{url} fills in {{code}}: give {name}")
    for name, high in (("redirect_after_seconds", 600), ("dropout_after_minutes", 24 * 60)):
        value = values[name]
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not 0 <= value <= high:
            raise AsqError(f"{where}.{name} must be a number from 0 to {high}")
        values[name] = float(value)
    for name in ("joins_per_minute_per_address", "joins_per_minute"):
        value = values[name]
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 1_000_000:
            raise AsqError(f"{where}.{name} must be a whole number from 1 to 1000000, not {value!r}")
    id_format = values["id_format"]
    if not isinstance(id_format, str) or len(id_format) > 200:
        raise AsqError(f"{where}.id_format must be \"prolific\" or a regular expression of at most 200 characters")
    if id_format:
        try:
            _id_pattern(id_format)
        except re.error as exc:
            raise AsqError(f"{where}.id_format is not a regular expression ({exc}); give \"prolific\" or e.g. "
                           f"\"[0-9a-f]{{24}}\"") from None
    return Recruitment(**values)


@dataclass(frozen=True)
class Condition:
    name: str
    introduction: str
    prompt: str
    rollout: bool = False
    before_rollout: str = ""
    visual: bool = False  # the 3D view shows the explanation: the trace, the region, a "Show me" counterfactual pair
    ask: str = ""  # non-empty: the ask-first condition's yes/no question, asked before each task's request

    def request(self, feature_words: str) -> str:
        """The robot's words for one task ({feature} filled in)."""
        return self.prompt.replace("{feature}", feature_words)

    def question(self, feature_words: str) -> str:
        """The ask-first question for one task ({feature} filled in); "" for a condition that does not ask."""
        return self.ask.replace("{feature}", feature_words)

    @property
    def names_feature(self) -> bool:
        """Does the condition name the task's feature (``{feature}`` in the prompt: the paper's Explanation; a
        visual explanation; an ask-first question)? Only then is a demonstrator known to attend to it, so only
        then does the paper's rule weight the demonstrations."""
        return self.says_feature or self.visual or bool(self.ask)

    @property
    def says_feature(self) -> bool:
        """Do the robot's words on the request name the task's feature (``{feature}`` in the prompt)?"""
        return "{feature}" in self.prompt


@dataclass(frozen=True)
class Task:
    name: str
    underspecified: str
    practice: bool = False


@dataclass(frozen=True)
class Protocol:
    title: str
    environment: str
    demonstrations_per_task: int
    targets: tuple[str, ...]
    objectives: tuple[str, ...]
    instructions: str
    consent: str
    conditions: tuple[Condition, ...]
    tasks: tuple[Task, ...]
    initial_demonstrations: int = 10
    seed: int = 0
    arm: str = "simulated"  # how demonstrations arrive: "simulated" (the browser's 3D arm) or "real" (ROS 2 bags)
    bag_folder: str = "bags"  # real arm: bags dropped into <folder>/participant-N/, relative to the study file
    bag_topic: str = "/joint_states"
    recruitment: Recruitment | None = None  # online joining ([recruitment]); None: participants are added by hand
    takes: TakeRules = TakeRules()  # what a take must do to become a demonstration ([demonstrations])
    source: str = field(default="", compare=False)
    information: str = ""  # what the consent screen shows before the consent sentence
    #: an http(s) address, or a file (relative to the study file: :func:`load_protocol` resolves it), linked from
    #: the consent screen; "" for none
    information_sheet: str = ""

    @property
    def placeholders(self) -> list[str]:
        """The study file's texts still holding the template's placeholder (the experimenter's page warns)."""
        return ["information"] if self.information.startswith(PLACEHOLDER) else []

    @property
    def condition_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.conditions)

    def condition(self, name: str) -> Condition:
        return self.conditions[self.condition_names.index(name)]

    @property
    def naming_conditions(self) -> tuple[str, ...]:
        """The conditions whose request names the task's feature (:attr:`Condition.names_feature`)."""
        return tuple(c.name for c in self.conditions if c.names_feature)

    @property
    def experimental_tasks(self) -> tuple[Task, ...]:
        """The tasks that are not practice, in order."""
        return tuple(t for t in self.tasks if not t.practice)

    def task(self, name: str) -> Task:
        return next(t for t in self.tasks if t.name == name)

    def alias(self, step: Step) -> str:
        """What the participant's page calls a step (its screen's ``key``, the body's ``data-step``): the step's
        :attr:`Step.key` with the task's name replaced by its place in the study file (``2/Rollout/t3/request``).
        A task is named for its underspecified feature, which Unguided and Rollout must not give away; the key
        itself stays the answers' primary key in the store."""
        if not step.task:
            return step.key
        place = f"t{[t.name for t in self.tasks].index(step.task) + 1}"
        return Step(step.kind, step.position, step.condition, place, step.demo).key

    def task_of(self, alias: str) -> Task | None:
        """The task of a step's :meth:`alias` (None for a step outside any task): what a simulated participant,
        who holds the study file, reads from the screen it is given."""
        found = _ALIAS_TASK.search(alias)
        return self.tasks[int(found[1]) - 1] if found and int(found[1]) <= len(self.tasks) else None

    def orders(self) -> list[tuple[str, ...]]:
        """The counterbalanced condition orders, in a fixed sequence (:func:`balanced_orders`): every order for
        up to :data:`ALL_ORDERS_UP_TO` conditions (6 for three, 24 for four), else a Williams design (10 for
        five, 6 for six)."""
        return [tuple(self.condition_names[i] for i in order) for order in balanced_orders(len(self.conditions))]

    def order_for(self, index: int) -> tuple[str, ...]:
        """The condition order of the ``index``-th participant (0-based): the orders in turn, so any multiple
        of their number (12 participants for three conditions) is balanced."""
        orders = self.orders()
        return orders[index % len(orders)]


#: the task's place in a step's alias (:meth:`Protocol.alias`), before the kind of a task's step
_ALIAS_TASK = re.compile(r"/t([1-9][0-9]*)/(?:ask|request|target|demonstration|emphasis)(?:/[0-9]+)?$")

#: up to this many conditions every order is used (4! = 24); beyond, a balanced Latin square (Williams design)
ALL_ORDERS_UP_TO = 4


def williams(k: int) -> list[tuple[int, ...]]:
    """A Williams design for ``k`` conditions (Williams 1949): k orders for even k, 2k for odd k, in which every
    condition comes once at each position and every ordered pair of neighbours equally often (once for even k,
    twice for odd k), so first-order carry-over is balanced.

    >>> williams(4)
    [(0, 1, 3, 2), (1, 2, 0, 3), (2, 3, 1, 0), (3, 0, 2, 1)]
    """
    if k < 1:
        raise AsqError("a Williams design needs at least one condition")
    first = [0]  # 0, 1, k-1, 2, k-2, ...: the differences of neighbours run through every non-zero residue once
    low, high = 1, k - 1
    while len(first) < k:
        first.append(low)
        low += 1
        if len(first) < k:
            first.append(high)
            high -= 1
    rows = [tuple((c + r) % k for c in first) for r in range(k)]
    return rows if k % 2 == 0 else rows + [row[::-1] for row in rows]


def balanced_orders(k: int) -> list[tuple[int, ...]]:
    """Condition orders (indices) that counterbalance ``k`` conditions: all k! for k ≤ :data:`ALL_ORDERS_UP_TO`,
    else a Williams design (:func:`williams`)."""
    if k <= ALL_ORDERS_UP_TO:
        return list(itertools.permutations(range(k)))
    return williams(k)


_COUNTS = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")


def default_protocol(recruitment: str | None = None, conditions: tuple[str, ...] | list[str] | None = None) -> str:
    """The paper's protocol as a study file (TOML), with ``recruitment`` (a key of :data:`RECRUITMENT_TEMPLATES`)
    a ``[recruitment]`` section for that platform, and ``conditions`` (keys of :data:`CONDITION_TEMPLATES`, at
    least two, each once, in the order given; None: the paper's three) the conditions."""
    text = PAPER_PROTOCOL
    if conditions is not None:
        # a condition's display name ("Ask-first") spelled as its key: case, spaces, - and _ do not matter
        conditions = [c.strip().lower().replace("-", "").replace("_", "").replace(" ", "") for c in conditions]
        unknown = [c for c in conditions if c not in CONDITION_TEMPLATES]
        if unknown:
            raise AsqError(f"no condition {unknown[0]!r} (choose from {', '.join(CONDITION_TEMPLATES)})")
        repeated = [c for i, c in enumerate(conditions) if c in conditions[:i]]
        if repeated:
            raise AsqError(f"condition {repeated[0]!r} is named twice: name each condition once")
        if len(conditions) < 2:
            raise AsqError(f"name at least two conditions (of {', '.join(CONDITION_TEMPLATES)})")
        k = len(conditions)
        head = _PROTOCOL_HEAD.replace("in three modes", f"in {_COUNTS[k] if k < len(_COUNTS) else k} modes")
        text = head + "".join(CONDITION_TEMPLATES[c] for c in conditions) + _PROTOCOL_TAIL
    if recruitment is None:
        return text
    if recruitment not in RECRUITMENT_TEMPLATES:
        raise AsqError(f"no recruitment template {recruitment!r} (there is {', '.join(RECRUITMENT_TEMPLATES)})")
    return text + RECRUITMENT_TEMPLATES[recruitment]


#: characters in a condition's or a task's name: the step keys built of them (``3/<condition>/<task>/demonstration/20``)
#: must fit the API's 200
MAX_NAME = 64


def _name(section: dict, where: str) -> str:
    """A condition's or a task's ``name``: a part of every step key, so at most :data:`MAX_NAME` characters and
    no ``/`` (the keys' separator)."""
    name = _text(section, "name", where)
    if len(name) > MAX_NAME or "/" in name:
        raise AsqError(f"{where}: name must be at most {MAX_NAME} characters with no '/' (it is part of every step's "
                       f"key), got {len(name)} characters")
    return name


def _text(section: dict, key: str, where: str, default: str | None = None) -> str:
    value = section.get(key, default)
    if not isinstance(value, str) or (default is None and not value.strip()):
        raise AsqError(f"{where}: {key} must be a non-empty text")
    return value


def parse_protocol(data: object, label: str = "study file") -> Protocol:
    """Validate a study file's contents; every problem names its field."""
    if not isinstance(data, dict) or not isinstance(data.get("study"), dict):
        raise AsqError(f"{label} has no [study] section")
    study = data["study"]
    n_demos = study.get("demonstrations_per_task", 3)
    if not isinstance(n_demos, int) or isinstance(n_demos, bool) or not 1 <= n_demos <= 20:
        raise AsqError(f"{label}: study.demonstrations_per_task must be a whole number from 1 to 20")
    targets = study.get("targets")
    if not isinstance(targets, list) or not targets or not all(isinstance(t, str) and t for t in targets) \
            or len(set(targets)) != len(targets):
        raise AsqError(f"{label}: study.targets must be a list of distinct names")
    objectives = study.get("objectives", [])
    if not isinstance(objectives, list) or not all(isinstance(o, str) for o in objectives):
        raise AsqError(f"{label}: study.objectives must be a list of texts")
    conditions = []
    for i, spec in enumerate(data.get("conditions") or []):
        where = f"{label}: conditions[{i}]"
        if not isinstance(spec, dict):
            raise AsqError(f"{where} must be a table")
        rollout, visual = spec.get("rollout", False), spec.get("visual", False)
        if not isinstance(rollout, bool):
            raise AsqError(f"{where}: rollout must be true or false")
        if not isinstance(visual, bool):
            raise AsqError(f"{where}: visual must be true or false")
        ask = spec.get("ask", "")
        if not isinstance(ask, str) or ("ask" in spec and not ask.strip()) or len(ask) > 500:
            raise AsqError(f"{where}: ask must be a non-empty yes/no question of at most 500 characters, e.g. "
                           f"\"Does {{feature}} matter for this task?\" (leave it out for a condition that does not ask)")
        if ask and (ask.count("{feature}") < 1 or re.search(r"\{(?!feature\})[^}]*\}", ask)):
            raise AsqError(f"{where}: ask must name the feature as {{feature}} and hold no other {{...}}, e.g. "
                           f"\"Does {{feature}} matter for this task?\", not {ask!r}")
        conditions.append(Condition(_name(spec, where), _text(spec, "introduction", where),
                                    _text(spec, "prompt", where), rollout,
                                    _text(spec, "before_rollout", where, ""), visual, ask))
    if len(conditions) < 2:
        raise AsqError(f"{label} needs at least two [[conditions]]")
    if len({c.name for c in conditions}) != len(conditions):
        raise AsqError(f"{label}: two conditions share a name")
    tasks = []
    for i, spec in enumerate(data.get("tasks") or []):
        where = f"{label}: tasks[{i}]"
        if not isinstance(spec, dict):
            raise AsqError(f"{where} must be a table")
        practice = spec.get("practice", False)
        if not isinstance(practice, bool):
            raise AsqError(f"{where}: practice must be true or false")
        tasks.append(Task(_name(spec, where), _text(spec, "underspecified", where), practice))
    if not tasks:
        raise AsqError(f"{label} needs at least one [[tasks]]")
    if len({t.name for t in tasks}) != len(tasks):
        raise AsqError(f"{label}: two tasks share a name")
    reward = data.get("current_reward", {})
    n_init, seed = reward.get("initial_demonstrations", 10), reward.get("seed", 0)
    if not isinstance(n_init, int) or isinstance(n_init, bool) or n_init < 2 or not isinstance(seed, int):
        raise AsqError(f"{label}: current_reward needs initial_demonstrations (at least 2) and a whole-number seed")
    demos = data.get("demonstrations", {})
    if not isinstance(demos, dict) or demos.get("arm", "simulated") not in ARMS:
        raise AsqError(f"{label}: demonstrations.arm must be one of {', '.join(ARMS)}")
    where = f"{label}: demonstrations"
    rules = {}
    for name, default in TAKE_DEFAULTS.items():
        value = demos.get(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 100:
            raise AsqError(f"{where}: {name} must be a positive number (metres or seconds), got {value!r}")
        rules[name] = float(value)
    recruitment = parse_recruitment(data["recruitment"], label) if "recruitment" in data else None
    information = _text(study, "information", f"{label}: study", "")
    if len(information) > 20_000:
        raise AsqError(f"{label}: study.information must be a text of at most 20000 characters")
    sheet = _text(study, "information_sheet", f"{label}: study", "")
    if is_address(sheet):
        _url(sheet, f"{label}: study.information_sheet")
    elif sheet and (len(sheet) > 500 or "\0" in sheet):
        raise AsqError(f"{label}: study.information_sheet must be an http(s) address or a file's path")
    return Protocol(_text(study, "title", f"{label}: study"), _text(study, "environment", f"{label}: study"),
                    n_demos, tuple(targets), tuple(objectives), _text(study, "instructions", f"{label}: study", ""),
                    _text(study, "consent", f"{label}: study", ""), tuple(conditions), tuple(tasks), n_init, seed,
                    demos.get("arm", "simulated"), _text(demos, "folder", where, "bags"),
                    _text(demos, "topic", where, "/joint_states"), recruitment, TakeRules(**rules), label,
                    information, sheet)


def load_protocol(path: str | os.PathLike[str]) -> Protocol:
    """Read a study file (TOML)."""
    path = Path(path)
    label = f"study file {str(path)!r}"
    if not path.is_file():
        raise AsqError(f"{label} does not exist")
    try:
        protocol = parse_protocol(tomllib.loads(path.read_text(encoding="utf-8")), label)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise AsqError(f"cannot read {label}: {exc}") from None
    return _beside(protocol, path.parent)


def _beside(protocol: Protocol, folder: Path) -> Protocol:
    """A scene file named as the environment is found relative to the study file (absolute paths stay), and so
    is the information sheet, which must exist."""
    from ..envs.base import is_scene_file

    scene = Path(protocol.environment)
    if is_scene_file(protocol.environment) and not scene.is_absolute() and (folder / scene).is_file():
        protocol = dataclasses.replace(protocol, environment=str(folder / scene))
    sheet = protocol.information_sheet
    if sheet and not is_address(sheet):
        path = folder / sheet
        if not path.is_file():
            raise AsqError(f"{protocol.source}: study.information_sheet {sheet!r} is neither an http(s) address nor "
                           f"a file beside the study file ({path} does not exist)")
        protocol = dataclasses.replace(protocol, information_sheet=str(path.resolve()))
    return protocol


def is_address(sheet: str) -> bool:
    """Is an information sheet an http(s) address (else it is a file)?"""
    return urlsplit(sheet).scheme in ("http", "https")


@dataclass(frozen=True)
class Step:
    """One screen of a participant's session."""

    kind: str  # consent, demographics, introduction, ask, request, target, demonstration, emphasis, tlx, preference
    position: int = 0  # 1-based position of the condition in the participant's order (0: outside any condition)
    condition: str = ""
    task: str = ""
    demo: int = 0  # 1-based number of the demonstration

    @property
    def key(self) -> str:
        """A stable name of the step, e.g. ``2/Rollout/laptop/demonstration/3``."""
        parts = [str(self.position), self.condition, self.task, self.kind] + ([str(self.demo)] if self.demo else [])
        return "/".join(p for p in parts if p and p != "0")


def session_steps(protocol: Protocol, order: tuple[str, ...],
                  declined: Collection[tuple[str, str]] = ()) -> list[Step]:
    """Every step of a session with this condition order, in order.

    In an ask-first condition (:attr:`Condition.ask`) each task begins with an ``ask`` step; ``declined`` holds the
    (condition, task) pairs whose question was answered "no": such a task ends at its question (no request,
    target, demonstrations or emphasis), so the steps depend on the answers given so far."""
    unknown = [c for c in order if c not in protocol.condition_names]
    if unknown or sorted(order) != sorted(protocol.condition_names):
        raise AsqError(f"an order must hold each condition once: {', '.join(protocol.condition_names)}")
    steps = [Step("consent"), Step("demographics")]
    for position, condition in enumerate(order, start=1):
        steps.append(Step("introduction", position, condition))
        asks = bool(protocol.condition(condition).ask)
        for task in protocol.tasks:
            if asks:
                steps.append(Step("ask", position, condition, task.name))
                if (condition, task.name) in declined:
                    continue
            steps += [Step("request", position, condition, task.name), Step("target", position, condition, task.name)]
            steps += [Step("demonstration", position, condition, task.name, d)
                      for d in range(1, protocol.demonstrations_per_task + 1)]
            steps.append(Step("emphasis", position, condition, task.name))
        steps.append(Step("tlx", position, condition))
    steps.append(Step("preference"))
    return steps


def raw_tlx(answer: dict) -> float:
    """The raw TLX: the mean of the six subscales."""
    return sum(float(answer[s]) for s in TLX_SCALES) / len(TLX_SCALES)


#: the fields of each step kind's answer: every one is required, no other is accepted (a demonstration's
#: fields depend on how it arrives, so :class:`asqrl.study.session.Study` checks them)
ANSWER_FIELDS: dict[str, tuple[str, ...]] = {
    "consent": ("agree",), "demographics": ("age", "gender", "robot_experience"), "introduction": (),
    "ask": ("matters",),
    "request": (), "target": ("target",), "emphasis": ("emphasised",), "tlx": TLX_SCALES,
    "preference": ("preference", "reason"),
}
OPTIONAL_FIELDS: dict[str, tuple[str, ...]] = {"preference": ("reason",)}
MAX_ANSWER_BYTES = 16 * 1024  # one answer other than a demonstration, as JSON (the longest is a 5000-character reason)


def _kind_of(value: object) -> str:
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a text"
    if isinstance(value, list):
        return "a list"
    return "an object" if isinstance(value, dict) else "null"


def _whole(step: str, name: str, value: object, low: int, high: int, step_by: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise AsqError(f"{step}: {name} must be a whole number from {low} to {high}, not {_kind_of(value)}")
    if not low <= value <= high or value % step_by:
        raise AsqError(f"{step}: {name} must be a whole number from {low} to {high}"
                       + (f" in steps of {step_by}" if step_by > 1 else "") + f", got {value}")


def printable(text: str) -> str:
    """``text`` with whatever UTF-8 cannot encode (a lone UTF-16 surrogate) written as its escape (``\\ud83d``):
    safe in a message, a file or a reply, and still saying what came."""
    return text if text.isascii() else text.encode("utf-8", "backslashreplace").decode("utf-8")


_SCALARS = frozenset({int, float, bool, type(None)})
#: control characters no answer needs (all of C0 but tab, line feed and carriage return, and DEL): a NUL makes R's
#: ``read.csv`` stop reading the export at it, and the others hide in a spreadsheet's cell
_CONTROL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")
#: what :func:`unencodable`'s texts hold, for a refusal to say
UNSTORABLE = "a character that cannot be stored (a control character such as NUL, or a lone UTF-16 surrogate)"


def _storable(text: str) -> bool:
    return _CONTROL.search(text) is None and (text.isascii() or printable(text) == text)


def unencodable(value: object) -> str | None:
    """Where in ``value`` (JSON-like: dicts, lists, texts, numbers) a text, or a key, cannot be stored
    (``gender``, ``emphasised[1]``), or None where every text can. JSON's ``\\ud83d`` escapes make a text UTF-8
    cannot encode (a lone surrogate): stored, it would break every file and reply written from it. Control
    characters other than tab and line breaks (``\\u0000``) are refused too: the export's readers stop at them."""
    stack: list[tuple[str, object]] = [("", value)]
    while stack:  # not recursive: a body's depth is the client's choice
        where, item = stack.pop()
        if isinstance(item, str):
            if not _storable(item):
                return where or "the text"
        elif isinstance(item, dict):
            for key, inner in item.items():
                name = str(key)
                path = f"{where}.{printable(name)[:40]}" if where else printable(name)[:40]
                if not _storable(name):
                    return path
                if type(inner) not in _SCALARS:
                    stack.append((path, inner))
        elif isinstance(item, (list, tuple)) and not set(map(type, item)) <= _SCALARS:
            # a list of numbers (a demonstration's samples, a sample's joints) is passed over at C speed
            stack.extend((f"{where}[{i}]", inner) for i, inner in enumerate(item)
                         if not (type(inner) is list and set(map(type, inner)) <= _SCALARS)
                         and type(inner) not in _SCALARS)
    return None


def _text_field(step: str, name: str, value: object, limit: int) -> None:
    if not isinstance(value, str):
        raise AsqError(f"{step}: {name} must be a text, not {_kind_of(value)}")
    if len(value) > limit:
        raise AsqError(f"{step}: {name} must be a text of at most {limit} characters")


def check_answer(protocol: Protocol, step: Step, answer: dict, features: tuple[str, ...] = ()) -> None:
    """Raise :class:`AsqError` naming the field if ``answer`` does not fit ``step``.

    Every answer is typed: only the step's declared fields (:data:`ANSWER_FIELDS`),
    each of its declared type (a number is a JSON number, never a text that reads
    as one), at most :data:`MAX_ANSWER_BYTES` in all, and no text anywhere in it (a
    demonstration's too) that UTF-8 cannot encode (:func:`unencodable`). Demonstrations
    are otherwise checked by the layer that receives them (a take, a recording), not here.
    """
    import json

    if not isinstance(answer, dict):
        raise AsqError(f"{step.kind}: the answer must be a JSON object")
    where = unencodable(answer)
    if where is not None:
        raise AsqError(f"{step.kind}: {where} holds {UNSTORABLE}")
    if step.kind == "demonstration":
        return
    declared = ANSWER_FIELDS.get(step.kind)
    if declared is None:
        raise AsqError(f"no answer is defined for a step of kind {step.kind!r}")
    unknown = sorted(str(k)[:40] for k in answer if k not in declared)
    if unknown:
        raise AsqError(f"{step.kind}: unexpected field {unknown[0]!r}"
                       + (f" (this step takes {', '.join(declared)})" if declared else " (this step takes none)"))
    missing = [k for k in declared if k not in answer and k not in OPTIONAL_FIELDS.get(step.kind, ())]
    if missing:
        raise AsqError(f"{step.kind}: {missing[0]} is missing")
    if len(json.dumps(answer)) > MAX_ANSWER_BYTES:
        raise AsqError(f"{step.kind}: the answer is over {MAX_ANSWER_BYTES} bytes")
    if step.kind == "consent":  # agree = false declines: the session ends there (Study.submit)
        if not isinstance(answer["agree"], bool):
            raise AsqError("consent: the answer is agree = true (take part) or agree = false (decline), "
                           f"not {_kind_of(answer['agree'])}")
    elif step.kind == "demographics":
        _whole("demographics", "age", answer["age"], 18, 120)
        _text_field("demographics", "gender", answer["gender"], 100)
        _whole("demographics", "robot_experience", answer["robot_experience"], *EXPERIENCE_SCALE)
    elif step.kind == "ask":  # matters = false: the feature is irrelevant, the task ends here
        if not isinstance(answer["matters"], bool):
            raise AsqError(f"ask: the answer is matters = true (yes) or matters = false (no), not "
                           f"{_kind_of(answer['matters'])}")
    elif step.kind == "target":
        if answer["target"] not in protocol.targets:
            raise AsqError(f"target: choose one of {', '.join(protocol.targets)}")
    elif step.kind == "emphasis":
        chosen = answer["emphasised"]
        if not isinstance(chosen, list) or not all(isinstance(f, str) for f in chosen) \
                or (features and any(f not in features for f in chosen)) or len(set(chosen)) != len(chosen):
            raise AsqError(f"emphasis: emphasised must be a list of distinct features ({', '.join(features)})")
    elif step.kind == "tlx":
        for scale in TLX_SCALES:
            _whole("tlx", scale, answer[scale], 0, 100, 5)
    elif step.kind == "preference":
        if answer["preference"] not in protocol.condition_names:
            raise AsqError(f"preference: choose one of {', '.join(protocol.condition_names)}")
        _text_field("preference", "reason", answer.get("reason", ""), 5000)


def emphasis_category(emphasised: list[str] | tuple[str, ...], underspecified: str) -> str:
    """``underspecified`` (only the task's feature), ``other`` (only others), ``both`` or ``none``."""
    named = underspecified in emphasised
    others = any(f != underspecified for f in emphasised)
    return "both" if named and others else "underspecified" if named else "other" if others else "none"
