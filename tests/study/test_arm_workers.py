"""The 3D view in worker processes: each participant's scene is served by their own worker through the relay,
and a worker that is killed is started again with only its own participants noticing."""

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
from study_helpers import echo, gizmo_message, live_study, open_view  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with live_study(tmp_path_factory.mktemp("workers"), workers=2) as (url, view, store, env):
        yield url, view, store, env


def join(url: str, tab: str = "tab-1") -> tuple[int, str, str]:
    """A new participant: their number, token and 3D view's path (``/arm/KEY/``)."""
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    arm = httpx.post(f"{url}/api/arm", headers={"X-Token": info["token"], "X-Tab": tab}).json()
    return info["participant"], info["token"], arm["view"]


def pair_on_two_workers(url: str, view) -> list[tuple[int, str, str]]:
    """Two new participants whose scenes are in different worker processes."""
    people = [join(url), join(url)]
    assert view.port_of(people[0][0]) != view.port_of(people[1][0])
    return people


def towards(env, target: str, n: int) -> np.ndarray:
    ends = env.arm.scene.endpoints
    start, goal = np.asarray(ends.start, dtype=float), np.asarray(ends.targets[target], dtype=float)
    return start + np.linspace(0.0, 1.0, n)[:, None] * (goal - start)


def events_of(store, participant: int) -> list[str]:
    with sqlite3.connect(store.path) as db:
        return [row[0] for row in db.execute("SELECT event FROM events WHERE participant = ?", (participant,))]


def test_the_front_offers_every_method_of_the_view_that_the_web_layer_can_call():
    from asqrl.study.arm.view import ArmView
    from asqrl.study.arm.workers import CALLS, WORKER_ONLY, ArmWorkers

    def public(cls) -> set[str]:
        return {name for name in dir(cls) if not name.startswith("_") and callable(getattr(cls, name))}

    # a method added to ArmView is either offered by the front (and forwarded) or named as the worker's own
    assert public(ArmView) - public(ArmWorkers) == WORKER_ONLY
    assert CALLS <= public(ArmView) - WORKER_ONLY  # what a worker takes calls for is all the view's own


def test_opening_the_view_asks_the_worker_once(live, monkeypatch):
    """``POST /api/arm`` (a tab opens its 3D view) made seven calls to the worker one after another (claim, the
    explanation, the handles, the rollout's path, the target, the state, the take): with fifty people opening
    their views at once, each waited its turn seven times. It is one call now, and the view is as it was."""
    url, view, _, _ = live
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    calls: list[str] = []
    call = view._call

    def counted(participant, name, *args):
        calls.append(name)
        return call(participant, name, *args)

    monkeypatch.setattr(view, "_call", counted)
    reply = httpx.post(f"{url}/api/arm", headers={"X-Token": info["token"], "X-Tab": "tab-1"})
    assert reply.status_code == 200, reply.text
    assert calls == ["open_screen"], calls
    opened = reply.json()
    assert opened["view"].startswith("/arm/") and opened["take"] is None and not opened["recording"]
    assert view.participant_for(opened["view"].split("/")[2]) == info["participant"]  # the key is the front's too


def test_each_participant_drags_and_records_in_their_own_worker_and_its_events_are_kept(live):
    url, view, store, env = live
    people = pair_on_two_workers(url, view)
    points = towards(env, "D", 8)

    async def run():
        tabs = [await open_view(url, path) for _, _, path in people]
        echoes = []
        for (number, token, _), (ws, owner) in zip(people, tabs):
            headers = {"X-Token": token, "X-Tab": "tab-1"}
            start = await asyncio.to_thread(httpx.post, f"{url}/api/arm/record", headers=headers,
                                            json={"action": "start"})
            assert start.status_code == 200 and start.json()["recording"]
            await ws.send(gizmo_message(owner, phase="start"))
            for p in points[1:]:
                echoes.append(await echo(ws, gizmo_message(owner, p), 5.0))
            await ws.send(gizmo_message(owner, phase="end"))
            stop = await asyncio.to_thread(httpx.post, f"{url}/api/arm/record", headers=headers,
                                           json={"action": "stop"})
            assert stop.status_code == 200 and stop.json()["take"]["samples"] > 1
        for ws, _ in tabs:
            await ws.close()
        return echoes

    echoes = asyncio.run(run())
    assert all(e is not None and e < 5.0 for e in echoes), echoes  # every drag answered, in either worker
    for number, _, _ in people:
        take = view.take(number)
        assert take is not None and len(take["t"]) == len(take["q"]) > 1
        assert np.linalg.norm(np.subtract(take["q"][-1], take["q"][0])) > 0.05  # the take moved the arm
        # the worker's own events (a drag's grab and release) reach the study's events log
        logged = events_of(store, number)
        assert "grab" in logged and "release" in logged, logged


