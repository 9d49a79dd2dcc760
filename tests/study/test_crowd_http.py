"""The study's HTTP under a crowd and under attack (issue 31): the admin token before any body, participants found
by an indexed hash, a deadline for request heads, connections capped per address, joining rate-limited, events
bounded. Sockets are real and only ever on loopback (127.0.0.1, and 127.0.0.2 as a second client address)."""

import socket
import sqlite3
import time
import tomllib

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

from asqrl.errors import AsqError  # noqa: E402
from asqrl.study.protocol import Step, default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import _uvicorn_options, create_app, running  # noqa: E402
from asqrl.study.store import MIGRATIONS, SCHEMA_VERSION, Store  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
PROLIFIC_ID = "5f0c3a9e1b2d4c6e8f0a1b2c"


@pytest.fixture(scope="module")
def arm():
    from asqrl.envs import get_environment

    return get_environment("franka", pairs=60).arm


def make_app(tmp_path, arm, text: str | None = None):
    """The study app without an environment or 3D view: what the HTTP layer needs."""
    text = text or default_protocol()
    store = Store(tmp_path / "study.sqlite")
    return create_app(parse_protocol(tomllib.loads(text)), store, arm, "admin-secret", text), store


def connect(url: str, source: str = "127.0.0.1") -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=5, source_address=(source, 0))
    return sock


def read_all(sock: socket.socket, seconds: float = 5.0) -> bytes:
    """Everything the server sends until it closes the connection (or ``seconds`` pass: then a TimeoutError)."""
    sock.settimeout(seconds)
    out = b""
    while chunk := sock.recv(65536):
        out += chunk
    return out


def ask(url: str, path: str = "/api/ready", source: str = "127.0.0.1", headers: str = "") -> bytes:
    with connect(url, source) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: study\r\nConnection: close\r\n{headers}\r\n".encode())
        return read_all(sock)


# -- the admin token before any body -------------------------------------------------------------------------------

def test_an_unauthenticated_admin_body_is_refused_before_it_is_sent(tmp_path, arm):
    """The head of an 8 MB JSON POST to an admin endpoint, no token and no body: the 401 comes at once and the
    connection is closed (nothing waits for, reads or parses the body), with a root_path too (the proxy strips
    the prefix; uvicorn puts it back in the ASGI path); with the token the server does wait for the body."""
    app, store = make_app(tmp_path, arm)
    head = ("POST /api/admin/participants/1/demonstration HTTP/1.1\r\nHost: study\r\n"
            "Content-Type: application/json\r\nContent-Length: 8000000\r\n{token}\r\n")
    try:
        for prefix in ("", "/asq"):
            with running(app, root_path=prefix) as url:
                for token in ("", "X-Admin-Token: wrong\r\n"):
                    with connect(url) as sock:
                        started = time.monotonic()
                        sock.sendall(head.format(token=token).encode())
                        reply = read_all(sock, 3.0)  # on the base commit: no reply, the server waits for 8 MB
                        assert reply.startswith(b"HTTP/1.1 401") and b"X-Admin-Token" in reply, reply[:200]
                        assert b"connection: close" in reply.lower() and time.monotonic() - started < 2
                with connect(url) as sock:  # the experimenter's own request: its body is awaited, not refused
                    sock.sendall(head.format(token="X-Admin-Token: admin-secret\r\n").encode())
                    sock.settimeout(0.5)
                    with pytest.raises(TimeoutError):
                        sock.recv(100)
    finally:
        store.close()
    client = TestClient(app)
    assert client.get("/api/admin/participants").status_code == 401
    assert client.get("/api/admin/participants", headers=ADMIN).status_code == 200
    assert client.get("/api/ready").status_code == 200  # nothing outside /api/admin/ asks for the admin token


# -- participants found by an indexed hash -------------------------------------------------------------------------

def version_4_database(path, participants: int) -> list[str]:
    """A study database as version 4 left it (no token hash), with ``participants`` rows; their tokens."""
    db = sqlite3.connect(path, isolation_level=None)
    for version in range(1, 5):
        for statement in MIGRATIONS[version]:
            db.execute(statement)
    tokens = [f"token-{i:06d}-{'x' * 20}" for i in range(participants)]
    db.execute("BEGIN")
    db.executemany("INSERT INTO participants (token, conditions, created) VALUES (?, '[]', 0)",
                   [(t,) for t in tokens])
    db.execute("INSERT INTO events (participant, created, condition, task, demo, event, detail) "
               "VALUES (1, 5.0, '', '', 0, 'screen', 'consent')")
    db.execute("COMMIT")
    db.execute("PRAGMA user_version=4")
    db.close()
    return tokens


