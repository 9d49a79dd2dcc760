"""Simulated participants who take the study through its HTTP API, as a browser would (never the database).

The model (its parameters in the study file's ``[simulation]`` table, defaults below):

* a participant attends to features with rationality ``beta`` and picks each
  demonstration among the pool's trajectories to their chosen target (uniform over
  the targets) by the Boltzmann model of the paper's Eq. 2, never one twice;
* under a condition whose request names a feature (Explanation) they attend to the
  named feature and relax the others to ``relax``·β; under one that shows a rollout
  (Rollout) they identify the task's neglected feature with probability ``identify``
  (else they take another of the features at random) and attend to it the same way;
  under a visual condition (Visual: the 3D view colours the robot's path by the feature)
  they attend to the shown feature with probability ``visual_identify`` (else another
  at random), their own probability, since a picture is read less surely than a sentence;
  under any other (Unguided) they attend to all the features;
* under an ask-first condition (Ask-first) they answer the robot's question "Does
  {feature} matter?" truthfully (yes iff the feature's true weight θ* is not 0) except
  with probability ``ask_error``, when they give the other answer; after a "yes" they
  attend to the named feature as under Explanation, after a "no" the task ends;
* a demonstration is sent as the chosen trajectory's 21 waypoints played over
  ``seconds`` s and sampled at ``rate`` Hz (linear in between); or, dragged (``drag``), the
  same joint path resampled at :data:`DRAG_RATE` Hz becomes the cup's positions, and the
  cup is dragged along them in the 3D view as a person does (see :class:`_ArmTab`);
* they report having emphasised the features they attended to;
* each NASA-TLX subscale is drawn from a normal distribution with mean ``tlx_mean``
  and standard deviation ``tlx_sd``, rounded to a multiple of 5 and kept in 0–100;
* the final preference is uniform over the conditions.

People differ; by default the simulated ones do not. Three spreads, each 0 unless told, give every simulated
participant their own parameters, drawn once when they join (:meth:`Model.participant`) and kept for the whole
study, the same way in ``asq study simulate`` and ``asq study power``:

* ``beta_spread``: their β is log-normal around ``beta``, β·e^{beta_spread·z} with z standard normal (the
  spread is the s.d. of log β; ``beta`` is the median participant's);
* ``relax_spread``: their relax is ``relax``·e^{relax_spread·z}, likewise;
* ``identify_spread``: their probability of identifying the neglected feature under Rollout is drawn from the
  Beta distribution with mean ``identify`` and this standard deviation (below √(identify·(1 − identify))).

With every spread 0 a participant is the model itself and nothing extra is drawn, so runs are as before.

Running it again against the same server resumes: participants are only added up
to the number asked for, and each goes on from their current step (the server
keeps the place), so nobody is duplicated and nobody finishes twice. A request that
fails because the server is down is retried until it is back (up to ``patience`` s).
Up to ``concurrent`` participants (12 unless told) take part at once, each in their own thread, as fast
as the server answers, or paced as people (``think``).
"""

from __future__ import annotations

import math
import re
import threading
import time
import tomllib
from dataclasses import dataclass, replace

import numpy as np

from ..errors import AsqError
from .protocol import TLX_SCALES, parse_protocol

DEFAULTS = {"beta": 80.0, "relax": 0.1, "identify": 0.6, "seconds": 4.0, "rate": 50.0, "tlx_mean": 30.0,
            "tlx_sd": 15.0, "beta_spread": 0.0, "relax_spread": 0.0, "identify_spread": 0.0,
            "visual_identify": 0.8, "ask_error": 0.1}
SPREADS = ("beta_spread", "relax_spread", "identify_spread")  # between participants (see the module)
#: Hz: how often the simulated tab sends the dragged gizmo's pose. A real page sends fewer: viser 1.1.1's client sends
#: the latest pose at most once per 50 ms (``makeThrottledMessageSender(viewer, 50)`` in its SceneTree.tsx), 20 a
#: second, so loads measured with this are heavier than people's
DRAG_RATE = 30.0
#: the server-to-client messages that move a node of a scene (the arm's joint frames are under /arm/)
POSE_MESSAGES = frozenset({"SetPositionMessage", "SetOrientationMessage", "SceneNodeUpdateMessage"})


