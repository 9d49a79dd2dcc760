"""The study server's connections bounded: deadlines for each request head and body, a cap on a head's size, and
a cap per client address.

uvicorn 0.58 closes a keep-alive connection that sends nothing for ``timeout_keep_alive``, but a connection that
never completes its request head (nothing sent, or one byte at a time) stays open for ever, and one client can
open as many as the process has file descriptors (20,000 idle ones stopped ``/api/ready`` from answering).
:func:`guarded_protocol` makes a subclass of uvicorn's h11 protocol (the implementation chosen explicitly, so
that uvicorn's ``auto`` cannot pick httptools, which these hooks are not written for) that

* closes any connection that has not sent a complete request head within ``head_timeout`` seconds (10) of
  opening, or of its previous response: what slow clients (and slowloris) cannot stretch;
* closes a connection whose request body is too slow (:meth:`GuardedH11Protocol._body_due`): the first
  ``SMALL_BODY`` bytes (64 KB, the largest body a participant's request may have) must arrive within
  ``body_timeout`` seconds (10) of the head, and a larger body (only an admin upload, a bag of up to 256 MB
  over a slow line, is accepted) must keep flowing, never ``body_idle`` seconds (20) without data; what is
  left of a body after its response must arrive within ``body_timeout``. Time the server itself holds the
  body back (reading paused while the app is busy with what it has, or a ``100 Continue`` not yet sent) is
  not counted. A request still without a response gets a 408 (``Connection: close``), then the connection is
  closed;
* refuses a request head over ``head_max`` bytes (16 KB) with a 431 before the app sees it: h11 buffers at
  most that much of an incomplete head (its ``max_incomplete_event_size``) but does not measure a head that
  arrives complete in one read (up to 256 KB), which :class:`HeadCapped` does;
* refuses a connection from an address that holds ``per_address`` (200) open ones already, websockets
  included, by closing it at once with a reset: nothing is read or written for it and no timer is set, so a
  flood of connections costs an accept each (a 429 would need the request read first, and a closed socket
  with the request unread resets anyway; measured, writing one and waiting for the request let a bystander's
  connection time out during a flood of 19,000). An IPv6 address counts as its /64 (:func:`client_key`). A
  trusted proxy's own address is not capped (it carries everyone); :class:`InFlight` caps its clients
  instead, by their ``X-Forwarded-For``, with a 429 (:class:`asqrl.study.server.BehindProxy`);
* holds at most ``waiting_max`` connections waiting for a request head, from all addresses together: one
  more closes the one that has waited longest. Per-address caps alone let many addresses (112 of them, 200
  idle connections each, reopened as each deadline closed them) take every file descriptor the process had,
  and then nobody was answered; now such a crowd only closes its own oldest, while a real request, whose
  head follows its connection within milliseconds, is gone from the waiting ones long before it is oldest
  (and a keep-alive connection closed so reconnects). The default is a quarter of the process's file limit
  (:func:`waiting_cap`), so idle connections can never take more than that.

Why 200: one participant's browser holds up to 6 connections to the server (its limit per host) and one
websocket; a lab, a school or a mobile carrier's NAT puts tens of participants behind one address. 200 lets 28
such browsers at their worst (far more as they really behave: two or three each) and still keeps one address
to 1 % of the 20,000 descriptors the process has. uvicorn's ``limit_concurrency`` is no help here: once
reached, it answers 503 to everyone.
"""

from __future__ import annotations

import asyncio
import ipaddress

import h11
from uvicorn.protocols.http.h11_impl import STATUS_PHRASES, H11Protocol

HEAD_TIMEOUT = 10.0  # seconds for a request head, from the connection's start or its previous response
BODY_TIMEOUT = 10.0  # seconds for a body's first SMALL_BODY bytes (all of a participant's), from its head
BODY_IDLE = 20.0  # seconds a larger body (an admin upload) may go without data
SMALL_BODY = 64 * 1024  # bytes: asqrl.study.routes.guards.MAX_ANSWER_BODY, the most a participant may send
HEAD_MAX = 16 * 1024  # bytes in a request head (request line and headers)
PER_ADDRESS = 200  # open connections (or, behind a proxy, requests in flight) per client address
RETRY_AFTER = 10  # seconds, in the 429 to a request over the cap behind the proxy


