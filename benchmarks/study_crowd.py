"""The study under a crowd and under attack: the goals of issue 31, each case a phase on a fresh server.

Every case starts a real ``asq study serve`` as a subprocess on 127.0.0.1 (a fresh database, the paper's study
with online joining, a 32-character admin token) and drives it from load generators that run in their own
processes on the same machine (spawned, so they share its cores with the server). Only loopback is used; every
loop is bounded in count and time, and every wait gives up after a cap, printed as "> cap".

Cases (``--case NAME[,NAME]``; all by default):

* ``update``: one drag update's cost in the server: left to ``benchmarks/drag_update.py``, run if present.
* ``drag12``: 12 participants dragging their cups at 30 Hz (strokes between the start and the targets), and a
  13th, the bystander, probing: one gizmo update, then the time to the next frame of its own scene that moves
  its arm (the drag's echo), five times a second; first alone (idle), then beside the 12.
* ``study50``: 50 in the study: 37 take it through the API as people do (``simulate``, paced, their 3D views
  open), 12 drag at 30 Hz the whole time, and one probes its echo. The echo and the API are measured from 3 s on,
  the 37 having opened their views all at once at the start (arrive100's case); every request's latency is
  given too, with the five slowest endpoints.
* ``drag50``: all 50 dragging at once; each one's rate of frames that move its arm, and the API meanwhile.
* ``arrive100``: 100 people joining within 10 s (each from its own loopback address, 127.0.1.N), each opening its
  3D view and answering the first screens; the API, the time to a scene with its cup, the server's peak memory.
* ``flood``: one participant sends 30,000 gizmo updates as fast as it can, then disconnects; three bystanders
  probe their echo during the flood and after it.
* ``sigterm``: the same flood while 12 simulated participants answer, then SIGTERM: how long the server takes
  to exit, and whether every answer it acknowledged (a 200) is in the database.
* ``bodies``: 12 concurrent unauthenticated bodies just under the size limit to an admin endpoint, in a loop; a
  bystander's ``GET /api/session`` meanwhile.
* ``idle``: about 20,000 idle connections from 127.0.0.1 (as many as this machine's file limit allows); are
  participants from another address (127.0.0.2) still answered?
* ``db100k``: a participant's ``GET /api/session`` with 10 participants in the database, then with 100,000.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/study_crowd.py [--quick] [--case flood,drag12]``; ``--quick``
shortens every window and scales the counts down (the 12 draggers stay 12). A table of every case's figures,
goal and verdict ends the output (markdown). Timing on a shared machine is noisy: repeat and quote medians.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import queue
import resource
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TOKEN = "crowd-bench-" + "0" * 20  # the admin token: 32 characters, as a fixed server requires at least 16
PAIRS = 500  # the FR3 pool's start-goal pairs (the cases do not depend on its size; preparing does)
ECHO_CAP = 10.0  # s: a drag's echo not seen by then counts as "> 10 s"
API_CAP = 10.0  # s: a request not answered by then counts as "> 10 s"
ROOT = Path(__file__).resolve().parents[1]
ARM_WORKERS: int | None = None  # serve's --arm-workers for every server (None: its default); set by --arm-workers


# -- figures -------------------------------------------------------------------------------------------------------
def quantile(values, q: float) -> float:
    """The q-th percentile by the inverted CDF (no interpolation, so a capped inf stays inf); nan if empty."""
    values = np.asarray(values, dtype=float)
    return float(np.percentile(values, q, method="inverted_cdf")) if values.size else float("nan")


def fmt(seconds: float, cap: float = ECHO_CAP) -> str:
    if np.isnan(seconds):
        return "–"
    if not np.isfinite(seconds) or seconds >= cap:
        return f"> {cap:g} s"
    return f"{seconds * 1e3:.0f} ms" if seconds < 10 else f"{seconds:.1f} s"


@dataclass
class Row:
    case: str
    measure: str
    p50: str
    p99: str
    goal: str
    met: bool | None
    note: str = ""


ROWS: list[Row] = []


def row(case: str, measure: str, values, goal: str, met: bool | None, note: str = "", q: float = 99,
        cap: float = ECHO_CAP) -> None:
    """Print one measured line and keep it for the table (``q``: the high percentile shown, 99 or 95)."""
    values = np.asarray(values, dtype=float)
    high = f"p{q:g} {fmt(quantile(values, q), cap)}"
    r = Row(case, measure, fmt(quantile(values, 50), cap), high, goal, met, note or f"n = {values.size}")
    ROWS.append(r)
    print(f"  {measure:<44} p50 {r.p50:>9}   {high:>14}   goal {goal:<28} "
          f"{'met' if met else 'NOT met' if met is not None else ''}   ({r.note})", flush=True)


def note(case: str, measure: str, value: str, goal: str, met: bool | None) -> None:
    r = Row(case, measure, value, "", goal, met)
    ROWS.append(r)
    print(f"  {measure:<44} {value:<30} goal {goal:<28} {'met' if met else 'NOT met' if met is not None else ''}",
          flush=True)


# -- the server ----------------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (the server's 3D view workers)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                pass
    return found


class Server:
    """``asq study serve`` as a subprocess on a fresh database in ``folder`` (or the one given), ready when made."""

    def __init__(self, folder: Path, pairs: int, db: Path | None = None) -> None:
        from asqrl.study.protocol import default_protocol

        folder.mkdir(parents=True, exist_ok=True)
        self.study, self.db = folder / "study.toml", db or folder / "study.sqlite"
        self.study.write_text(default_protocol("prolific"))
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = (folder / "server.log").open("w")
        code = "import sys; from asqrl.cli import main; sys.exit(main(sys.argv[1:]))"
        self.process = subprocess.Popen(
            [sys.executable, "-c", code, "study", "serve", "--study", str(self.study), "--db", str(self.db),
             "--port", str(self.port), "--admin-token", TOKEN, "--pairs", str(pairs),
             *(["--arm-workers", str(ARM_WORKERS)] if ARM_WORKERS is not None else [])],
            stdout=self.log, stderr=subprocess.STDOUT, cwd=folder)
        self.started = time.monotonic()
        import httpx

        while True:
            if self.process.poll() is not None:
                raise RuntimeError(f"the server exited ({self.process.returncode}); see {folder / 'server.log'}")
            if time.monotonic() - self.started > 300:
                raise RuntimeError("the server was not ready within 300 s")
            try:
                if httpx.get(f"{self.url}/api/ready", timeout=5).json().get("ready"):
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.3)
        self.ready_s = time.monotonic() - self.started

    def participants(self, n: int) -> list[dict]:
        """``n`` new participants (made by the experimenter's API): each ``{"participant", "token"}``."""
        import httpx

        with httpx.Client(base_url=self.url, timeout=60, headers={"X-Admin-Token": TOKEN}) as http:
            return [http.post("/api/admin/participants").json() for _ in range(n)]

    def peak_mib(self) -> float:
        """The server's peak resident memory (VmHWM), MiB: its process and its 3D view's worker processes."""
        total = 0.0
        for pid in [self.process.pid, *children(self.process.pid)]:
            try:
                for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        total += int(line.split()[1]) / 1024
            except OSError:
                pass
        return total or float("nan")

    def stop(self, cap: float = 10.0) -> float:
        """SIGTERM, then SIGKILL after ``cap`` s; the seconds it took to exit (inf if it had to be killed)."""
        if self.process.poll() is not None:
            return 0.0
        sent = time.monotonic()
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(cap)
            took = time.monotonic() - sent
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            took = float("inf")
        self.log.close()
        return took


# -- load generators, each in its own process ----------------------------------------------------------------------
class Worker:
    """``target(inbox, outbox, *args)`` in a spawned process: it sets up, says ``ready``, waits for its window
    (monotonic begin and end, the same clock across processes on Linux), runs, and sends back its result."""

    context = mp.get_context("spawn")

    def __init__(self, target, *args) -> None:
        self.inbox, self.outbox = self.context.Queue(), self.context.Queue()
        self.process = self.context.Process(target=_worker_main, args=(target, self.inbox, self.outbox, *args),
                                            daemon=True)
        self.process.start()

    def ready(self, cap: float) -> dict:
        kind, value = self.outbox.get(timeout=cap)
        if kind != "ready":
            raise RuntimeError(f"a load generator failed while setting up:\n{value}")
        return value

    def go(self, begin: float, end: float) -> None:
        self.inbox.put((begin, end))

    def result(self, cap: float) -> dict:
        try:
            kind, value = self.outbox.get(timeout=cap)
        except queue.Empty:
            self.process.kill()
            raise RuntimeError(f"a load generator gave no result within {cap:.0f} s") from None
        if kind != "done":
            raise RuntimeError(f"a load generator failed:\n{value}")
        self.process.join(timeout=10)
        return value

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()


def _worker_main(target, inbox, outbox, *args) -> None:
    try:
        outbox.put(("done", target(inbox, outbox, *args)))
    except Exception:  # the message goes back to the benchmark, which prints it and goes on to the next case
        outbox.put(("error", traceback.format_exc()))
    outbox.close()
    outbox.join_thread()
    os._exit(0)  # the simulated participants' threads (non-daemon) are not waited for


def _tabs(url: str, tokens: list[str], cap: float, source: str | None = None) -> list:
    """One open 3D view per token, each waited for until its scene has the cup (at most ``cap`` s in all)."""
    from asqrl.study.simulate import _ArmTab, _Client

    http = _Client(url, patience=cap)
    tabs = [_ArmTab(http, {"X-Token": t}, source) for t in tokens]
    deadline = time.monotonic() + cap
    for tab in tabs:
        tab.wait_ready(max(0.0, deadline - time.monotonic()))
    return tabs


def _wait(until: float) -> None:
    time.sleep(max(0.0, until - time.monotonic()))


def drag_worker(inbox, outbox, url: str, tokens: list[str], strokes: list) -> dict:
    """Each token's tab drags its cup in strokes (``strokes``: lists of positions, one a 1/30 s) from begin to end;
    each tab's count of updates sent and of frames that moved its arm, from begin to the end of its last stroke
    (which ends after ``end``), and those seconds."""
    tabs = _tabs(url, tokens, 120.0)
    outbox.put(("ready", {"scenes": sum(t.owner is not None for t in tabs)}))
    begin, end = inbox.get()
    counts: list[tuple[int, int, float]] = [(0, 0, 1e-9)] * len(tabs)

    def drag(i: int, tab) -> None:
        _wait(begin)
        sent, moves = tab.updates, tab.moves
        k = i
        while time.monotonic() < end:
            points = np.asarray(strokes[k % len(strokes)])
            tab.drag(points, np.tile([1.0, 0.0, 0.0, 0.0], (len(points), 1)))
            k += 1
            time.sleep(0.1)  # the mouse let go, and taken again
        counts[i] = (tab.updates - sent, tab.moves - moves, time.monotonic() - begin)

    threads = [threading.Thread(target=drag, args=(i, tab)) for i, tab in enumerate(tabs)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for tab in tabs:
        tab.close()
    # each tab's own seconds: its last stroke ends up to a stroke's length after the window, each at its own time,
    # and the one that ends last must not set everyone's (it did, taking up to 7% off the others' rates)
    return {"sent": [c[0] for c in counts], "moves": [c[1] for c in counts], "seconds": [c[2] for c in counts]}


def echo_worker(inbox, outbox, url: str, tokens: list[str], around: list[float], every: float) -> dict:
    """Each token's tab probes its drag's echo (:meth:`_ArmTab.echo`) every ``every`` s from begin to end, the cup
    pulled around a small circle about ``around``; each probe's send time (monotonic) and echo."""
    tabs = _tabs(url, tokens, 120.0)
    outbox.put(("ready", {"scenes": sum(t.owner is not None for t in tabs)}))
    begin, end = inbox.get()
    probes: list[tuple[float, float]] = []
    lock = threading.Lock()

    def probe(i: int, tab) -> None:
        _wait(begin + i * every / max(1, len(tabs)))
        k = 0
        while time.monotonic() < end:
            angle = 2 * np.pi * k / 12
            target = np.asarray(around) + 0.04 * np.array([np.cos(angle), np.sin(angle), 0.0])
            sent = time.monotonic()
            seconds = tab.echo(target, (1.0, 0.0, 0.0, 0.0), min(ECHO_CAP, max(0.5, end + ECHO_CAP - sent)))
            with lock:
                probes.append((sent, seconds))
            k += 1
            time.sleep(max(0.0, every - (time.monotonic() - sent)))

    threads = [threading.Thread(target=probe, args=(i, tab)) for i, tab in enumerate(tabs)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for tab in tabs:
        tab.close()
    return {"probes": probes}


def api_worker(inbox, outbox, url: str, tokens: list[str], every: float, source: str | None,
               ready_too: bool = False) -> dict:
    """``GET /api/session`` for the tokens in turn (and ``GET /api/ready`` with ``ready_too``) every ``every`` s from
    begin to end, from local address ``source``; each request's latency (inf if unanswered within API_CAP)."""
    import httpx

    transport = httpx.HTTPTransport(local_address=source) if source else None
    http = httpx.Client(base_url=url, timeout=API_CAP, transport=transport)
    outbox.put(("ready", {}))
    begin, end = inbox.get()
    _wait(begin)
    latencies, statuses, k = [], {}, 0
    while time.monotonic() < end:
        asks = [("/api/session", {"X-Token": tokens[k % len(tokens)]})] + ([("/api/ready", {})] if ready_too else [])
        for path, headers in asks:
            start = time.perf_counter()
            try:
                status = http.get(path, headers=headers).status_code
                latencies.append(time.perf_counter() - start)
            except httpx.HTTPError as exc:
                status = type(exc).__name__
                latencies.append(float("inf"))
            statuses[str(status)] = statuses.get(str(status), 0) + 1
        k += 1
        time.sleep(every)
    http.close()
    return {"latencies": latencies, "statuses": statuses}


def study_worker(inbox, outbox, url: str, participants: int, pairs: int, think: float, acks: str) -> dict:
    """``participants`` simulated people take the study (:func:`asqrl.study.simulate.simulate`, 3D views open) from
    begin until end, when it is cut off; every request's latency, and each answer the server acknowledged (a 200
    to a submission) appended to ``acks`` (JSON lines) as it came, so a killed server cannot take it back."""
    import asqrl.study.simulate as simulated

    clients: list = []
    log = open(acks, "a")  # kept open for the whole run, each line flushed as it comes

    class Counted(simulated._Client):  # the run's HTTP client, read at the end; acknowledged answers logged
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            clients.append(self)

        def call(self, method, path, headers, json=None):
            reply = super().call(method, path, headers, json)
            if method == "POST" and reply.status_code == 200 and json and "step" in json and (
                    path == "/api/session" or path.endswith("/demonstration")):
                log.write(f'{{"token": "{headers.get("X-Token", "")}", "path": "{path}", "step": "{json["step"]}"}}\n')
                log.flush()
            return reply

    simulated._Client = Counted
    outbox.put(("ready", {}))
    begin, end = inbox.get()
    _wait(begin)
    failed: list[str] = []

    def run() -> None:
        try:
            simulated.simulate(url, TOKEN, participants, 0, pairs, patience=60, concurrent=participants, arm=True,
                               think=think)
        except Exception as exc:  # the server stopped answering (sigterm), or refused: said, not raised
            failed.append(str(exc)[:200])

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout=max(0.0, end - time.monotonic()))
    http = clients[0] if clients else None
    return {"latencies": list(http.latencies) if http else [], "endpoints": list(http.endpoints) if http else [],
            "sent": list(http.sent) if http else [], "finished": not thread.is_alive(), "failed": failed}


def flood_worker(inbox, outbox, url: str, token: str, frames: int, around: list[float]) -> dict:
    """One tab that sends ``frames`` gizmo updates for /cup as fast as it can, then closes: the issue's flood."""
    import msgspec
    from viser import _messages
    from websockets.exceptions import ConnectionClosed

    tab = _tabs(url, [token], 120.0)[0]
    rng = np.random.default_rng(0)
    encoded = [msgspec.msgpack.encode(_messages.TransformControlsUpdateMessage(
        name="/cup", wxyz=(1.0, 0.0, 0.0, 0.0), owner=tab.owner or "",
        position=tuple(float(v) for v in np.asarray(around) + rng.uniform(-0.1, 0.1, 3) * [1, 1, 0.5])
    ).as_serializable_dict()) for _ in range(64)]
    outbox.put(("ready", {"scene": tab.owner is not None}))
    begin, _ = inbox.get()
    _wait(begin)
    sent = 0
    try:
        for sent in range(1, frames + 1):
            tab.socket.send(encoded[sent % len(encoded)])
    except ConnectionClosed:  # the server closed the flood's socket: what a fixed relay may do
        sent -= 1
    ended = time.monotonic()
    tab.close()
    return {"sent": sent, "began": begin, "ended": ended}


def bodies_worker(inbox, outbox, url: str, size: int, concurrent: int) -> dict:
    """``concurrent`` threads that each POST an unauthenticated JSON body of ``size`` bytes to an admin endpoint,
    again and again, from begin to end; the answers by status."""
    import httpx

    body = b'{"step": "x", "t": [' + b"0.0," * ((size - 40) // 4) + b'0.0], "q": []}'
    outbox.put(("ready", {"bytes": len(body)}))
    begin, end = inbox.get()
    statuses: dict[str, int] = {}
    lock = threading.Lock()

    def post() -> None:
        _wait(begin)
        with httpx.Client(base_url=url, timeout=30) as http:
            while time.monotonic() < end:
                try:
                    status = str(http.post("/api/admin/participants/1/demonstration", content=body,
                                           headers={"Content-Type": "application/json"}).status_code)
                except httpx.HTTPError as exc:  # refused before the body was read: the connection closed under it
                    status = type(exc).__name__
                with lock:
                    statuses[status] = statuses.get(status, 0) + 1

    threads = [threading.Thread(target=post) for _ in range(concurrent)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return {"statuses": statuses, "bytes": len(body)}


def idle_worker(inbox, outbox, port: int, count: int, open_for: float) -> dict:
    """Open up to ``count`` TCP connections to the server from 127.0.0.1 and send nothing on them (its file limit
    raised as far as allowed); hold them from begin to end; how many were opened and how many were still open."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < hard:
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    sockets, refused = [], ""
    deadline = time.monotonic() + open_for
    while len(sockets) < count and time.monotonic() < deadline:
        try:
            s = socket.socket()
        except OSError as exc:  # this process's own file limit
            refused = str(exc)
            break
        s.setblocking(False)
        s.connect_ex(("127.0.0.1", port))
        sockets.append(s)
    outbox.put(("ready", {"opened": len(sockets), "limit": hard, "refused": refused}))
    begin, end = inbox.get()
    _wait(end)
    still = 0
    for s in sockets:
        try:
            still += s.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) != b""
        except BlockingIOError:
            still += 1
        except OSError:
            pass
        s.close()
    return {"opened": len(sockets), "still_open": still, "limit": hard, "refused": refused}


def join_worker(inbox, outbox, url: str, first: int, count: int, spread: float, hold: float, seed: int) -> dict:
    """``count`` people joining at random moments within ``spread`` s of begin, each from its own loopback address
    (127.0.1.N): the entry link (``POST /api/join``), the first screen, the 3D view (to its cup), consent and
    demographics a second apart, the view held open until end. Every request's latency, the scenes' times."""
    import httpx

    from asqrl.study.simulate import _ArmTab, _Client

    rng = np.random.default_rng(seed)
    at = np.sort(rng.uniform(0, spread, count))
    outbox.put(("ready", {}))
    begin, end = inbox.get()
    latencies, scenes, statuses = [], [], {}
    lock = threading.Lock()

    def timed(http, method, path, **kwargs):
        start = time.perf_counter()
        try:
            reply = http.request(method, path, **kwargs)
            seconds, status = time.perf_counter() - start, str(reply.status_code)
        except httpx.HTTPError as exc:
            reply, seconds, status = None, float("inf"), type(exc).__name__
        with lock:
            latencies.append(seconds)
            statuses[status] = statuses.get(status, 0) + 1
        return reply

    def person(i: int) -> None:
        n = first + i
        source = f"127.0.1.{n % 250 + 1}"
        _wait(begin + at[i])
        http = httpx.Client(base_url=url, timeout=API_CAP, transport=httpx.HTTPTransport(local_address=source))
        reply = None
        for _ in range(3):  # a refusal to join (429) is retried as a person's reload would be, a second later
            reply = timed(http, "POST", f"/api/join?PROLIFIC_PID={n:024x}&STUDY_ID=crowd&SESSION_ID=s{n}")
            if reply is None or reply.status_code != 429:
                break
            time.sleep(1.0)
        if reply is None or reply.status_code != 200:
            return
        token = {"X-Token": reply.json()["token"]}
        screen = timed(http, "GET", "/api/session", headers=token)
        client = _Client(url, patience=API_CAP)
        client.client = http
        start = time.perf_counter()
        try:
            tab = _ArmTab(client, token, source)
        except Exception:  # noqa: BLE001 (no view: counted as no scene)
            with lock:
                scenes.append(float("inf"))
            return
        ok = tab.wait_ready(30.0)
        with lock:
            scenes.append(time.perf_counter() - start if ok else float("inf"))
        for answer in ({"agree": True}, {"age": 30, "gender": "", "robot_experience": 3}):
            if screen is None or screen.status_code != 200:
                break
            time.sleep(1.0)
            screen = timed(http, "POST", "/api/session", headers=token,
                           json={"step": screen.json()["key"], "answer": answer})
        _wait(end)
        tab.close()
        http.close()

    threads = [threading.Thread(target=person, args=(i,)) for i in range(count)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return {"latencies": latencies, "scenes": scenes, "statuses": statuses}


# -- the cases -----------------------------------------------------------------------------------------------------
def geometry(pairs: int) -> tuple[list[float], list]:
    """The cup's start and drag strokes (30 Hz positions, 1.5 s each) from the start to each target and back."""
    from asqrl.envs import get_environment

    scene = get_environment("franka", pairs=pairs).arm.scene
    ends = scene.endpoints
    start = np.asarray(ends.start if ends.start is not None else ends.box.mean(axis=1), dtype=float)
    strokes = []
    for xyz in ends.targets.values():
        line = start + np.linspace(0, 1, 45)[:, None] * (np.asarray(xyz, dtype=float) - start)
        strokes += [line.tolist(), line[::-1].tolist()]
    return start.tolist(), strokes


def echoes(probes, begin: float = -np.inf, end: float = np.inf) -> list[float]:
    return [seconds for sent, seconds in probes if begin <= sent < end]


def start_all(workers: list[Worker], cap: float = 180.0) -> None:
    for worker in workers:
        worker.ready(cap)


def case_update(ctx) -> None:
    script = ROOT / "benchmarks" / "drag_update.py"
    if not script.exists():
        note("update", "one drag update's cost in the server", "not measured here: benchmarks/drag_update.py",
             "p50 ≤ 2 ms, p99 ≤ 10 ms", None)
        return
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=180)
    print("\n".join("    " + line for line in (out.stdout + out.stderr).splitlines()[-30:]))
    note("update", "one drag update's cost in the server", "see benchmarks/drag_update.py above",
         "p50 ≤ 2 ms, p99 ≤ 10 ms", None)


def case_drag12(ctx) -> None:
    server = ctx.server("drag12")
    try:
        people = server.participants(13)
        idle, window = 3.0, ctx.window(20)
        draggers = Worker(drag_worker, server.url, [p["token"] for p in people[:12]], ctx.strokes)
        prober = Worker(echo_worker, server.url, [people[12]["token"]], ctx.start, 0.2)
        start_all([draggers, prober])
        begin = time.monotonic() + 0.5
        prober.go(begin, begin + idle + window)
        draggers.go(begin + idle, begin + idle + window)
        probes = prober.result(idle + window + 60)["probes"]
        dragged = draggers.result(idle + window + 60)
        alone = echoes(probes, end=begin + idle)
        beside = echoes(probes, begin + idle)
        row("drag12", "bystander's drag echo, alone (idle)", alone, "(reference)", None)
        row("drag12", "bystander's echo beside 12 dragging at 30 Hz", beside, "p99 < 100 ms",
            quantile(beside, 99) < 0.1)
        rates = np.asarray(dragged["moves"]) / dragged["seconds"]
        print(f"    the 12 draggers: {np.mean(np.asarray(dragged['sent']) / dragged['seconds']):.0f} updates a second "
              f"sent each; frames that moved their arms: median {np.median(rates):.1f} a second, least "
              f"{rates.min():.1f}")
    finally:
        server.stop()


def slowest(latencies: list[float], endpoints: list[str], shown: int = 5) -> None:
    """The endpoints whose p99 is longest, with their p50 and count: which requests the API's p99 is made of."""
    kinds: dict[str, list[float]] = {}
    for seconds, endpoint in zip(latencies, endpoints):
        kinds.setdefault(endpoint, []).append(seconds)
    ranked = sorted(kinds.items(), key=lambda item: -quantile(item[1], 99))[:shown]
    for endpoint, seconds in ranked:
        print(f"      {endpoint:<44} p50 {fmt(quantile(seconds, 50), API_CAP):>8}  p99 "
              f"{fmt(quantile(seconds, 99), API_CAP):>8}  (n = {len(seconds)})")


def case_study50(ctx) -> None:
    server = ctx.server("study50")
    try:
        n = ctx.count(50, 20)
        dragging = 12 if n >= 25 else 6
        people = server.participants(n)
        takers = n - dragging - 1
        window = ctx.window(30)
        acks = ctx.folder / "study50-acks.jsonl"
        study = Worker(study_worker, server.url, takers, ctx.pairs, 1.0, str(acks))
        draggers = Worker(drag_worker, server.url, [p["token"] for p in people[takers:takers + dragging]],
                          ctx.strokes)
        prober = Worker(echo_worker, server.url, [people[-1]["token"]], ctx.start, 0.2)
        start_all([study, draggers, prober])
        begin = time.monotonic() + 0.5
        for worker in (study, draggers, prober):
            worker.go(begin, begin + window)
        probes = prober.result(window + 60)["probes"]
        draggers.result(window + 60)
        taken = study.result(window + 60)
        api = taken["latencies"]
        beside = echoes(probes, begin + 3)  # after the takers' views have opened
        # the API likewise: the first 3 s are the 37 takers' first requests all at once (opening their views), which
        # is arrive100's case; the goal is the study going on
        going = [seconds for seconds, sent in zip(api, taken["sent"]) if sent >= begin + 3]
        print(f"    {n} in the study: {takers} taking it through the API (paced, 1 s a screen, 3D views open), "
              f"{dragging} dragging at 30 Hz, 1 probing its echo")
        row("study50", f"drag echo, {dragging} dragging, {n} in the study", beside, "p99 < 250 ms",
            quantile(beside, 99) < 0.25)
        row("study50", "API, every request of those taking part", api, "(reference)", None, cap=API_CAP)
        slowest(api, taken["endpoints"])
        row("study50", "API, from 3 s on (their views open)", going, "p99 < 250 ms",
            bool(going) and quantile(going, 99) < 0.25, cap=API_CAP)
    finally:
        server.stop()


def case_drag50(ctx) -> None:
    server = ctx.server("drag50")
    try:
        n = ctx.count(50, 24)
        people = server.participants(n)
        window = ctx.window(20)
        halves = [people[: n // 2], people[n // 2:]]
        draggers = [Worker(drag_worker, server.url, [p["token"] for p in half], ctx.strokes) for half in halves]
        api = Worker(api_worker, server.url, [p["token"] for p in people], 0.1, None)
        start_all([*draggers, api])
        begin = time.monotonic() + 0.5
        for worker in (*draggers, api):
            worker.go(begin, begin + window)
        latencies = api.result(window + 60)["latencies"]
        results = [d.result(window + 60) for d in draggers]
        rates = np.concatenate([np.asarray(r["moves"]) / r["seconds"] for r in results])
        sent = np.concatenate([np.asarray(r["sent"]) / r["seconds"] for r in results])
        print(f"    {n} dragging at once, each sending {sent.mean():.0f} updates a second")
        note("drag50", "frames that move each one's arm, a second", f"least {rates.min():.1f}, median "
             f"{np.median(rates):.1f}; {int((rates >= 8).sum())} of {len(rates)} ≥ 8", "each ≥ 8 a second",
             bool((rates >= 8).all()))
        row("drag50", f"API meanwhile (GET /api/session, {n} dragging)", latencies, "p99 < 500 ms",
            quantile(latencies, 99) < 0.5, cap=API_CAP)
    finally:
        server.stop()


def case_arrive100(ctx) -> None:
    server = ctx.server("arrive100")
    try:
        n, spread = ctx.count(100, 40), 10.0
        hold = spread + ctx.window(10)
        joiners = [Worker(join_worker, server.url, 1 + k * (n // 2), n // 2 + (n % 2 if k else 0), spread, hold, k)
                   for k in range(2)]
        start_all(joiners)
        begin = time.monotonic() + 0.5
        for worker in joiners:
            worker.go(begin, begin + hold)
        results = [w.result(hold + 120) for w in joiners]
        latencies = sum((r["latencies"] for r in results), [])
        scenes = sum((r["scenes"] for r in results), [])
        statuses: dict[str, int] = {}
        for r in results:
            for k, v in r["statuses"].items():
                statuses[k] = statuses.get(k, 0) + v
        print(f"    {n} joined within {spread:g} s, each from its own address; answers by status: {statuses}")
        row("arrive100", f"API, {n} arriving within {spread:g} s", latencies, "p99 < 250 ms",
            quantile(latencies, 99) < 0.25, cap=API_CAP)
        row("arrive100", "scene ready (3D view opened to its cup)", scenes + [float("inf")] * (n - len(scenes)),
            "p99 < 3 s", quantile(scenes, 99) < 3 and len(scenes) == n, cap=30.0)
        note("arrive100", f"server's peak memory at {n} participants", f"{server.peak_mib():.0f} MiB (VmHWM)",
             "(report)", None)
    finally:
        server.stop()


def case_flood(ctx) -> None:
    server = ctx.server("flood")
    try:
        people = server.participants(4)
        frames, idle, after = ctx.count(30000, 10000), 3.0, ctx.window(30)
        flood = Worker(flood_worker, server.url, people[0]["token"], frames, ctx.start)
        probers = Worker(echo_worker, server.url, [p["token"] for p in people[1:]], ctx.start, 0.3)
        start_all([flood, probers])
        begin = time.monotonic() + 0.5
        flood.go(begin + idle, begin + idle)
        probers.go(begin, begin + idle + after)
        flooded = flood.result(idle + after + 60)
        probes = probers.result(idle + after + 60)["probes"]
        print(f"    the flood: {flooded['sent']} frames sent in {flooded['ended'] - flooded['began']:.1f} s, "
              f"then its socket closed; 3 bystanders probing")
        row("flood", "bystanders' echo before the flood", echoes(probes, end=begin + idle), "(reference)", None)
        during = echoes(probes, begin + idle, flooded["ended"] + 5)
        later = echoes(probes, flooded["ended"] + 5)
        row("flood", "bystanders' echo during (to 5 s after)", during, "p99 < 150 ms", quantile(during, 99) < 0.15)
        row("flood", f"bystanders' echo after (to {after:g} s)", later, "p99 < 150 ms", quantile(later, 99) < 0.15)
    finally:
        server.stop()


def step_keys(study: Path) -> dict[str, str]:
    """The store's key of each step by what the page calls it (its alias: a task's place, not its name)."""
    import tomllib

    from asqrl.study.protocol import parse_protocol, session_steps

    protocol = parse_protocol(tomllib.loads(study.read_text()))
    return {protocol.alias(step): step.key for order in protocol.orders() for step in session_steps(protocol, order)}


def case_sigterm(ctx) -> None:
    server = ctx.server("sigterm")
    killed = []
    try:
        answering = 12
        people = server.participants(answering + 1)  # the first 12 answer (simulate takes them), the 13th floods
        tokens = {p["token"]: p["participant"] for p in people}
        frames = ctx.count(30000, 10000)
        acks = ctx.folder / "sigterm-acks.jsonl"
        study = Worker(study_worker, server.url, answering, ctx.pairs, 0.2, str(acks))
        flood = Worker(flood_worker, server.url, people[-1]["token"], frames, ctx.start)
        start_all([study, flood])
        killed = [study]
        begin = time.monotonic() + 0.5
        study.go(begin, begin + 120)
        flood.go(begin + 3, begin + 3)
        flooded = flood.result(60)
        _wait(flooded["ended"] + 1.0)
        took = server.stop(cap=30.0)
        study.kill()
        acknowledged = set()
        keys = step_keys(server.study)
        for line in acks.read_text().splitlines() if acks.exists() else []:
            ack = json.loads(line)
            number = tokens.get(ack["token"]) or int(ack["path"].split("/")[4])
            acknowledged.add((number, keys.get(ack["step"], ack["step"])))  # the page's alias: the store's key
        with sqlite3.connect(f"file:{server.db}?mode=ro", uri=True) as db:
            stored = set(db.execute("SELECT participant, step FROM answers").fetchall())
        lost = acknowledged - stored
        if lost:  # say which, so that a loss can be told from a mismatch of names
            print(f"    not stored, e.g.: {sorted(lost)[:3]}; stored, e.g.: {sorted(stored)[:3]}")
        print(f"    the flood: {flooded['sent']} frames; SIGTERM 1 s after it, with {answering} answering")
        note("sigterm", "SIGTERM during the flood: exit after", fmt(took, 30.0), "within 5 s", took <= 5.0)
        note("sigterm", "answers acknowledged (200) but not stored", f"{len(lost)} of {len(acknowledged)}",
             "none lost", not lost)
    finally:
        for worker in killed:
            worker.kill()
        server.stop()


def case_bodies(ctx) -> None:
    server = ctx.server("bodies")
    try:
        people = server.participants(2)
        try:
            from asqrl.study.routes.guards import MAX_BODY
        except ImportError:
            MAX_BODY = 8 * 1024 * 1024  # noqa: N806 (the base's limit, should the module move)
        window = ctx.window(15)
        bystander = Worker(api_worker, server.url, [people[1]["token"]], 0.1, None)
        start_all([bystander])
        bodies = Worker(bodies_worker, server.url, MAX_BODY - 1024, 12)
        info = bodies.ready(60)
        begin = time.monotonic() + 0.5
        bystander.go(begin, begin + window)
        bodies.go(begin, begin + window)
        latencies = bystander.result(window + 60)["latencies"]
        sent = bodies.result(window + 60)
        print(f"    12 concurrent unauthenticated bodies of {info['bytes'] / 2**20:.2f} MiB (the limit: "
              f"{MAX_BODY / 2**20:.0f} MiB); answers by status: {sent['statuses']}")
        row("bodies", "bystander's GET /api/session meanwhile", latencies, "p95 < 100 ms",
            quantile(latencies, 95) < 0.1, q=95, cap=API_CAP)
    finally:
        server.stop()


def case_idle(ctx) -> None:
    server = ctx.server("idle")
    try:
        people = server.participants(2)
        count, open_for, window = ctx.count(20000, 5000), 30.0, ctx.window(10)
        idle = Worker(idle_worker, server.port, count, open_for)
        opened = idle.ready(open_for + 60)
        time.sleep(2.0)  # the server accepts what is in its backlog
        elsewhere = Worker(api_worker, server.url, [people[1]["token"]], 0.2, "127.0.0.2", True)
        start_all([elsewhere])
        begin = time.monotonic() + 0.5
        elsewhere.go(begin, begin + window)
        idle.go(begin, begin + window)
        got = elsewhere.result(window + API_CAP + 60)
        held = idle.result(window + 60)
        latencies = np.asarray(got["latencies"])
        print(f"    {opened['opened']} idle connections from 127.0.0.1 (this process's file limit "
              f"{opened['limit']}{'; ' + opened['refused'] if opened['refused'] else ''}); "
              f"{held['still_open']} still open after the window; from 127.0.0.2, answers by status {got['statuses']}")
        answered = bool(latencies.size) and bool(np.isfinite(latencies).all())
        row("idle", "from 127.0.0.2: /api/session and /api/ready", latencies, "all answered", answered, cap=API_CAP,
            note=f"n = {latencies.size}, unanswered {int((~np.isfinite(latencies)).sum())}")
    finally:
        server.stop()


def case_db100k(ctx) -> None:
    from asqrl.study.store import Store

    folder = ctx.folder / "db100k"
    folder.mkdir()
    db = folder / "study.sqlite"
    many = ctx.count(100000, 20000)
    store = Store(db)
    tokens = [store.add_participant()[1] for _ in range(10)]
    store.close()
    costs = {}
    for label, total in (("10", 10), (f"{many:,}", many)):
        if total > 10:
            store = Store(db)
            started = time.monotonic()
            for _ in range(total - 10):
                store.add_participant()
            store.close()
            print(f"    {total - 10:,} more participants added in {time.monotonic() - started:.0f} s")
        server = Server(folder / label, ctx.pairs, db)
        try:
            import httpx

            with httpx.Client(base_url=server.url, timeout=API_CAP) as http:
                http.get("/api/session", headers={"X-Token": tokens[-1]})  # the first request warms up
                latencies, deadline = [], time.monotonic() + ctx.window(15)
                while len(latencies) < 200 and time.monotonic() < deadline:
                    start = time.perf_counter()
                    http.get("/api/session", headers={"X-Token": tokens[-1]})
                    latencies.append(time.perf_counter() - start)
            costs[label] = latencies
        finally:
            server.stop()
    small, large = (quantile(v, 50) for v in costs.values())
    row("db100k", "GET /api/session, 10 in the database", costs["10"], "(reference)", None, cap=API_CAP)
    row("db100k", f"GET /api/session, {many:,} in the database", costs[f"{many:,}"],
        "p50 within 1.5× of at 10 (+1 ms)", large <= 1.5 * small + 0.001, cap=API_CAP,
        note=f"n = {len(costs[f'{many:,}'])}, {large / small:.1f}× the cost at 10")


CASES = {"update": case_update, "drag12": case_drag12, "study50": case_study50, "drag50": case_drag50,
         "arrive100": case_arrive100, "flood": case_flood, "sigterm": case_sigterm, "bodies": case_bodies,
         "idle": case_idle, "db100k": case_db100k}


class Context:
    def __init__(self, folder: Path, pairs: int, quick: bool) -> None:
        self.folder, self.pairs, self.quick = folder, pairs, quick
        self.start, self.strokes = geometry(pairs)

    def window(self, seconds: float) -> float:
        return seconds / 2 if self.quick else seconds

    def count(self, full: int, quick: int) -> int:
        return quick if self.quick else full

    def server(self, name: str) -> Server:
        server = Server(self.folder / name, self.pairs)
        print(f"  (server ready in {server.ready_s:.1f} s)", flush=True)
        return server


def table() -> str:
    lines = ["| case | measure | p50 | p99 (p95) | goal | met |", "|---|---|---|---|---|---|"]
    for r in ROWS:
        verdict = "yes" if r.met else "**no**" if r.met is not None else ""
        lines.append(f"| {r.case} | {r.measure} | {r.p50} | {r.p99} | {r.goal} | {verdict} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default=",".join(CASES), help=f"cases to run, comma-separated ({', '.join(CASES)})")
    parser.add_argument("--quick", action="store_true", help="half the windows, fewer participants and frames")
    parser.add_argument("--pairs", type=int, default=PAIRS, help=f"the FR3 pool's pairs (default: {PAIRS})")
    parser.add_argument("--arm-workers", type=int, metavar="N",
                        help="the servers' 3D view worker processes (serve's --arm-workers; default: serve's own)")
    args = parser.parse_args()
    global ARM_WORKERS
    ARM_WORKERS = args.arm_workers
    chosen = [c.strip() for c in args.case.split(",") if c.strip()]
    unknown = [c for c in chosen if c not in CASES]
    if unknown:
        parser.error(f"unknown case {unknown[0]!r}: one of {', '.join(CASES)}")
    began = time.monotonic()
    # the servers run in their own folders: a relative PYTHONPATH (src) would import another asqrl there
    os.environ["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve()) for p in
                                               os.environ.get("PYTHONPATH", "").split(os.pathsep) if p)
    import asqrl

    where = Path(asqrl.__file__).resolve().parents[1]
    commit = subprocess.run(["git", "-C", str(where), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"asqrl from {where} (git {commit or 'unknown'}), for the servers and the load generators alike; "
          f"3D view worker processes: {'serve default' if ARM_WORKERS is None else ARM_WORKERS}")
    with tempfile.TemporaryDirectory(prefix="asq-crowd-") as tmp:
        folder = Path(tmp)
        os.environ["ASQ_CACHE_DIR"] = str(folder / "cache")  # shared by every server and generator: built once
        print(f"FR3 pool of {args.pairs} pairs, built once for every server and load generator; "
              f"{os.cpu_count()} CPUs shared by the server and the load generators", flush=True)
        subprocess.run([sys.executable, "-c", "import sys; from asqrl.envs import get_environment; "
                        "get_environment('franka', pairs=int(sys.argv[1])).make_pool()", str(args.pairs)],
                       check=True)
        ctx = Context(folder, args.pairs, args.quick)
        for name in chosen:
            print(f"\n== {name} ==", flush=True)
            started = time.monotonic()
            try:
                CASES[name](ctx)
            except Exception as exc:  # noqa: BLE001 (one case's failure is printed; the others still run)
                print(f"  the case failed: {type(exc).__name__}: {str(exc)[:2000]}", flush=True)
                note(name, "(the case failed)", type(exc).__name__, "", False)
            print(f"  ({time.monotonic() - started:.0f} s)", flush=True)
    print(f"\n{table()}\n\nThe server: `asq study serve` on 127.0.0.1; the load generators: their own processes on "
          f"the same machine ({os.cpu_count()} CPUs shared). Whole run {time.monotonic() - began:.0f} s.")


if __name__ == "__main__":
    main()
