"""SIGTERM stops `asq study serve` within 5 s whatever the 3D view has queued: a flood of drags is dropped, not
worked off, and every answer the server acknowledged is in the database."""

import asyncio
import os
import signal
import sqlite3
import time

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
