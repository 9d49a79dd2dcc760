"""The study server's connections bounded: a deadline for each request head, and a cap per client address.

uvicorn 0.58 closes a keep-alive connection that sends nothing for ``timeout_keep_alive``, but a connection that
never completes its request head (nothing sent, or one byte at a time) stays open for ever, and one client can
open as many as the process has file descriptors (20,000 idle ones stopped ``/api/ready`` from answering).
:func:`guarded_protocol` makes a subclass of uvicorn's h11 protocol (the implementation chosen explicitly, so
that uvicorn's ``auto`` cannot pick httptools, which these hooks are not written for) that

* closes any connection that has not sent a complete request head within ``head_timeout`` seconds (10) of
  opening, or of its previous response: what slow clients (and slowloris) cannot stretch;
* refuses a connection from an address that holds ``per_address`` (200) open ones already, websockets
  included, by closing it at once with a reset: nothing is read or written for it and no timer is set, so a
  flood of connections costs an accept each (a 429 would need the request read first, and a closed socket
  with the request unread resets anyway; measured, writing one and waiting for the request let a bystander's
  connection time out during a flood of 19,000). An IPv6 address counts as its /64 (:func:`client_key`). A
  trusted proxy's own address is not capped (it carries everyone); :class:`InFlight` caps its clients
  instead, by their ``X-Forwarded-For``, with a 429 (:class:`asqrl.study.server.BehindProxy`).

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
from uvicorn.protocols.http.h11_impl import H11Protocol

HEAD_TIMEOUT = 10.0  # seconds for a request head, from the connection's start or its previous response
PER_ADDRESS = 200  # open connections (or, behind a proxy, requests in flight) per client address
RETRY_AFTER = 10  # seconds, in the 429 to a request over the cap behind the proxy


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


def guarded_protocol(head_timeout: float = HEAD_TIMEOUT, per_address: int = PER_ADDRESS,
                     uncapped: str = "") -> type[H11Protocol]:
    """uvicorn's h11 protocol with a request-head deadline and a per-address cap (see the module), for one
    server: its counts are its own. ``uncapped``: the trusted proxies (``--forwarded-allow-ips``' form), whose
    connections are not capped."""
    networks = [ipaddress.ip_network(item, strict=False) for item in uncapped.split(",") if item]
    counts = InFlight(per_address)

    def capped(host: str) -> bool:
        try:
            ip = ipaddress.ip_address(host)
        except ValueError:
            return True
        return not any(ip in network for network in networks)

    class GuardedH11Protocol(H11Protocol):
        """H11Protocol with a deadline for each request head and a cap on connections per address."""

        head_timeout: float
        per_address: int
        _key: str | None = None  # the address counted for this connection (None: not counted)
        _head_timer: asyncio.TimerHandle | None = None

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
            self._release()
            super().connection_lost(exc)

        def data_received(self, data: bytes) -> None:
            super().data_received(data)
            self._watch_head()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            self._watch_head()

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
            elif not waiting:
                self._stop_head_timer()

        def _stop_head_timer(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _head_too_slow(self) -> None:
            self._head_timer = None
            if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
                self.transport.close()

    GuardedH11Protocol.head_timeout, GuardedH11Protocol.per_address = head_timeout, per_address
    return GuardedH11Protocol
