"""Admitting the 3D view's connections and tabs: the participant's view key, the relay's one-time secrets, the
tab that drives the arm, and viser's connect and disconnect callbacks."""

from __future__ import annotations

import heapq
import itertools
import logging
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable

from .model import ArmSession
from .relay import MAX_SOCKETS, RELAY_HEADER

log = logging.getLogger("asqrl.study")
#: s: a participant's scenes built within this long rank their next behind anyone's with fewer (see SceneQueue)
RECENT_SCENES = 60.0


class SceneQueue:
    """The scenes waiting to be built, one at a time on a thread of their own (a scene is about 0.1-0.2 s of
    Python: many tabs opening at once must not starve the other threads), fewest built for their participant in the
    last :data:`RECENT_SCENES` seconds first, then in the order they came. Someone opening their first view goes
    before a crowd of others reloading theirs within their budgets (a storm of 60 did that delay new scenes by up
    to 8.6 s when they were built in the order they came), and a tab that closed before its turn costs nothing.
    ``build(participant, client, asked)`` builds one (``asked``: when its tab asked, monotonic)."""

    def __init__(self, build: Callable[[int, object, float], None]) -> None:
        self._build = build
        self._ready = threading.Condition()
        self._waiting: list[tuple] = []  # a heap of (rank, order, participant, client, asked)
        self._order = itertools.count()
        self._recent: dict[int, deque] = {}  # participant -> when their last scenes were asked for
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="asq-scenes", daemon=True)
        self._thread.start()

    def put(self, participant: int, client) -> None:
        now = time.monotonic()
        with self._ready:
            recent = self._recent.setdefault(participant, deque())
            while recent and now - recent[0] > RECENT_SCENES:
                recent.popleft()
            heapq.heappush(self._waiting, (len(recent), next(self._order), participant, client, now))
            recent.append(now)
            self._ready.notify()

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._waiting and not self._closed:
                    self._ready.wait()
                if self._closed:
                    return
                _, _, participant, client, asked = heapq.heappop(self._waiting)
            try:
                self._build(participant, client, asked)
            except Exception:  # one scene's fault (a tab gone mid-build) must not end the others'
                log.exception("3D view: the scene of participant %s", participant)

    def close(self) -> None:
        """Build no more: what is waiting is dropped."""
        with self._ready:
            self._closed = True
            self._waiting.clear()
            self._ready.notify_all()


class Sockets:
    """The view keys that admit a tab, and the tabs' websockets being relayed on them, with the relay's budgets:
    what both :class:`~asqrl.study.arm.view.ArmView` and the front of its worker processes
    (:class:`~asqrl.study.arm.workers.ArmWorkers`) keep where the relay runs. Needs ``_keys`` (key -> participant),
    ``_sockets``, ``_inbound``, ``_lock`` and ``intake`` (a :class:`~asqrl.study.arm.relay.Intake`: what the relay
    reads from all tabs together, on the server's one event loop)."""

    def participant_for(self, key: str) -> int | None:
        """The participant of a key, compared in constant time."""
        found = None
        with self._lock:
            for stored, who in self._keys.items():
                if secrets.compare_digest(stored.encode(), key.encode()):
                    found = who
        return found

    def holds(self, key: str) -> bool:
        """Is ``key`` (already checked by :meth:`participant_for`) still valid? False once revoked."""
        with self._lock:
            return key in self._keys

    def port_of(self, participant: int) -> int:
        """The 127.0.0.1 port of the viser server that shows ``participant``'s scene (the relay connects there)."""
        return self.port

    def inbound(self, participant: int) -> dict:
        """The relay's budgets for ``participant``, shared by all their tabs (:mod:`asqrl.study.arm.relay`)."""
        with self._lock:
            return self._inbound.setdefault(participant, {})

    def _drop_keys(self, participant: int, keep: str | None = None) -> list[Callable[[], None]]:
        """Forget ``participant``'s keys but ``keep``: the ``stop`` of every socket relayed on them, to call
        outside the lock. The caller holds the lock."""
        revoked = {k for k, who in self._keys.items() if who == participant and k != keep}
        for key in revoked:
            del self._keys[key]
        return [stop for key, stop in self._sockets.get(participant, {}).values() if key in revoked]

    def enter(self, participant: int, key: str, stop: Callable[[], None]) -> object | None:
        """A tab's websocket on the participant's view ``key`` is to be relayed: a ticket for :meth:`leave` if
        fewer than :data:`~asqrl.study.arm.relay.MAX_SOCKETS` of the participant's are already, whatever their
        keys (a fresh key a tab does not make room: the old key's sockets close when it is revoked), else None.
        ``stop`` is called, from any thread, when ``key`` is revoked."""
        with self._lock:
            open_now = self._sockets.setdefault(participant, {})
            if len(open_now) >= MAX_SOCKETS:
                return None
            ticket = object()
            open_now[ticket] = (key, stop)
            return ticket

    def leave(self, participant: int, ticket: object) -> None:
        """A websocket counted by :meth:`enter` has ended."""
        with self._lock:
            open_now = self._sockets.get(participant, {})
            open_now.pop(ticket, None)
            if not open_now:
                self._sockets.pop(participant, None)