def waiting_cap() -> int:
    """Connections that may wait for a request head at once, from all addresses: a quarter of the process's
    soft limit on open files (5,000 of 20,000), so that whatever waits, three quarters are left for the rest."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return max(64, (soft if soft != resource.RLIM_INFINITY else 65536) // 4)


def client_key(address: str) -> str:
    """The address a client is counted under: itself, except that an IPv6 address counts as its /64 (one
    household or host gets a whole /64, so counting single addresses would count nothing)."""
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        return address
    return str(ipaddress.ip_network(f"{ip}/64", strict=False)) if ip.version == 6 else str(ip)


class InFlight:
    """How many connections (or requests) each client address holds, against a cap. Used from one event loop
    only (uvicorn's), so it needs no lock."""

    def __init__(self, cap: int) -> None:
        self.cap = cap
        self.held: dict[str, int] = {}

    def admit(self, key: str) -> bool:
        """Count one more for ``key``; False (nothing counted) if it holds ``cap`` already."""
        held = self.held.get(key, 0)
        if held >= self.cap:
            return False
        self.held[key] = held + 1
        return True

    def release(self, key: str) -> None:
        held = self.held.get(key, 0) - 1
        if held > 0:
            self.held[key] = held
        else:
            self.held.pop(key, None)


def head_size(event: h11.Request) -> int:
    """The bytes of ``event``'s request line and headers, as sent (give or take whitespace)."""
    return len(event.method) + len(event.target) + 13 + sum(len(name) + len(value) + 4
                                                             for name, value in event.headers.raw_items()) + 2


class HeadCapped(h11.Connection):
    """An h11 server connection that refuses a request head over ``head_max`` bytes, remembers the status
    that its last protocol error asks for (431 for a head too large, h11's own included; 400 otherwise), and
    counts the bytes of the current request's body."""

    def __init__(self, head_max: int) -> None:
        super().__init__(h11.SERVER, max_incomplete_event_size=head_max)
        self.head_max = head_max
        self.error_status = 400
        self.body_bytes = 0

    def next_event(self):  # type: ignore[override]
        try:
            event = super().next_event()
        except h11.RemoteProtocolError as exc:
            self.error_status = exc.error_status_hint
            raise
        if isinstance(event, h11.Request) and head_size(event) > self.head_max:
            self.error_status = 431
            raise h11.RemoteProtocolError("request head too large", error_status_hint=431)
        if isinstance(event, h11.Data):
            self.body_bytes += len(event.data)
        elif isinstance(event, h11.Request):
            self.body_bytes = 0
        return event


def guarded_protocol(head_timeout: float = HEAD_TIMEOUT, per_address: int = PER_ADDRESS,
                     uncapped: str = "", body_timeout: float = BODY_TIMEOUT, body_idle: float = BODY_IDLE,
                     head_max: int = HEAD_MAX, waiting_max: int | None = None) -> type[H11Protocol]:
    """uvicorn's h11 protocol with request-head and body deadlines, a head size cap, a per-address cap and a
    cap on the connections waiting for a head (see the module), for one server: its counts are its own.
    ``uncapped``: the trusted proxies (``--forwarded-allow-ips``' form), whose connections are not capped;
    ``waiting_max``: None for :func:`waiting_cap`."""
    networks = [ipaddress.ip_network(item, strict=False) for item in uncapped.split(",") if item]
    counts = InFlight(per_address)
    heads: dict[H11Protocol, None] = {}  # the connections waiting for a head, the longest waiting first
    most_waiting = waiting_cap() if waiting_max is None else waiting_max

    def capped(host: str) -> bool:
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return True
        return not any(ip in network for network in networks)

    class GuardedH11Protocol(H11Protocol):
        """H11Protocol with deadlines for each request head and body, a cap on a head's size and a cap on
        connections per address."""

        head_timeout: float
        body_timeout: float
        body_idle: float
        head_max: int
        per_address: int
        _key: str | None = None  # the address counted for this connection (None: not counted)
        _head_timer: asyncio.TimerHandle | None = None
        _body_timer: asyncio.TimerHandle | None = None
        _body_start = 0.0  # loop time the body's clock started: its head, or the server's last hold on it
        _body_seen = 0.0  # loop time body data last arrived
        _body_after: float | None = None  # loop time its response completed, while the body is still coming

        conn: HeadCapped

        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self.conn = HeadCapped(head_max)

        def connection_made(self, transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            host = self.client[0] if self.client else ""
            if capped(host):
                key = client_key(host)
                if not counts.admit(key):  # refused at once, with a reset: nothing read, nothing written, no timer
                    transport.abort()
                    return
                self._key = key
            self._watch_head()

        def connection_lost(self, exc: Exception | None) -> None:
            self._stop_head_timer()
            self._stop_body_timer()
            self._release()
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            before = self.conn.body_bytes
            super().data_received(data)
            if self.conn.body_bytes != before:
                self._body_seen = self.loop.time()
            self._watch_head()
            self._watch_body()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if self._body_timer is not None and self.conn.their_state is h11.SEND_BODY:
                self._body_after = self.loop.time()  # the rest of the body: within body_timeout from now
                self._body_timer.cancel()
                self._body_timer = self.loop.call_at(self._body_after + body_timeout, self._check_body)
            self._watch_head()
            self._watch_body()

        def send_400_response(self, msg: str) -> None:
            """uvicorn's answer to an invalid request, with the status h11 or :class:`HeadCapped` asks for
            (a 431 for a head too large)."""
            status = getattr(self.conn, "error_status", 400)
            if status == 400:
                return super().send_400_response(msg)
            self._refuse(status, "Request head too large." if status == 431 else msg)

        def handle_websocket_upgrade(self, event: h11.Request) -> None:
            """The websocket protocol takes the connection over: it releases the address's slot when it ends."""
            self._stop_head_timer()
            super().handle_websocket_upgrade(event)
            websocket = self.transport.get_protocol()
            release, self._key, lost = self._key, None, websocket.connection_lost
            if release is not None:
                def connection_lost(exc: Exception | None) -> None:
                    counts.release(release)
                    lost(exc)

                websocket.connection_lost = connection_lost

        def _release(self) -> None:
            if self._key is not None:
                counts.release(self._key)
                self._key = None

        def _watch_head(self) -> None:
            """A deadline while the connection waits for a request head (h11's IDLE), none otherwise."""
            waiting = self.conn.their_state is h11.IDLE and not self.transport.is_closing() \
                and self.transport.get_protocol() is self
            if waiting and self._head_timer is None:
                self._head_timer = self.loop.call_later(head_timeout, self._head_too_slow)
                heads[self] = None
                while len(heads) > most_waiting:  # the one that has waited longest makes room
                    oldest = next(iter(heads))
                    oldest._stop_head_timer()
                    oldest.transport.close()
            elif not waiting:
                self._stop_head_timer()

        def _stop_head_timer(self) -> None:
            heads.pop(self, None)
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _head_too_slow(self) -> None:
            self._head_timer = None
            heads.pop(self, None)
            if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
                self.transport.close()

        def _receiving(self) -> bool:
            return self.conn.their_state is h11.SEND_BODY and not self.transport.is_closing() \
                and self.transport.get_protocol() is self

        def _watch_body(self) -> None:
            """A deadline while a request body comes in (h11's SEND_BODY), none otherwise."""
            receiving = self._receiving()
            if receiving and self._body_timer is None:
                now = self.loop.time()
                self._body_start = self._body_seen = now
                self._body_after = None
                self._body_timer = self.loop.call_at(now + body_timeout, self._check_body)
            elif not receiving:
                self._stop_body_timer()

        def _stop_body_timer(self) -> None:
            if self._body_timer is not None:
                self._body_timer.cancel()
                self._body_timer = None

        def _held(self) -> bool:
            """Whether the server, not the client, holds the body back: reading paused (the app has not taken
            what came), or a ``100 Continue`` the client waits for not sent yet."""
            cycle = self.cycle
            waiting = cycle is not None and cycle.waiting_for_100_continue and not cycle.response_started
            return self._body_after is None and (self.flow.read_paused or waiting)

        def _body_due(self) -> float:
            """When the body is too slow: ``body_timeout`` after its response for what is left after one,
            ``body_timeout`` after its head while at most ``SMALL_BODY`` bytes have come, else ``body_idle``
            after its last data."""
            if self._body_after is not None:
                return self._body_after + body_timeout
            if self.conn.body_bytes <= SMALL_BODY:
                return self._body_start + body_timeout
            return self._body_seen + body_idle

        def _check_body(self) -> None:
            self._body_timer = None
            if not self._receiving():
                return
            now = self.loop.time()
            if self._held():
                self._body_start = self._body_seen = now
            due = self._body_due()
            if now < due - 0.005:  # (a timer may fire a clock tick early)
                self._body_timer = self.loop.call_at(due, self._check_body)
            else:
                self._body_too_slow()

        def _body_too_slow(self) -> None:
            """A 408 if the request has no response yet (the app sees a disconnect), then close."""
            cycle = self.cycle
            if cycle is not None and not cycle.response_started:
                cycle.disconnected = True  # what the app sends from now on goes nowhere
                cycle.message_event.set()
                self._refuse(408, "The request body was too slow.")
            else:
                self.transport.close()

        def _refuse(self, status: int, msg: str) -> None:
            """Answer ``status`` with ``msg`` and close the connection."""
            try:
                output = self.conn.send(h11.Response(status_code=status, reason=STATUS_PHRASES[status], headers=[
                    (b"content-type", b"text/plain; charset=utf-8"), (b"connection", b"close")]))
                output += self.conn.send(h11.Data(data=msg.encode("ascii")))
                output += self.conn.send(h11.EndOfMessage())
                self.transport.write(output)
            except h11.LocalProtocolError:  # a response begun already: nothing more can be said
                pass
            self.transport.close()

    GuardedH11Protocol.head_timeout, GuardedH11Protocol.per_address = head_timeout, per_address
    GuardedH11Protocol.body_timeout, GuardedH11Protocol.body_idle = body_timeout, body_idle
    GuardedH11Protocol.head_max = head_max
    return GuardedH11Protocol