@dataclass(frozen=True)
class Model:
    """The simulated participants' model (see the module); checked when made, so a bad setting is one line."""

    beta: float = 80.0
    relax: float = 0.1
    identify: float = 0.6
    seconds: float = 4.0
    rate: float = 50.0
    tlx_mean: float = 30.0
    tlx_sd: float = 15.0
    beta_spread: float = 0.0
    relax_spread: float = 0.0
    identify_spread: float = 0.0
    visual_identify: float = 0.8  # Visual: the probability of attending to the feature the 3D view shows
    ask_error: float = 0.1  # Ask-first: the probability of answering the robot's question wrongly

    def __post_init__(self) -> None:
        negative = [k for k in ("beta", "relax", "tlx_sd", *SPREADS) if getattr(self, k) < 0]
        if negative:
            raise AsqError(f"[simulation] {', '.join(negative)} must be at least 0")
        for name in ("identify", "visual_identify", "ask_error"):
            if not 0 <= getattr(self, name) <= 1:
                raise AsqError(f"[simulation] {name} must be a probability (0 to 1), not {getattr(self, name):g}")
        limit = math.sqrt(self.identify * (1 - self.identify))
        if self.identify_spread and self.identify_spread >= limit:
            raise AsqError(f"[simulation] identify_spread must be below √(identify·(1 − identify)) = {limit:.3g} "
                           f"for identify = {self.identify:g}, not {self.identify_spread:g}")

    @classmethod
    def from_study(cls, data: dict) -> "Model":
        table = data.get("simulation") or {}
        if not isinstance(table, dict):
            raise AsqError("[simulation] must be a table of settings")
        spec = {**DEFAULTS, **table}
        unknown = set(spec) - set(DEFAULTS)
        if unknown:
            raise AsqError(f"unknown [simulation] settings: {', '.join(sorted(unknown))}")
        bad = [k for k, v in spec.items()
               if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)]
        if bad:
            raise AsqError(f"[simulation] {', '.join(sorted(bad))} must be a number")
        return cls(**{k: float(v) for k, v in spec.items()})

    def participant(self, rng: np.random.Generator) -> "Model":
        """One simulated participant's own parameters, drawn from ``rng`` by the spreads (see the module); with
        every spread 0, this model itself, and nothing is drawn."""
        if not any(getattr(self, k) for k in SPREADS):
            return self
        z = rng.standard_normal(2)
        identify = self.identify
        if self.identify_spread:
            total = self.identify * (1 - self.identify) / self.identify_spread ** 2 - 1  # a + b of the Beta
            identify = float(rng.beta(self.identify * total, (1 - self.identify) * total))
        return replace(self, beta=self.beta * float(np.exp(self.beta_spread * z[0])),
                       relax=self.relax * float(np.exp(self.relax_spread * z[1])), identify=identify,
                       **{k: 0.0 for k in SPREADS})


class _Client:
    """HTTP with retries while the server restarts."""

    def __init__(self, url: str, patience: float) -> None:
        import httpx

        self.httpx = httpx
        self.client = httpx.Client(base_url=url.rstrip("/"), timeout=30.0,
                                   limits=httpx.Limits(max_connections=None, max_keepalive_connections=64))
        self.patience = patience
        self.latencies: list[float] = []
        self.endpoints: list[str] = []  # each request's method and path (numbers as N), beside its latency
        self.sent: list[float] = []  # and when it was sent (time.monotonic)

    def call(self, method: str, path: str, headers: dict, json: dict | None = None):
        deadline = time.monotonic() + self.patience
        while True:
            try:
                start, sent = time.perf_counter(), time.monotonic()
                reply = self.client.request(method, path, headers=headers, json=json)
                self.latencies.append(time.perf_counter() - start)
                self.sent.append(sent)
                self.endpoints.append(f"{method} {re.sub(r'/[0-9]+', '/N', path)} {reply.status_code}")
            except (self.httpx.TransportError, self.httpx.TimeoutException):
                if time.monotonic() > deadline:
                    raise AsqError(f"the study server at {self.client.base_url} does not answer") from None
                time.sleep(0.2)
                continue
            if reply.status_code == 503 and time.monotonic() < deadline:  # the server is still preparing
                time.sleep(min(2.0, float(reply.headers.get("retry-after", 1) or 1)))
                continue
            if reply.status_code >= 400 and reply.status_code != 409:
                detail = reply.json().get("detail") if reply.headers.get("content-type", "").startswith(
                    "application/json") else reply.text
                raise AsqError(f"{method} {path}: {reply.status_code} {detail}")
            return reply


