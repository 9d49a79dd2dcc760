"""SIGTERM stops `asq study serve` within 5 s whatever the 3D view has queued: a flood of drags is dropped, not
worked off, and every answer the server acknowledged is in the database."""

import asyncio
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")

import httpx  # noqa: E402
from study_helpers import gizmo_message, open_view  # noqa: E402
from test_server import SERVE_TOKEN, free_port, serve, wait_up  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402

ADMIN = {"X-Admin-Token": SERVE_TOKEN}


def test_sigterm_after_a_flood_stops_the_server_within_5_s_and_keeps_what_it_acknowledged(tmp_path):
    from asqrl.cli import main

    assert main(["study", "init", "--out", str(tmp_path / "study.toml")]) == 0
    ends = get_environment("franka", pairs=60).arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["D"], 3000)
    port = free_port()
    server = serve(tmp_path, port)
    try:
        wait_up(port, server, seconds=120)
        url = f"http://127.0.0.1:{port}"
        acknowledged = 0
        with httpx.Client(base_url=url, timeout=10) as http:
            people = [http.post("/api/admin/participants", headers=ADMIN).json() for _ in range(2)]
            for person in people:
                reply = http.post("/api/session", headers={"X-Token": person["token"]},
                                  json={"step": "consent", "answer": {"agree": True}})
                acknowledged += reply.status_code == 200
            views = [http.post("/api/arm", headers={"X-Token": p["token"], "X-Tab": "t"}).json()["view"]
                     for p in people]

        async def flood():
            tabs = [await open_view(url, view) for view in views]
            for ws, owner in tabs:  # each floods: drag starts and 3,000 updates, and stays connected
                for _ in range(500):
                    await ws.send(gizmo_message(owner, phase="start"))
                for p in points:
                    await ws.send(gizmo_message(owner, p))
            return tabs

        async def run():
            tabs = await flood()
            server.send_signal(signal.SIGTERM)
            start = time.monotonic()
            while server.poll() is None and time.monotonic() - start < 10:
                await asyncio.sleep(0.05)
            for ws, _ in tabs:
                await ws.close()
            return time.monotonic() - start

        seconds = asyncio.run(run())
        assert server.poll() == 0 and seconds < 5.0, seconds
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
    db = sqlite3.connect(tmp_path / "study.sqlite")
    stored = db.execute("SELECT COUNT(*) FROM answers WHERE step = 'consent'").fetchone()[0]
    db.close()
    assert acknowledged == 2 and stored == acknowledged


#: `asq study serve` with its shutdown made to hang three ways: a thread that never ends (Python's exit joins it),
#: a lifespan whose shutdown never ends (uvicorn waits for it), and a store whose close never returns
HUNG_SERVE = """
import asyncio, sys, threading, time
from contextlib import asynccontextmanager

import asqrl.study.server as server
from asqrl.study.store import Store

lifespan = server._lifespan


@asynccontextmanager
async def hung(app):
    threading.Thread(target=threading.Event().wait, name="never-ends").start()
    async with lifespan(app):
        yield
    await asyncio.Event().wait()


server._lifespan = hung
Store.close = lambda self: time.sleep(3600)
from asqrl.cli import main

sys.exit(main(sys.argv[1:]))
"""


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``, from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # it ended meanwhile
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (ended, not yet reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the worker processes from /proc")
def test_sigterm_ends_a_server_whose_shutdown_hangs_within_5_s_keeping_what_it_acknowledged(tmp_path):
    """Past EXIT_DEADLINE the server kills its 3D view's workers and ends itself: the answer it acknowledged is in
    the database all the same (committed before the reply, kept by the WAL), and no worker outlives it."""
    from asqrl.cli import main

    assert main(["study", "init", "--out", str(tmp_path / "study.toml")]) == 0
    port = free_port()
    env = {**os.environ, "ASQ_STUDY_ADMIN_TOKEN": SERVE_TOKEN}
    server = subprocess.Popen([sys.executable, "-c", HUNG_SERVE, "study", "serve", "--study", str(tmp_path / "study.toml"),
                               "--db", str(tmp_path / "study.sqlite"), "--port", str(port), "--pairs", "60"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        wait_up(port, server, seconds=120)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10) as http:
            person = http.post("/api/admin/participants", headers=ADMIN).json()
            reply = http.post("/api/session", headers={"X-Token": person["token"]},
                              json={"step": "consent", "answer": {"agree": True}})
        assert reply.status_code == 200, reply.text
        workers = children(server.pid)
        assert len(workers) == 2 and all(running(w) for w in workers), workers
        server.send_signal(signal.SIGTERM)
        start = time.monotonic()
        while server.poll() is None and time.monotonic() - start < 10:
            time.sleep(0.05)
        seconds = time.monotonic() - start
        assert server.poll() == 0 and seconds < 5.0, seconds
        gone = time.monotonic() + 2
        while any(running(w) for w in workers) and time.monotonic() < gone:
            time.sleep(0.05)
        assert not any(running(w) for w in workers), workers
        assert "had not stopped 3.5 s after it was told to" in server.stderr.read().decode()
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
    db = sqlite3.connect(tmp_path / "study.sqlite")  # the WAL was never folded back: the commit is in it
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    stored = db.execute("SELECT COUNT(*) FROM answers WHERE participant = ? AND step = 'consent'",
                        (person["participant"],)).fetchone()[0]
    db.close()
    assert stored == 1