def test_a_killed_worker_is_started_again_and_only_its_participants_notice(live):
    url, view, store, env = live
    (victim, victim_token, victim_path), (bystander, bystander_token, bystander_path) = pair_on_two_workers(url, view)
    points = towards(env, "C", 6)
    victim_headers = {"X-Token": victim_token, "X-Tab": "tab-1"}
    bystander_headers = {"X-Token": bystander_token, "X-Tab": "tab-1"}
    assert httpx.post(f"{url}/api/arm/record", headers=victim_headers, json={"action": "start"}).status_code == 200
    restarts = view.restarts
    pid = view.pids()[view._workers.index(view._route(victim))]

    async def run():
        ws, owner = await open_view(url, bystander_path)
        assert await echo(ws, gizmo_message(owner, points[1]), 5.0) is not None
        os.kill(pid, signal.SIGKILL)
        during = [await echo(ws, gizmo_message(owner, p), 5.0) for p in points[2:]]  # the other worker's down
        state = await asyncio.to_thread(httpx.get, f"{url}/api/arm/take", headers=bystander_headers)
        await ws.close()
        return during, state

    during, state = asyncio.run(run())
    assert all(d is not None and d < 2.0 for d in during), during
    assert state.status_code == 404 and "no take recorded" in state.json()["detail"]  # answered by its worker

    deadline = time.monotonic() + 60
    replies = []
    while time.monotonic() < deadline:  # the victim's calls: refused as unavailable (503) until it is up again
        reply = httpx.get(f"{url}/api/arm/take", headers=victim_headers)
        replies.append(reply.status_code)
        if reply.status_code != 503:
            break
        assert reply.status_code == 503 and reply.headers["retry-after"] and reply.json()["detail"], reply.text
        time.sleep(0.2)
    assert 503 in replies and replies[-1] == 404, replies  # up again, and the take that worker held is gone
    assert view.restarts == restarts + 1 and view.pids()[view._workers.index(view._route(victim))] != pid

    async def again():  # the same link's 3D view works, in the new worker
        ws, owner = await open_view(url, victim_path)
        seen = await echo(ws, gizmo_message(owner, points[2]), 5.0)
        await ws.close()
        return seen

    assert asyncio.run(again()) is not None
    assert "3D view restarted" in events_of(store, victim)
    assert "3D view restarted" not in events_of(store, bystander)


def test_workers_end_when_the_servers_process_is_killed(tmp_path):
    """Nothing is left running when the API's process dies without closing the view (SIGKILL, out of memory)."""
    import subprocess
    import sys

    code = ("import os, signal, sys; from asqrl.envs import get_environment; "
            "from asqrl.study.arm.workers import ArmWorkers; "
            "view = ArmWorkers(get_environment('franka', pairs=60).arm, 2); "
            "print(*view.pids(), flush=True); os.kill(os.getpid(), signal.SIGKILL)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr
    pids = [int(p) for p in done.stdout.split()]
    assert len(pids) == 2

    def alive(pid: int) -> bool:
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
        except FileNotFoundError:
            return False

    deadline = time.monotonic() + 10
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids), pids  # each saw its pipe close and ended


def test_a_new_tolerance_passes_over_a_worker_whose_pipe_just_broke():
    """The study's tolerance is sent to every worker that is up; one that ended a moment ago (its reader has not yet
    seen it) has a broken pipe, and setting the tolerance must not fail for that: its next start is given it."""
    from asqrl.study.arm.workers import ArmWorkers, _Worker

    class Pipe:
        def __init__(self, broken: bool) -> None:
            self.broken, self.sent = broken, []

        def send(self, message) -> None:
            if self.broken:
                raise BrokenPipeError(32, "Broken pipe")
            self.sent.append(message)

    front = object.__new__(ArmWorkers)  # the front's state only: no processes
    front._tolerance = 0.02
    front._workers = [_Worker(0), _Worker(1)]
    for worker, broken in zip(front._workers, (True, False)):
        worker.conn = Pipe(broken)
        worker.up.set()
    front.tolerance = 0.035
    assert front.tolerance == 0.035
    assert front._workers[1].conn.sent == [(None, "tolerance", (0.035,))]