def simulate(url: str, admin_token: str, participants: int, seed: int = 0, pairs: int | None = None,
             patience: float = 120.0, concurrent: int = 12, arm: bool = False, think: float = 0.0,
             drag: bool = False) -> dict:
    """Take ``participants`` simulated people through the study at ``url``, up to ``concurrent`` at once;
    returns counts and every request's latency. Their demonstrations go in as raw samples with the admin
    token (the only way the server takes raw samples), recorded with source ``simulated``. With ``arm``
    each also opens their 3D view as a browser tab would (its websocket through the relay, a camera
    message) and holds it open while taking part; ``scene_s`` is each one's time to the first scene frame.
    With ``drag`` (and ``arm``) each demonstration is a take instead, as the page makes one: Record, the cup
    dragged along the demonstration's path at :data:`DRAG_RATE` Hz over the websocket, Stop, and the take
    submitted by its id (source ``browser``); ``drag_updates`` counts the gizmo updates sent.
    ``think`` > 0 paces them as people: a random pause on each screen (``think`` s on average) and a
    demonstration sent only after it has lasted its ``seconds``; 0 answers as fast as the server does (a
    dragged take always lasts its ``seconds``)."""
    if think < 0:
        raise AsqError("--think must be at least 0 seconds")
    if concurrent < 1:
        raise AsqError("--concurrency must be at least 1")
    if drag and not arm:
        raise AsqError("--drag drags the cup in the 3D view: give --arm too")
    from ..envs.base import get_environment

    if participants < 1:
        raise AsqError("--participants must be at least 1")
    http = _Client(url, patience)
    admin = {"X-Admin-Token": admin_token}
    info = http.call("GET", "/api/admin/study", admin).json()
    data = tomllib.loads(info["protocol"])
    protocol = parse_protocol(data, "the server's study file")
    model = Model.from_study(data)
    if drag and protocol.arm != "simulated":
        raise AsqError("--drag needs a study with the arm in the browser ([demonstrations] arm = \"simulated\")")
    env = get_environment(protocol.environment, **({"pairs": pairs} if pairs else {}))
    pool = env.make_pool()
    names = list(env.names)
    targets = np.asarray(pool.info["target"])
    train = training_mask(pool)
    people = http.call("GET", "/api/admin/participants", admin).json()
    while len(people) < participants:
        http.call("POST", "/api/admin/participants", admin)
        people = http.call("GET", "/api/admin/participants", admin).json()
    from concurrent.futures import ThreadPoolExecutor

    todo = [p for p in people[:participants] if not p["done"]]
    turns = _ConsentTurns([p["participant"] for p in todo])
    started = time.perf_counter()

    scenes: list[float] = []
    updates: list[int] = []

    def one(person: dict) -> None:
        rng = np.random.default_rng([seed, person["participant"], person["step"]])
        me = model.participant(np.random.default_rng([seed, person["participant"]]))  # the same when resumed
        token = {"X-Token": person["token"]}
        tab = _ArmTab(http, token) if arm and protocol.arm == "simulated" else None
        try:
            _take_part(http, token, admin, protocol, me, env, pool, names, targets, train, rng, think,
                       (turns, person["participant"]), tab if drag else None)
        finally:
            turns.done(person["participant"])
            if tab is not None:
                scenes.append(tab.close())
                updates.append(tab.updates)

    with ThreadPoolExecutor(max_workers=max(1, min(len(todo), concurrent))) as workers:
        for done in [workers.submit(one, p) for p in todo]:
            done.result()  # a participant's error stops the run with its message
    finished = len(todo)
    return {"participants": participants, "took_part_now": finished, "seconds": time.perf_counter() - started,
            "latencies": http.latencies, "endpoints": http.endpoints, "scene_s": scenes,
            "drag_updates": sum(updates) if drag else 0}


