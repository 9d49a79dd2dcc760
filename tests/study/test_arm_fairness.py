"""The 3D view is fair: one participant's flood of gizmo updates or drag starts, sent as an attacker would through
the relay, delays nobody else's drag or scene, and a flood of drag starts writes one grab."""

import asyncio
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
    with live_study(tmp_path_factory.mktemp("fair")) as (url, view, store, env):
        yield url, view, store, env


def join(url: str, tab: str = "tab-1") -> tuple[int, str]:
    """A new participant and their 3D view's path (``/arm/KEY/``)."""
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    arm = httpx.post(f"{url}/api/arm", headers={"X-Token": info["token"], "X-Tab": tab}).json()
    return info["participant"], arm["view"]


def targets(env, n: int) -> np.ndarray:
    """``n`` points the cup can be dragged to, back and forth between the start and target D."""
    ends = env.arm.scene.endpoints
    start, goal = np.asarray(ends.start, dtype=float), np.asarray(ends.targets["D"], dtype=float)
    s = np.abs(np.sin(np.linspace(0.0, 20.0, n)))[:, None]
    return start + s * (goal - start)


def test_a_flood_of_gizmo_updates_delays_no_one_elses_drag_during_it_or_after(live):
    url, view, _, env = live
    _, flooder_path = join(url)
    _, bystander_path = join(url)
    points = targets(env, 7)[1:]

    async def run():
        flooder, owner = await open_view(url, flooder_path)
        bystander, mine = await open_view(url, bystander_path)
        assert await echo(bystander, gizmo_message(mine, points[0]), 5.0) is not None  # idle: answered
        frames = [gizmo_message(owner, p) for p in targets(env, 3000)]
        start = time.monotonic()
        for frame in frames:  # 3,000 frames as fast as the socket takes them
            await flooder.send(frame)
        sent = time.monotonic() - start
        during = await echo(bystander, gizmo_message(mine, points[1]), 5.0)  # the flood still being taken in
        await flooder.close()  # and gone: whatever it left queued must not hold anyone up
        after = [await echo(bystander, gizmo_message(mine, p), 5.0) for p in points[2:]]
        await bystander.close()
        return sent, during, after

    sent, during, after = asyncio.run(run())
    assert during is not None and during < 2.0, (sent, during)
    assert all(a is not None and a < 2.0 for a in after), after


def test_a_flood_of_drag_starts_writes_one_grab_and_delays_no_new_tab(live):
    url, view, store, _ = live
    number, path = join(url)
    _, newcomer_path = join(url)

    async def run():
        ws, owner = await open_view(url, path)
        for _ in range(600):  # 300 a second: under the rate at which the relay closes a tab as no page
            await ws.send(gizmo_message(owner, phase="start"))
            await asyncio.sleep(1 / 300)
        start = time.monotonic()
        newcomer, _ = await open_view(url, newcomer_path, seconds=10.0)  # a new tab gets its scene meanwhile
        scene_s = time.monotonic() - start
        await newcomer.close()
        await asyncio.sleep(1.5)  # a person lets go a moment later
        await ws.send(gizmo_message(owner, phase="end"))
        await asyncio.sleep(1.0)
        await ws.close()
        return scene_s

    scene_s = asyncio.run(run())
    assert scene_s < 3.0, scene_s
    events = [e["event"] for e in store.events() if e["participant"] == number]
    assert events.count("grab") == 1 and events.count("release") == 1, events


class _Gizmo:  # a tab's gizmo, for turns submitted directly
    position, wxyz = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)


def test_each_participants_drags_take_turns_and_only_the_latest_pose_is_solved(live):
    url, view, _, env = live
    number, _ = join(url)
    other, _ = join(url)
    turns: list[int] = []
    session, elsewhere = view.session(number), view.session(other)
    work = view.drags._work

    def slow(turn):  # every turn takes 50 ms, as a hard IK would
        turns.append(turn.session.participant)
        time.sleep(0.05)
        work(turn)

    view.drags._work = slow
    try:
        points = targets(env, 200)
        before = view.drags.turns
        for p in points:  # a backlog of 200 updates from one participant, then one from another
            view.drags.submit(session, _Gizmo(), p, np.array([1.0, 0, 0, 0]), "update")
        view.drags.submit(elsewhere, _Gizmo(), points[50], np.array([1.0, 0, 0, 0]), "update")
        deadline = time.monotonic() + 3.0
        while (other not in turns or view.drags._waiting or view.drags.turns - before < len(turns)) and time.monotonic() < deadline:
            time.sleep(0.01)  # until the other's turn came and every turn begun has finished
    finally:
        view.drags._work = work
    assert other in turns[:3], turns  # the other participant's drag is not behind the backlog
    assert turns.count(number) <= 3, turns  # the backlog is solved as its latest pose, not 200 times
    assert np.linalg.norm(view._tool(session.q) - points[-1]) < 0.02  # and that is where the arm went