def lookup_steps(store: Store, token: str) -> tuple[int, object]:
    """SQLite's virtual-machine steps (rows read and compared) that finding ``token`` takes, and what it found."""
    reader = store._reader()  # participant_by_token reads through this thread's connection
    steps = [0]

    def count() -> int:
        steps[0] += 1
        return 0

    reader.set_progress_handler(count, 1)
    try:
        found = store.participant_by_token(token)
    finally:
        reader.set_progress_handler(None, 1)
    return steps[0], found


def test_a_participant_costs_as_much_to_find_among_100000_as_among_10(tmp_path):
    """Version 4 databases of 10 and 100,000 participants migrate (each token's hash backfilled, indexed); then
    a lookup reads as few rows in either, hit or miss (on the base commit it read every row: 188 ms a request at
    100,000), and each still finds the right participant."""
    costs = {}
    for n in (10, 100_000):
        path = tmp_path / f"study-{n}.sqlite"
        tokens = version_4_database(path, n)
        store = Store(path)
        try:
            hit, found = lookup_steps(store, tokens[n // 2])
            assert found == (n // 2 + 1, ())
            miss, nobody = lookup_steps(store, "no-such-token-" + "y" * 18)
            assert nobody is None and lookup_steps(store, tokens[0][:-1])[1] is None
            costs[n] = (hit, miss)
            assert store.participants()[0]["token"] == tokens[0]  # the experimenter's page still shows the token
        finally:
            store.close()
    (hit10, miss10), (hit100k, miss100k) = costs[10], costs[100_000]
    assert hit100k <= 2 * hit10 + 50 and miss100k <= 2 * miss10 + 50, costs  # base: 500,083 steps at 100,000


def test_a_version_4_database_migrates_and_its_tokens_and_events_still_work(tmp_path):
    path = tmp_path / "study.sqlite"
    tokens = version_4_database(path, 3)
    store = Store(path)
    try:
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION >= 5
        plan = " ".join(str(r) for r in store.db.execute(
            "EXPLAIN QUERY PLAN SELECT number FROM participants WHERE token_sha256 = ?", ("x",)))
        assert "participants_token_sha256" in plan
        assert store.participant_by_token(tokens[2]) == (3, ())
        new = store.rotate_token(3)
        assert store.participant_by_token(tokens[2]) is None and store.participant_by_token(new) == (3, ())
        number, fresh = store.add_participant()
        assert store.participant_by_token(fresh) == (number, ())
        joined = store.join("ext-1", "", "", "", True)
        assert store.participant_by_token(joined["token"]) == (joined["participant"], ())
        assert store.events() == [{"participant": 1, "time": 5.0, "condition": "", "task": "", "demo": 0,
                                   "event": "screen", "detail": "consent", "count": 1, "last": 5.0}]
    finally:
        store.close()
    old = sqlite3.connect(tmp_path / "study.sqlite.v4.bak")
    assert old.execute("PRAGMA user_version").fetchone()[0] == 4  # the copy aside before migrating
    old.close()


# -- a deadline for request heads, a cap per address ---------------------------------------------------------------

def test_a_connection_that_sends_no_complete_head_is_closed_after_the_timeout(tmp_path, arm):
    """With a 0.5 s deadline: a connection that sends nothing, and one that sends its head a byte every 0.1 s,
    are both closed after about 0.5 s; a complete request is answered, and on a kept-alive connection the next
    head has its own deadline. The default is 10 s."""
    app, store = make_app(tmp_path, arm)
    try:
        with running(app, head_timeout=0.5) as url:
            with connect(url) as idle:
                started = time.monotonic()
                assert read_all(idle, 5.0) == b""  # closed by the server (on the base commit: open for ever)
                assert 0.4 < time.monotonic() - started < 3
            with connect(url) as slow:
                started, closed = time.monotonic(), False
                for byte in b"GET /api/ready HTTP/1.1\r\nHost: study\r\nX-Slow: " + b"y" * 200:
                    try:
                        slow.sendall(bytes([byte]))
                        slow.settimeout(0.1)
                        if slow.recv(1) == b"":
                            closed = True
                            break
                    except TimeoutError:
                        continue
                    except OSError:
                        closed = True
                        break
                assert closed and time.monotonic() - started < 3
            assert ask(url).startswith(b"HTTP/1.1 200")
            with connect(url) as kept:
                started = time.monotonic()
                kept.sendall(b"GET /api/ready HTTP/1.1\r\nHost: study\r\n\r\n")  # kept alive after it
                assert read_all(kept, 4.0).startswith(b"HTTP/1.1 200")  # then closed: no next head in 0.5 s
                assert time.monotonic() - started < 3  # (uvicorn's own keep-alive timeout is 5 s)
    finally:
        store.close()
    protocol = _uvicorn_options(app)[1]["http"]
    assert protocol.head_timeout == 10 and protocol.per_address == 200


def quick_bodies(monkeypatch, body_timeout: float = 0.5, body_idle: float = 0.5) -> None:
    """Make :func:`running` serve with short body deadlines (its own arguments do not reach them)."""
    import functools

    from asqrl.study import server

    monkeypatch.setattr(server, "_uvicorn_options", functools.partial(
        _uvicorn_options, body_timeout=body_timeout, body_idle=body_idle))


def closed_within(sock: socket.socket, seconds: float) -> bytes:
    """What the server sends until it closes ``sock``, which must happen within ``seconds``."""
    started = time.monotonic()
    reply = read_all(sock, seconds)
    assert time.monotonic() - started < seconds
    return reply


def test_a_participant_body_that_trickles_is_closed_after_the_timeout(tmp_path, arm, monkeypatch):
    """With a 0.5 s body deadline: a participant's 60-byte JSON body sent a byte every 0.1 s gets a 408 and is
    closed after about 0.5 s (before: open as long as the bytes keep coming), while another connection's request
    is answered meanwhile; a body sent at once is not affected. The defaults are 10 s, 20 s and 16 KB."""
    quick_bodies(monkeypatch)
    app, store = make_app(tmp_path, arm)
    body = b'{"token": "' + b"x" * 40 + b'", "n": 1}'
    head = (f"POST /api/session HTTP/1.1\r\nHost: study\r\nConnection: close\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n").encode()
    try:
        with running(app, head_timeout=30) as url:
            with connect(url) as slow:
                slow.sendall(head)
                started, reply = time.monotonic(), b""
                slow.settimeout(0.1)
                for byte in body:
                    try:
                        slow.sendall(bytes([byte]))
                        if chunk := slow.recv(65536):
                            reply += chunk
                            continue
                        break  # closed
                    except TimeoutError:
                        assert ask(url).startswith(b"HTTP/1.1 200")  # another connection is served meanwhile
                        continue
                    except OSError:
                        break
                reply += read_all(slow, 3.0)
                took = time.monotonic() - started
                assert reply.startswith(b"HTTP/1.1 408") and b"connection: close" in reply.lower(), reply[:200]
                assert 0.4 < took < 3, took
            with connect(url) as whole:  # the same request sent at once: answered (whatever the app says)
                whole.sendall(head + body)
                assert not read_all(whole, 5.0).startswith(b"HTTP/1.1 408")
    finally:
        store.close()
    protocol = _uvicorn_options(app)[1]["http"]
    assert (protocol.body_timeout, protocol.body_idle, protocol.head_max) == (10, 20, 16 * 1024)
    from asqrl.study.connections import SMALL_BODY
    from asqrl.study.routes.guards import MAX_ANSWER_BODY

    assert SMALL_BODY == MAX_ANSWER_BODY


def test_an_admin_upload_that_keeps_flowing_is_not_cut(tmp_path, arm, monkeypatch):
    """Deadlines of 0.5 s: an admin's 1 MB body, 70 KB at once and then 2 KB every 0.1 s, is still open after
    2 s (four times the deadline); once it stops, it is closed about 0.5 s later."""
    quick_bodies(monkeypatch)
    app, store = make_app(tmp_path, arm)
    head = (b"POST /api/admin/participants/1/demonstration HTTP/1.1\r\nHost: study\r\nX-Admin-Token: "
            b"admin-secret\r\nContent-Type: application/json\r\nContent-Length: 1000000\r\n\r\n")
    try:
        with running(app, head_timeout=30) as url:
            with connect(url) as upload:
                upload.sendall(head + b"[" + b" " * 70_000)
                started = time.monotonic()
                while time.monotonic() - started < 2.0:
                    time.sleep(0.1)
                    upload.sendall(b" " * 2000)  # a reset or a broken pipe here: cut while flowing
                upload.settimeout(0.05)
                with pytest.raises(TimeoutError):
                    upload.recv(100)  # nothing said, nothing closed
                reply = closed_within(upload, 3.0)  # stopped: no data for 0.5 s
                assert reply.startswith(b"HTTP/1.1 408"), reply[:200]
    finally:
        store.close()


def test_a_request_head_over_16_kb_is_refused(tmp_path, arm):
    """A 100 KB header sent at once is a 431 and the connection closed, before the app sees it (before: it was
    answered); an incomplete head sent a kilobyte at a time is a 431 once it is over 16 KB; a 15 KB head is
    still served."""
    app, store = make_app(tmp_path, arm)
    big = "X-Big: " + "y" * 100_000 + "\r\n"
    try:
        with running(app) as url:
            assert ask(url, headers=big).startswith(b"HTTP/1.1 431")
            with connect(url) as sock:  # an incomplete head: refused once over 16 KB, not buffered on
                data = f"GET /api/ready HTTP/1.1\r\nHost: study\r\n{big}".encode()
                for i in range(0, 17_000, 1000):
                    sock.sendall(data[i:i + 1000])
                    time.sleep(0.01)
                assert closed_within(sock, 3.0).startswith(b"HTTP/1.1 431")
            assert ask(url, headers="X-Big: " + "y" * 15_000 + "\r\n").startswith(b"HTTP/1.1 200")
    finally:
        store.close()


def refused(url: str) -> bool:
    """Whether a request from 127.0.0.1 gets no answer at all: the connection reset or closed at once."""
    try:
        return ask(url) == b""
    except ConnectionError:
        return True


def wait_for(check, seconds: float = 5.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if check():
            return True
        time.sleep(0.05)
    return False


def test_connections_are_capped_per_address_and_another_address_is_still_served(tmp_path, arm):
    """Cap 3: three idle connections from 127.0.0.1 hold its slots, a fourth is refused (closed at once, no
    answer) while 127.0.0.2 is answered; a websocket's slot is given back when it closes, and so is an idle
    one's."""
    app, store = make_app(tmp_path, arm)
    try:
        with running(app, per_address=3, head_timeout=30) as url:
            for _ in range(4):  # websockets (refused by the app: no such view) hold a slot only while open
                with connect(url) as ws:
                    ws.sendall(b"GET /arm/nokey HTTP/1.1\r\nHost: study\r\nUpgrade: websocket\r\n"
                               b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                               b"Sec-WebSocket-Version: 13\r\n\r\n")
                    ws.settimeout(5)
                    assert ws.recv(100).startswith(b"HTTP/1.1 403")
            time.sleep(0.2)
            held = [connect(url) for _ in range(3)]
            try:
                assert wait_for(lambda: ask(url, source="127.0.0.2").startswith(b"HTTP/1.1 200"))
                assert refused(url)
                held.pop().close()
                assert wait_for(lambda: ask(url).startswith(b"HTTP/1.1 200"))
            finally:
                for sock in held:
                    sock.close()
    finally:
        store.close()


def test_behind_the_proxy_the_cap_counts_the_forwarded_address(tmp_path, arm):
    """127.0.0.1 is the trusted proxy: its own connections are not capped, each forwarded client's requests in
    flight are (cap 2); a third request of one client is a 429 while another client is answered."""
    app, store = make_app(tmp_path, arm)
    slow = ("POST /api/admin/participants/1/demonstration HTTP/1.1\r\nHost: study\r\nX-Admin-Token: admin-secret"
            "\r\nX-Forwarded-For: 203.0.113.7\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n")
    try:
        with running(app, forwarded_allow_ips="127.0.0.1", per_address=2, head_timeout=30) as url:
            held = [connect(url) for _ in range(2)]
            try:
                for sock in held:
                    sock.sendall(slow.encode())  # in flight: the app waits for the body
                time.sleep(0.3)
                refused = ask(url, headers="X-Forwarded-For: 203.0.113.7\r\n")
                assert refused.startswith(b"HTTP/1.1 429") and b"retry-after: 10" in refused.lower(), refused
                assert ask(url, headers="X-Forwarded-For: 203.0.113.8\r\n").startswith(b"HTTP/1.1 200")
                assert ask(url).startswith(b"HTTP/1.1 200")  # the fourth connection from the proxy: not capped
            finally:
                for sock in held:
                    sock.close()
            assert wait_for(lambda: ask(url, headers="X-Forwarded-For: 203.0.113.7\r\n").startswith(b"HTTP/1.1 200"))
    finally:
        store.close()


def test_idle_connections_from_many_addresses_close_their_own_oldest_and_a_request_is_still_answered(
        tmp_path, arm, monkeypatch):
    """Cap 8 on connections waiting for a head (the default is a quarter of the file limit): 30 idle ones from
    ten addresses, each under its own cap, leave 8 open, the newest, and a request from yet another address is
    answered; each closed connection was among the oldest."""
    import asqrl.study.connections as connections

    monkeypatch.setattr(connections, "waiting_cap", lambda: 8)
    app, store = make_app(tmp_path, arm)
    try:
        with running(app, per_address=5, head_timeout=30) as url:
            idle = [connect(url, f"127.0.3.{1 + k % 10}") for k in range(30)]
            try:
                time.sleep(0.5)
                for sock in idle:
                    sock.setblocking(False)
                closed = []
                for k, sock in enumerate(idle):
                    try:
                        closed.append(sock.recv(1) == b"")
                    except BlockingIOError:
                        closed.append(False)  # still open: nothing to read
                    except ConnectionError:
                        closed.append(True)
                assert closed == [True] * 22 + [False] * 8, closed
                assert ask(url, source="127.0.0.2").startswith(b"HTTP/1.1 200")
            finally:
                for sock in idle:
                    sock.close()
    finally:
        store.close()
    monkeypatch.undo()
    import resource

    soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    assert connections.waiting_cap() <= soft / 2  # idle connections alone can never take every file descriptor


# -- joining rate-limited, the ID's format -------------------------------------------------------------------------

def recruiting(**settings) -> str:
    text = default_protocol("prolific")
    for key, value in settings.items():
        text = text.replace(f"\n{key} = ", f"\n{key} = {value}  # was ")
    return text


def test_joining_is_rate_limited_per_address_and_per_study(tmp_path, arm):
    """3 a minute per address, 5 for the study: the fourth new participant from one address is a 429 with
    Retry-After (nothing stored) while another address joins; resuming is not counted; the study's last join
    (its reserve) is kept for an address's first; the sixth new participant of the study is refused from any
    address."""
    app, store = make_app(tmp_path, arm, recruiting(joins_per_minute_per_address=3, joins_per_minute=5))
    try:
        one, two, three, four = (TestClient(app, client=(f"198.51.100.{i}", 5000)) for i in (1, 2, 3, 4))
        ids = iter(f"{i:024x}" for i in range(100))
        first = one.post(f"/api/join?PROLIFIC_PID={next(ids)}").json()
        for _ in range(2):
            assert one.post(f"/api/join?PROLIFIC_PID={next(ids)}").status_code == 200
        over = one.post(f"/api/join?PROLIFIC_PID={next(ids)}")
        assert over.status_code == 429 and 1 <= int(over.headers["Retry-After"]) <= 20, over.headers
        assert "try again in" in over.json()["detail"] and len(store.participants()) == 3
        resumed = one.post(f"/api/join?PROLIFIC_PID={first['external_id']}", headers={"X-Token": first["token"]})
        assert resumed.status_code == 200 and resumed.json()["resumed"]  # the same browser again: not a join
        assert two.post(f"/api/join?PROLIFIC_PID={next(ids)}").status_code == 200
        kept = two.post(f"/api/join?PROLIFIC_PID={next(ids)}")  # the study's last join: for a first one only
        assert kept.status_code == 429 and int(kept.headers["Retry-After"]) >= 1
        assert three.post(f"/api/join?PROLIFIC_PID={next(ids)}").status_code == 200
        assert four.post(f"/api/join?PROLIFIC_PID={next(ids)}").status_code == 429  # the study's 5 are used
        assert len(store.participants()) == 5
    finally:
        store.close()


def test_a_connection_whose_handler_never_ends_does_not_hold_the_servers_exit():
    """uvicorn waits for every open connection before it exits, by default for ever: in the fourth attack trial a
    SIGTERM during a flood of the 3D view left the server running 25 s and more. The study's server gives them
    SHUTDOWN_GRACE, then cancels them."""
    import asyncio
    import threading

    import uvicorn
    import websockets.sync.client
    from fastapi import FastAPI, WebSocket

    from asqrl.study.server import SHUTDOWN_GRACE, _uvicorn_options

    app = FastAPI()

    @app.websocket("/stuck")
    async def stuck(socket: WebSocket) -> None:
        await socket.accept()
        await asyncio.Event().wait()  # never ends, whatever the client or the server does

    app, options = _uvicorn_options(app, "", "", 10.0, 200)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, **options))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    tab = websockets.sync.client.connect(f"ws://127.0.0.1:{port}/stuck", close_timeout=0.1)
    try:
        server.should_exit = True  # what SIGTERM sets
        began = time.monotonic()
        thread.join(timeout=SHUTDOWN_GRACE + 5)
        assert not thread.is_alive(), "the server still waits for the connection"
        assert time.monotonic() - began < SHUTDOWN_GRACE + 2
    finally:
        server.force_exit = True
        tab.close()
        thread.join(timeout=5)


def test_addresses_joining_as_fast_as_they_may_leave_a_reserve_for_people_arriving():
    """Forty addresses, each taking joins as fast as its own bucket allows, took every join of the study's (the
    fourth attack trial: none of twelve people arriving meanwhile got in). They now take only what is above the
    reserve, and people arriving from addresses of their own join."""
    from asqrl.study.recruitment import RESERVE, JoinRate

    rate = JoinRate(per_address=10, overall=300)
    taken = sum(rate.take(f"bot-{k}") == 0.0 for _ in range(10) for k in range(40))
    assert taken == 300 - int(RESERVE * 300)  # 200 of 400 asked: a first join each, then down to the reserve
    waits = [rate.take(f"bot-{k}") for k in range(40)]
    assert all(w > 0 for w in waits)
    arrived = [rate.take(f"person-{k}") for k in range(12)]
    assert arrived == [0.0] * 12


def test_joining_checks_the_ids_format_and_the_settings_are_checked(tmp_path, arm):
    app, store = make_app(tmp_path, arm, recruiting())  # the Prolific template: id_format = "prolific"
    try:
        client = TestClient(app)
        bad = client.post("/api/join?PROLIFIC_PID=bot1")
        assert bad.status_code == 422 and "PROLIFIC_PID" in bad.json()["detail"] and not store.participants()
        assert client.post(f"/api/join?PROLIFIC_PID={PROLIFIC_ID}").status_code == 200
    finally:
        store.close()
    (tmp_path / "regex").mkdir()
    app, store = make_app(tmp_path / "regex", arm, recruiting(id_format='"lab-[0-9]{3}"'))
    try:
        client = TestClient(app)
        assert client.post("/api/join?PROLIFIC_PID=lab-001").status_code == 200
        assert client.post("/api/join?PROLIFIC_PID=lab-0012").status_code == 422
    finally:
        store.close()
    for key, value, says in [("joins_per_minute", "0", "joins_per_minute must be a whole number"),
                             ("joins_per_minute_per_address", '"ten"', "joins_per_minute_per_address must be"),
                             ("joins_per_minute", "true", "joins_per_minute must be"),
                             ("id_format", '"[0-9"', "id_format is not a regular expression"),
                             ("id_format", "3", "id_format must be")]:
        with pytest.raises(AsqError, match=says) as error:
            parse_protocol(tomllib.loads(recruiting(**{key: value})))
        assert "\n" not in str(error.value)
    defaults = parse_protocol(tomllib.loads(default_protocol("prolific"))).recruitment
    assert (defaults.joins_per_minute_per_address, defaults.joins_per_minute) == (10, 300)


# -- events bounded ------------------------------------------------------------------------------------------------

def test_repeated_events_are_kept_once_with_a_count(tmp_path, monkeypatch):
    """1,000 of the same event: one row, count 1,000; two events alternating, or one event with ever-new details:
    at most 30 rows of each a minute, every occurrence counted; a repeat a minute later, or another screen, is
    a row of its own; distinct events stay in their order."""
    import asqrl.study.store as store_module

    store = Store(tmp_path / "study.sqlite")
    store.db.execute("PRAGMA synchronous=OFF")  # 2,200 commits: what is kept is the question here, not the fsyncs
    a, _ = store.add_participant()
    b, _ = store.add_participant()
    screen = Step("demonstration", 1, "Rollout", "laptop", 1)
    clock = [1000.0]
    monkeypatch.setattr(store_module.time, "time", lambda: clock[0])
    try:
        for _ in range(1000):
            clock[0] += 0.006
            store.log(a, screen, "camera reset")
        for i in range(1000):
            clock[0] += 0.006
            store.log(b, screen, "record" if i % 2 else "redo")
        rows = store.events()
        assert [(r["participant"], r["event"], r["count"]) for r in rows[:1]] == [(a, "camera reset", 1000)]
        assert rows[0]["last"] - rows[0]["time"] == pytest.approx(999 * 0.006)
        of_b = [r for r in rows if r["participant"] == b]
        assert len(of_b) <= 60 and sum(r["count"] for r in of_b) == 1000
        before = len(store.events())
        for i in range(200):
            store.log(a, screen, "stop", f"{i / 10:.1f} s")
        stops = [r for r in store.events() if r["event"] == "stop"]
        assert len(stops) == 30 and sum(r["count"] for r in stops) == 200 and stops[0]["detail"] == "0.0 s"
        clock[0] += 61
        store.log(a, screen, "camera reset")
        store.log(a, Step("demonstration", 1, "Rollout", "laptop", 2), "camera reset")
        store.log(a, screen, "grab")
        store.log(a, screen, "release")
        tail = [(r["event"], r["demo"], r["count"]) for r in store.events()[before + 30:]]
        assert tail == [("camera reset", 1, 1), ("camera reset", 2, 1), ("grab", 1, 1), ("release", 1, 1)]
    finally:
        store.close()


def test_a_thousand_camera_resets_write_a_handful_of_rows(tmp_path):
    """1,000 POST /api/arm/view (the page's Reset view) through a live server with the 3D arm: one event row
    counting 1,000 (on the base commit: 1,000 rows); events.csv says so."""
    import csv

    import httpx

    from asqrl.study.export import export
    from study_helpers import live_study

    with live_study(tmp_path) as (url, view, store, env):
        with store.lock:
            store.db.execute("PRAGMA synchronous=OFF")  # a thousand commits on the base commit: no fsync for each
        info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
        h = {"X-Token": info["token"], "X-Tab": "t"}
        with httpx.Client(base_url=url, headers=h) as client:
            assert client.post("/api/arm").status_code == 200
            for _ in range(1000):
                assert client.post("/api/arm/view").status_code == 200
        resets = [e for e in store.events() if e["event"] == "camera reset"]
        assert len(resets) <= 3 and sum(e["count"] for e in resets) == 1000
        export(store, tmp_path / "out")
        rows = list(csv.DictReader(open(tmp_path / "out" / "events.csv", encoding="utf-8")))
        assert len(rows) < 10 and {"count", "last"} <= set(rows[0])
        assert sum(int(r["count"]) for r in rows if r["event"] == "camera reset") == 1000


def test_the_screens_and_explanations_a_step_shows_are_never_folded(tmp_path):
    """A screen shown is logged once per step, and so is what it explains: a fast participant (a simulated one at
    no pauses) shows 40 screens in a few seconds, and every one of them keeps its row, its trace included, where
    the flood rule folds an event past 30 rows a minute (a folded screen let the next screen's trace join the
    last one's: test_visual_askfirst's five conditions lost 3 of 15 traces)."""
    from asqrl.study.session import EXPLANATION_EVENT

    store = Store(tmp_path / "study.sqlite")
    number, _ = store.add_participant()
    for k in range(40):
        step = Step("demonstration", 1, "Visual", "laptop", 1 + k % 2)
        store.log(number, step, "screen", "same", coalesce=False)
        store.log(number, step, EXPLANATION_EVENT + "trace", "laptop", coalesce=False)
    rows = store.events()
    assert [r["event"] for r in rows].count("screen") == 40 and all(r["count"] == 1 for r in rows)
    assert [r["event"] for r in rows].count(EXPLANATION_EVENT + "trace") == 40