def scene_messages(frame: bytes | str) -> list[dict]:
    """The messages in one frame that viser sends a tab, or [] for anything else. viser 1.1.1's wire format: the
    msgpack's size and its compressed size (8 bytes each, little-endian), the zstd-compressed msgpack of
    ``{"messages": [...]}``, then raw buffers (the meshes' bytes, not needed here)."""
    import msgspec
    import zstandard

    if not isinstance(frame, bytes) or len(frame) < 16:
        return []
    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    try:
        decoded = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(frame[16:16 + packed],
                                                                                 max_output_size=size))
    except (zstandard.ZstdError, msgspec.DecodeError, ValueError):
        return []
    messages = decoded.get("messages") if isinstance(decoded, dict) else None
    return [m for m in messages if isinstance(m, dict)] if isinstance(messages, list) else []


def moves_arm(message: dict) -> bool:
    """Does this message (of :func:`scene_messages`) move one of the arm's joint frames?"""
    return message.get("type") in POSE_MESSAGES and str(message.get("name", "")).startswith("/arm/")


def upright_wxyz(up: np.ndarray) -> np.ndarray:
    """(T, 4) quaternions (w, x, y, z) that turn the z axis onto each row of ``up`` (T, 3) by the shortest arc: a
    gizmo's orientation whose z axis is the cup's up axis (what the view's IK keeps the cup upright to)."""
    up = np.asarray(up, dtype=float)
    up = up / np.linalg.norm(up, axis=1, keepdims=True)
    wxyz = np.column_stack([1.0 + up[:, 2], -up[:, 1], up[:, 0], np.zeros(len(up))])  # (1 + z·u, z × u)
    return wxyz / np.linalg.norm(wxyz, axis=1, keepdims=True)