class Admission(Sockets):
    """Admitting connections and tabs: a part of :class:`~asqrl.study.arm.view.ArmView`."""

    def key_for(self, participant: int) -> str:
        """The random key of this participant's 3D view (one per participant while the server runs)."""
        with self._lock:
            for key, who in self._keys.items():
                if who == participant:
                    return key
            key = secrets.token_urlsafe(24)
            self._keys[key] = participant
            return key

    def revoke(self, participant: int) -> None:
        """The participant's link was re-issued, or another tab took over: their view's key stops working, every
        tab relayed on it is closed now (idle or not), and the next :meth:`key_for` is a fresh one."""
        with self._lock:
            stops = self._drop_keys(participant)
            for secret in [s for s, (who, _) in self._admitted.items() if who == participant]:
                del self._admitted[secret]
        for stop in stops:
            stop()

    def session(self, participant: int) -> ArmSession:
        with self._lock:
            if participant not in self._sessions:
                self._sessions[participant] = ArmSession(participant, self.start_q.copy())
            return self._sessions[participant]

    def admit(self, participant: int, key: str = "") -> str:
        """A fresh secret the relay presents on its connection to viser, so that viser's next client with it is
        ``participant``'s, on view ``key`` (see :mod:`asqrl.study.arm.relay`)."""
        secret = secrets.token_urlsafe(32)
        with self._lock:
            self._admitted[secret] = (participant, key)
        return secret

    def claim(self, participant: int, tab: str | None) -> str:
        """Browser tab ``tab`` drives the participant's arm from now on; returns the view key for it.

        A different tab than the driving one takes over: the other's view key is revoked (the relay closes
        that tab's 3D view at its next frame) and a take being recorded there ends, kept but not submitted
        (``interrupted``). The same tab again (a reload keeps its id) keeps its key. ``None``: no tab named
        (scripts), nothing changes hands."""
        session = self.session(participant)
        with session.lock:
            if tab is not None and session.tab not in (None, tab):
                self.revoke(participant)
                if session.recording:
                    self._stop(session, interrupted="the study was opened in another tab")
            if tab is not None:
                session.tab = tab
        return self.key_for(participant)

    def restore(self, participant: int, key: str, tab: str | None) -> None:
        """Take up ``participant``'s view as it was in a worker process that ended (see
        :class:`~asqrl.study.arm.workers.ArmWorkers`): their tabs come back with the same ``key``, and ``tab``
        still drives; the arm is at the start, the take of the old process is gone."""
        with self._lock:
            self._drop_keys(participant)
            self._keys[key] = participant
        session = self.session(participant)
        with session.lock:
            session.tab = tab

    def drives(self, participant: int, tab: str | None) -> bool:
        """May tab ``tab`` (None: unnamed) record on the participant's arm? Only the driving one may."""
        session = self.session(participant)
        with session.lock:
            return tab is None or session.tab in (None, tab)

    def forget(self, secret: str) -> None:
        """The relay's connection has ended: its secret admits nobody any more."""
        with self._lock:
            self._admitted.pop(secret, None)

    def _participant_of(self, client) -> int | None:
        """Whose connection this viser client is: the participant of the secret in its handshake, if issued.

        viser 1.1.1 exposes no public way to read a connection's request; its websocket server keeps the
        connection by client id (``_live_connections``), whose handshake carries the relay's header. The
        version is pinned and a test fails if this ever stops finding the secret.
        """
        connection = getattr(self.server._websock_server, "_live_connections", {}).get(client.client_id)
        request = getattr(connection, "request", None)
        secret = request.headers.get(RELAY_HEADER) if request is not None else None
        if not secret:
            return None
        with self._lock:
            for issued in list(self._admitted):
                if secrets.compare_digest(issued.encode(), secret.encode()):
                    participant, key = self._admitted.pop(issued)
                    self._client_keys[client.client_id] = key
                    return participant
        return None

    async def _on_handshake(self, connection) -> None:
        """Right after the handshake on viser's port, on its loop (``connection``: viser's websocket connection,
        before any message): one that carries no secret the relay issued (a local process on viser's port, a
        secret guessed or used already) is closed; one that does is its participant's, for :meth:`_on_connect`
        to build the scene of once its tab reports its camera. viser 1.1.1 has no hook before the handshake,
        so this is the earliest it can be refused."""
        participant = self._participant_of(connection)
        if participant is not None:
            with self._lock:
                self._connecting[connection.client_id] = participant
            return
        socket = self.server._websock_server._live_connections.get(connection.client_id)
        if socket is not None:
            await socket.close(code=1008, reason="not through the study's relay")

    async def _on_hangup(self, connection) -> None:
        """A connection on viser's port ended, whether its tab ever reported a camera or not."""
        with self._lock:
            self._connecting.pop(connection.client_id, None)

    def _on_connect(self, client) -> None:
        with self._lock:
            participant = self._connecting.pop(client.client_id, None)
        if participant is None:  # not through the relay, or a secret already used: closed, nothing to show
            return
        self.scenes.put(participant, client)

    def _build_queued(self, participant: int, client, asked: float) -> None:
        """A scene's turn on :attr:`scenes`: built, unless its tab has gone meanwhile."""
        if client.client_id not in self.server.get_clients():
            return
        self._build(participant, client)
        self.scene_seconds.append(time.monotonic() - asked)  # from the tab's first camera message to its scene

    def _on_disconnect(self, client) -> None:
        """A tab went away (closed, reloaded, back/forward, its network lost): if it was the driving tab's view
        and a take was being recorded, the take ends there, kept but not submitted (``interrupted``)."""
        with self._lock:
            key = self._client_keys.pop(client.client_id, None)
            current = key is not None and key in self._keys
            sessions = list(self._sessions.values())
        for session in sessions:
            with session.lock:
                session.marks.pop(client.client_id, None)
                session.signs.pop(client.client_id, None)
                session.drawn.pop(client.client_id, None)
                session.trails.pop(client.client_id, None)
                if session.clients.pop(client.client_id, None) is not None and current and session.recording:
                    self._stop(session, interrupted="the page was closed or reloaded")