class _ArmTab:
    """A participant's 3D view as a browser tab holds it: the relayed websocket, a camera message, every frame
    read (and counted) by a thread until closed.

    It can drag the cup as viser's client does: a drag start, gizmo updates (``TransformControlsUpdateMessage``
    for ``/cup``, echoing the owner that the scene's ``/cup`` came with), a drag end. The reader notes when the
    scene's cup arrives (``ready``) and every frame that moves the arm (``moves``), so :meth:`echo` can time one
    update to the frame of this tab's own scene that reflects it. ``source`` binds the connection to a local
    address (another loopback address, for a benchmark's participants "from elsewhere")."""

    def __init__(self, http: "_Client", token: dict, source: str | None = None) -> None:
        import msgspec
        import viser
        from viser import _messages
        from websockets.sync.client import connect

        self._encode, self._messages = msgspec.msgpack.encode, _messages
        path = http.call("POST", "/api/arm", token).json()["view"].rstrip("/")
        url = str(http.client.base_url).replace("http://", "ws://").replace("https://", "wss://") + path
        self.opened = time.perf_counter()
        self.first: float | None = None
        self.ready: float | None = None  # seconds from opening to the frame that brought the cup's gizmo
        self.owner: str | None = None  # the owner of /cup in this tab's scene, which its gizmo updates echo
        self.frames = 0
        self.moves = 0  # frames that moved the arm
        self.moved_at = 0.0  # perf_counter of the last of them
        self.updates = 0  # gizmo updates sent
        self._changed = threading.Condition()
        # no keepalive pings, as a browser's websocket sends none: a server slow to answer them must not make the
        # tab close itself
        self.socket = connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=30,
                              ping_interval=None, **({"source_address": (source, 0)} if source else {}))
        camera = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.5, -0.8, 0.8), fov=0.9,
                                               near=0.01, far=100.0, image_height=720, image_width=960,
                                               look_at=(0.4, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
        self.socket.send(self._encode(camera.as_serializable_dict()))
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for frame in self.socket:
                now = time.perf_counter()
                if self.first is None:
                    self.first = now - self.opened
                self.frames += 1
                messages = scene_messages(frame)
                owner = next((str(m.get("owner", "")) for m in messages
                              if m.get("type") == "TransformControlsMessage" and m.get("name") == "/cup"), None)
                moved = any(moves_arm(m) for m in messages)
                if owner is not None or moved:
                    with self._changed:
                        if owner is not None and self.owner is None:
                            self.owner, self.ready = owner, now - self.opened
                        if moved:
                            self.moves, self.moved_at = self.moves + 1, now
                        self._changed.notify_all()
        except ConnectionClosed:
            pass
        with self._changed:  # nothing more will come: wake whoever waits
            self._changed.notify_all()

    def wait_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the scene's cup (its owner); whether it came."""
        with self._changed:
            return self._changed.wait_for(lambda: self.owner is not None or not self.reader.is_alive(), timeout) \
                and self.owner is not None

    def _send(self, message) -> None:
        self.socket.send(self._encode(message.as_serializable_dict()))

    def drag_update(self, position, wxyz) -> None:
        """One gizmo update: the cup pulled to ``position`` at orientation ``wxyz`` (the gizmo, as a tab drags it,
        :data:`~asqrl.study.arm.drag.GIZMO_LIFT` above that)."""
        from .arm.drag import GIZMO_LIFT

        gizmo = np.asarray(position, dtype=float) + [0.0, 0.0, GIZMO_LIFT]
        self._send(self._messages.TransformControlsUpdateMessage(
            name="/cup", wxyz=tuple(map(float, wxyz)), position=tuple(map(float, gizmo)), owner=self.owner or ""))
        self.updates += 1

    def drag(self, positions: np.ndarray, wxyz: np.ndarray, rate: float = DRAG_RATE) -> None:
        """Drag the cup through ``positions`` (T, 3) at orientations ``wxyz`` (T, 4), one update every 1/``rate`` s,
        between a drag start and a drag end, as viser's client sends a drag."""
        self._send(self._messages.TransformControlsDragStartMessage(name="/cup", owner=self.owner or ""))
        tick = time.perf_counter()
        for position, turn in zip(positions, wxyz):
            self.drag_update(position, turn)
            tick += 1.0 / rate
            time.sleep(max(0.0, tick - time.perf_counter()))
        self._send(self._messages.TransformControlsDragEndMessage(name="/cup", owner=self.owner or ""))

    def echo(self, position, wxyz, timeout: float) -> float:
        """Send one gizmo update and wait for the next frame that moves this tab's arm: the seconds between (the
        drag's echo), or inf if none came within ``timeout``."""
        with self._changed:
            seen = self.moves
        sent = time.perf_counter()
        self.drag_update(position, wxyz)
        with self._changed:
            if not self._changed.wait_for(lambda: self.moves > seen or not self.reader.is_alive(), timeout) \
                    or self.moves == seen:
                return float("inf")
            return self.moved_at - sent

    def close(self) -> float:
        """Close the tab; returns the seconds it took the first scene frame to arrive (inf if none did)."""
        self.socket.close()
        self.reader.join(timeout=5)
        return float("inf") if self.first is None else self.first


def attention(protocol, condition_name: str, task_name: str, model: Model, names: list[str], rng) -> tuple[str, ...]:
    """The features a simulated participant attends to under a condition, for a task (see the module)."""
    condition = protocol.condition(condition_name)
    task = next(t for t in protocol.tasks if t.name == task_name)
    if condition.visual:
        if rng.random() < model.visual_identify:
            return (task.underspecified,)
        return (str(rng.choice([n for n in names if n != task.underspecified])),)
    if condition.names_feature:
        return (task.underspecified,)
    if condition.rollout:
        if rng.random() < model.identify:
            return (task.underspecified,)
        return (str(rng.choice([n for n in names if n != task.underspecified])),)
    return tuple(names)


def answers_matters(theta_star, names, feature: str, model: Model, rng) -> bool:
    """A simulated participant's answer to "Does {feature} matter for this task?": the truth (θ*'s weight of the
    feature is not 0), the other answer with probability ``ask_error``."""
    truth = bool(np.asarray(theta_star)[list(names).index(feature)] != 0)
    return truth != bool(rng.random() < model.ask_error)


def _attention(view: dict, protocol, model: Model, names: list[str], rng) -> tuple[str, ...]:
    return attention(protocol, view["condition"], view["task"], model, names, rng)


def training_mask(pool) -> np.ndarray:
    """A boolean per pool row: in the training split (what :func:`choose_demonstration` draws from)."""
    mask = np.zeros(len(pool.phi_all), dtype=bool)
    mask[pool.indices("train")] = True
    return mask


def choose_demonstration(env, pool, names: list[str], targets: np.ndarray, train: np.ndarray, given: list[int],
                         focus: tuple[str, ...], target: str, model: Model, rng) -> int:
    """The pool row a simulated participant demonstrates: a Boltzmann choice among the training trajectories
    (``train``, :func:`training_mask`) to ``target`` they have not given yet, attending to ``focus`` with β and
    relaxing the rest to relax·β."""
    rows = np.flatnonzero((targets == target) & train)
    rows = rows[~np.isin(rows, given)]
    if not len(rows):
        raise AsqError(f"the pool has no training trajectory to target {target!r} left to demonstrate")
    attends = np.isin(names, focus)
    beta = np.where(attends, model.beta, model.relax * model.beta if len(focus) < len(names) else model.beta)
    logits = pool.phi_all[rows] @ (beta * env.theta_star)
    logits = logits - logits.max()
    p = np.exp(logits) / np.exp(logits).sum()
    return int(rng.choice(rows, p=p))


class _ConsentTurns:
    """Simulated people consent in participant order, then go on at once. The server gives the k-th person to
    consent the k-th condition order, so with people running concurrently the orders, and so the whole
    simulated study, would otherwise depend on thread timing; in turn, the same seed gives the same study.

    Each person waits only for those before them, who were started first, so no one waits for ever; a person
    passes (:meth:`done`) on consenting, or on ending for any reason."""

    def __init__(self, participants: list[int]):
        self._waiting = list(participants)
        self._changed = threading.Condition()

    def wait(self, participant: int) -> None:
        with self._changed:
            self._changed.wait_for(lambda: participant not in self._waiting or self._waiting[0] == participant)

    def done(self, participant: int) -> None:
        with self._changed:
            if participant in self._waiting:
                self._waiting.remove(participant)
                self._changed.notify_all()


def _take_part(http, token, admin, protocol, model, env, pool, names, targets, train, rng, think: float = 0.0,
               turn: tuple[_ConsentTurns, int] | None = None, drag: _ArmTab | None = None) -> None:
    attended: dict[tuple[int, str], tuple[str, ...]] = {}
    chosen: dict[tuple[int, str], str] = {}
    given: list[int] = []
    view = http.call("GET", "/api/session", token).json()
    if turn is not None and view["kind"] != "consent":  # resumed past the consent: nothing to wait for
        turn[0].done(turn[1])
    while view["kind"] != "done":
        kind = view["kind"]
        # the screen names no task (the page must not learn the feature): the simulated person, who holds the
        # study file, reads the task from the step's alias
        task = protocol.task_of(view.get("key", ""))
        view["task"] = task.name if task is not None else ""
        if kind == "consent":
            answer = {"agree": True}
        elif kind == "demographics":
            answer = {"age": int(rng.integers(19, 65)), "gender": str(rng.choice(["female", "male", "non-binary"])),
                      "robot_experience": int(rng.integers(1, 8))}
        elif kind == "ask":
            answer = {"matters": answers_matters(env.theta_star, names, protocol.task(view["task"]).underspecified,
                                                 model, rng)}
        elif kind in ("introduction", "request"):
            answer = {}
            if kind == "request":
                attended[view["position"], view["task"]] = _attention(view, protocol, model, names, rng)
        elif kind == "target":
            answer = {"target": str(rng.choice(protocol.targets))}
            chosen[view["position"], view["task"]] = answer["target"]
        elif kind == "demonstration":
            answer = _demonstrate(view, model, env, pool, names, targets, train, given, attended, chosen, rng,
                                  DRAG_RATE if drag is not None else model.rate)
        elif kind == "emphasis":
            answer = {"emphasised": list(attended.get((view["position"], view["task"]), ()))}
        elif kind == "tlx":
            answer = {s: int(np.clip(5 * round(rng.normal(model.tlx_mean, model.tlx_sd) / 5), 0, 100))
                      for s in TLX_SCALES}
        elif kind == "preference":
            answer = {"preference": str(rng.choice(protocol.condition_names)), "reason": "simulated participant"}
        else:
            raise AsqError(f"the simulated participant does not know the step kind {kind!r}")
        if think > 0 and not (drag is not None and kind == "demonstration"):  # a dragged take lasts as it is
            # as a person would: a moment on each screen (uniform up to twice `think`), a demonstration as long as
            # it lasts
            time.sleep(model.seconds if kind == "demonstration" else think * 2 * rng.random())
        if kind == "demonstration" and drag is not None:
            reply = _drag_take(http, token, drag, env, view["key"], answer, http.patience)
        elif kind == "demonstration":
            reply = http.call("POST", f"/api/admin/participants/{view['participant']}/demonstration", admin,
                              {"step": view["key"], **answer})
        else:
            if kind == "consent" and turn is not None:
                turn[0].wait(turn[1])  # the k-th to consent gets the k-th order: in participant order
            reply = http.call("POST", "/api/session", token, {"step": view["key"], "answer": answer})
            if kind == "consent" and turn is not None:
                turn[0].done(turn[1])
        view = reply.json() if reply.status_code == 200 else http.call("GET", "/api/session", token).json()


def _drag_take(http, token, tab: _ArmTab, env, step: str, samples: dict, patience: float):
    """The demonstration ``samples`` (its joint path at :data:`DRAG_RATE` Hz) as the page records a take: Record,
    the cup dragged along the path's tool positions, Stop, and the take submitted by its id."""
    if not tab.wait_ready(patience):
        raise AsqError(f"the 3D view sent no scene with the cup within {patience:g} s")
    q = np.asarray(samples["q"], dtype=float)
    _, _, positions, turns = env.arm.tool_frames(q)
    up = turns[:, :, "xyz".index(env.arm.scene.upright)]
    http.call("POST", "/api/arm/record", token, {"action": "start", "discard": True})  # a resumed run's take goes
    tab.drag(positions[1:], upright_wxyz(up[1:]))  # the take starts with the cup at the start: drag from there on
    stopped = http.call("POST", "/api/arm/record", token, {"action": "stop"})
    take = stopped.json().get("take") if stopped.status_code == 200 else None
    if take is None:  # not now (409: another tab took the arm over): the screen is read again, and the take redone
        return stopped
    return http.call("POST", "/api/session", token, {"step": step, "answer": {"take": take["id"]}})


def _demonstrate(view, model, env, pool, names, targets, train, given, attended, chosen, rng,
                 rate: float | None = None) -> dict:
    focus = attended.get((view["position"], view["task"]))
    if focus is None:  # resumed past the request: the person takes the request again
        focus = tuple(names)
    target = view.get("target") or chosen.get((view["position"], view["task"]))
    if not target:
        target = str(rng.choice(sorted(set(targets) - {""})))
    row = choose_demonstration(env, pool, names, targets, train, given, focus, target, model, rng)
    given.append(row)
    q = pool.info["q"][row]
    t = np.linspace(0, model.seconds, len(q))
    rate = model.rate if rate is None else rate
    fine = np.arange(0, int(model.seconds * rate) + 1) / rate
    samples = np.column_stack([np.interp(fine, t, q[:, j]) for j in range(q.shape[1])])
    return {"t": fine.tolist(), "q": samples.tolist()}
