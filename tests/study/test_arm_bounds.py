"""The relay bounds what one tab can make the 3D view do: a few websockets per view key, only well-formed messages
of the allowed types, and only so many a second; and a take is sampled at a fixed rate whatever the drags."""

import asyncio
import time

import msgspec
import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")

import httpx  # noqa: E402
import viser  # noqa: E402
import websockets  # noqa: E402
from study_helpers import camera_message, gizmo_message, live_study, open_view  # noqa: E402
from viser import _messages  # noqa: E402
from viser.infra._messages import Message  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with live_study(tmp_path_factory.mktemp("bounds")) as (url, view, store, env):
        yield url, view, store, env


@pytest.fixture
def reached(monkeypatch):
    """Every frame that reaches viser's decoder, as it came (before viser tries it)."""
    frames: list[bytes] = []
    original = Message.deserialize.__func__

    def spy(cls, raw):
        frames.append(raw)
        return original(cls, raw)

    monkeypatch.setattr(Message, "deserialize", classmethod(spy))
    return frames


def join(url: str) -> tuple[int, str]:
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    arm = httpx.post(f"{url}/api/arm", headers={"X-Token": info["token"], "X-Tab": "tab-1"}).json()
    return info["participant"], arm["view"]


def socket_url(url: str, path: str) -> str:
    return url.replace("http://", "ws://") + path.rstrip("/")


def test_a_view_key_takes_three_websockets_at_once_and_refuses_a_fourth(live):
    url, _, _, _ = live
    _, path = join(url)

    async def run():
        tabs = [await websockets.connect(socket_url(url, path), subprotocols=[SUBPROTOCOL]) for _ in range(3)]
        with pytest.raises(websockets.exceptions.InvalidStatus):  # refused before it is accepted
            await websockets.connect(socket_url(url, path), subprotocols=[SUBPROTOCOL])
        await tabs[0].close()
        await asyncio.sleep(0.3)
        again = await websockets.connect(socket_url(url, path), subprotocols=[SUBPROTOCOL])  # a place is free
        for ws in [again, *tabs[1:]]:
            await ws.close()

    asyncio.run(run())


def test_websockets_opened_and_closed_in_a_loop_are_refused_past_a_burst_and_delay_no_new_tab(live):
    """Each open has viser build a whole scene: a participant opening and closing sockets (within 3 at once) as
    fast as they can gets a burst of them, then one every 2 s; another participant's new tab meanwhile gets its
    scene at once."""
    from asqrl.study.arm.relay import OPEN_BURST, OPEN_RATE

    url, _, _, _ = live
    _, path = join(url)
    _, other = join(url)

    async def run():
        opened = refused = 0
        start = time.monotonic()
        while time.monotonic() - start < 1.5:
            try:
                ws = await websockets.connect(socket_url(url, path), subprotocols=[SUBPROTOCOL])
            except websockets.exceptions.InvalidStatus:  # refused before it is accepted
                refused += 1
                continue
            opened += 1
            await ws.send(camera_message())  # its scene is built
            await ws.close()
        began = time.monotonic()
        newcomer, _ = await open_view(url, other, seconds=5.0)
        scene_s = time.monotonic() - began
        await newcomer.close()
        await asyncio.sleep(1.0 / OPEN_RATE)
        again = await websockets.connect(socket_url(url, path), subprotocols=[SUBPROTOCOL])  # the budget refilled
        await again.close()
        return opened, refused, scene_s

    opened, refused, scene_s = asyncio.run(run())
    assert opened <= OPEN_BURST + 1 and refused > 0, (opened, refused)
    assert scene_s < 3.0, scene_s


def test_a_newcomers_scene_is_built_before_a_crowds_reloads():
    """Scenes are built one at a time: with ten reloads of one participant's tabs waiting (each within the
    participant's budgets), someone opening their first view is next, not eleventh; every scene is built once."""
    import threading

    from asqrl.study.arm.admission import SceneQueue

    built: list[int] = []
    first = threading.Event()

    def build(participant, client, asked):
        first.wait(5.0)  # the first scene takes a while, so that the others queue behind it
        built.append(participant)

    scenes = SceneQueue(build)
    try:
        for _ in range(11):  # participant 1: a first scene, then ten reloads
            scenes.put(1, object())
        scenes.put(2, object())  # participant 2's first scene, last to come
        first.set()
        deadline = time.monotonic() + 5.0
        while len(built) < 12 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        scenes.close()
    assert built == [1, 2] + [1] * 10, built


def test_malformed_messages_of_allowed_types_are_dropped_before_viser(live, reached):
    url, _, _, _ = live
    _, path = join(url)
    good = camera_message(0.2)
    camera = msgspec.msgpack.decode(good)
    bad = [msgspec.msgpack.encode(m) for m in (
        {"type": "ViewerCameraMessage"},  # no fields at all
        {**camera, "fov": "wide"},  # a field of the wrong type
        {**camera, "position": [0.0, 1.0]},  # a tuple of the wrong length
        {**camera, "look_at": [float("nan"), 0.0, 0.0]},  # not a finite number
        {**camera, "extra": 1},  # a field viser does not know
        {"type": "TransformControlsUpdateMessage", "name": "/cup"},
        {"type": "TransformControlsUpdateMessage", "name": "/cup", "wxyz": [1, 0, 0, 0], "position": [0, 0, 1e400]},
        {"type": "TransformControlsDragStartMessage"},
        {"type": "TransformControlsDragEndMessage", "name": 7},
    )]

    async def run():
        ws, _ = await open_view(url, path)
        before = len(reached)
        for frame in bad:
            await ws.send(frame)
        await ws.send(good)  # frames are relayed in order: once this one is in, all earlier ones are
        deadline = time.monotonic() + 5
        while good not in reached[before:] and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        await ws.close()
        return reached[before:]

    arrived = asyncio.run(run())
    assert good in arrived  # the connection is still up and relaying
    assert not set(bad) & set(arrived)


def test_a_participants_updates_reach_viser_at_most_so_many_a_second_and_the_last_still_comes(live, reached):
    url, _, _, env = live
    _, path = join(url)
    ends = env.arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["D"], 600)

    async def run():
        ws, owner = await open_view(url, path)
        before = len(reached)
        start = time.monotonic()
        for p in points:  # 300 a second: more than the budget, less than a tab may send before it is closed
            await ws.send(gizmo_message(owner, p))
            await asyncio.sleep(1 / 300)
        await ws.send(gizmo_message(owner, phase="end"))  # the drag's end: its last update is sent first
        seconds = time.monotonic() - start
        await asyncio.sleep(0.5)
        ws.close_timeout = 0.5  # unread scene frames fill the tab's queue: a closing handshake would wait 10 s
        await ws.close()
        return seconds, reached[before:]

    seconds, arrived = asyncio.run(run())
    from asqrl.study.arm.relay import UPDATE_RATE

    assert len(arrived) <= UPDATE_RATE * (seconds + 1) + 5, (len(arrived), seconds)  # a bucket of UPDATE_RATE
    last, end = (msgspec.msgpack.decode(f) for f in arrived[-2:])
    assert end["type"] == "TransformControlsDragEndMessage"  # the latest update, held back for the rate, still came
    from asqrl.study.arm.drag import GIZMO_LIFT

    # the gizmo's, GIZMO_LIFT above the cup's point (study_helpers.gizmo_message)
    assert last["type"] == "TransformControlsUpdateMessage" and np.allclose(last["position"],
                                                                           points[-1] + [0.0, 0.0, GIZMO_LIFT])


def test_a_tabs_next_update_waits_for_viser_to_answer_its_last(live, reached, monkeypatch):
    """With each solve taking 0.1 s (a busy worker), a tab dragging at 60 updates a second has about one update in
    viser per solve, not its budget's 30 a second: the ones in between would never be solved, only decoded. The last
    still comes before the drag's end."""
    from asqrl.study.arm.reach import Reach

    url, _, _, env = live
    _, path = join(url)
    ends = env.arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["B"], 90)
    solve = Reach.solve

    def slow(self, *args, **kwargs):
        time.sleep(0.1)
        return solve(self, *args, **kwargs)

    async def run():
        ws, owner = await open_view(url, path)
        monkeypatch.setattr(Reach, "solve", slow)
        before = len(reached)
        start = time.monotonic()
        for p in points:
            await ws.send(gizmo_message(owner, p))
            await asyncio.sleep(1 / 60)
        await ws.send(gizmo_message(owner, phase="end"))
        seconds = time.monotonic() - start
        await asyncio.sleep(0.5)
        ws.close_timeout = 0.5
        await ws.close()
        return seconds, reached[before:]

    seconds, arrived = asyncio.run(run())
    kinds = [msgspec.msgpack.decode(f)["type"] for f in arrived]
    updates = kinds.count("TransformControlsUpdateMessage")
    assert updates <= seconds / 0.1 + 4, (updates, seconds)  # one per solve (and one per ANSWER_WAIT at most)
    assert updates >= seconds / 0.2 - 2, (updates, seconds)  # but the drag goes on
    last, end = (msgspec.msgpack.decode(f) for f in arrived[-2:])
    assert end["type"] == "TransformControlsDragEndMessage" and last["type"] == "TransformControlsUpdateMessage"
    from asqrl.study.arm.drag import GIZMO_LIFT

    assert np.allclose(last["position"], points[-1] + [0.0, 0.0, GIZMO_LIFT])


def test_the_budget_is_the_participants_however_many_tabs_they_open(live, reached):
    """Three tabs of one participant (the most they may have) share one budget: three times as many tabs is not
    three times as many updates in viser."""
    url, _, _, env = live
    _, path = join(url)
    ends = env.arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["C"], 100)

    async def run():
        tabs = [await open_view(url, path) for _ in range(3)]
        before = len(reached)
        start = time.monotonic()
        for p in points:  # each tab 200 a second
            for ws, owner in tabs:
                await ws.send(gizmo_message(owner, p))
            await asyncio.sleep(1 / 200)
        seconds = time.monotonic() - start
        await asyncio.sleep(0.3)
        for ws, _ in tabs:
            ws.close_timeout = 0.5  # unread scene frames fill the tab's queue: a closing handshake would wait 10 s
            await ws.close()
        return seconds, reached[before:]

    seconds, arrived = asyncio.run(run())
    from asqrl.study.arm.relay import UPDATE_RATE

    updates = [f for f in arrived if msgspec.msgpack.decode(f)["type"] == "TransformControlsUpdateMessage"]
    assert len(updates) <= UPDATE_RATE * (seconds + 1) + 10, (len(updates), seconds)


def test_a_tab_that_floods_or_sends_what_no_page_sends_is_closed(live):
    from asqrl.study.arm.relay import MAX_FRAME

    url, view, _, env = live
    _, path = join(url)
    ends = env.arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["D"], 3000)
    junk = msgspec.msgpack.encode(_messages.ShareUrlRequest().as_serializable_dict())

    async def closed_by(frames) -> int | None:
        ws, owner = await open_view(url, path)
        try:
            for frame in frames(owner):
                await ws.send(frame)
            await asyncio.wait_for(ws.wait_closed(), 5)
        except websockets.exceptions.ConnectionClosed:
            pass
        except asyncio.TimeoutError:
            await ws.close()
            return None
        return ws.close_code

    flood = asyncio.run(closed_by(lambda owner: (gizmo_message(owner, p) for p in points)))  # in one burst
    garbage = asyncio.run(closed_by(lambda owner: [junk] * 400))  # past JUNK_LIMIT's burst
    huge = asyncio.run(closed_by(lambda owner: [b"\x00" * (MAX_FRAME + 1)]))  # one frame over the largest allowed
    assert flood == 1008 and garbage == 1008 and huge == 1009, (flood, garbage, huge)


def test_the_frame_limit_is_the_participants_however_many_tabs_they_open(live):
    """Three tabs of one participant each sending 400 frames at once (half of a tab's old burst, so none was closed)
    go past the participant's one limit together: a tab is closed (1008), and another participant is not."""
    from asqrl.study.arm.relay import FRAME_LIMIT

    url, _, _, env = live
    _, path = join(url)
    _, other = join(url)
    ends = env.arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["E"], 400)
    assert 3 * len(points) > 2 * FRAME_LIMIT + 100 and len(points) < 2 * FRAME_LIMIT

    async def run():
        tabs = [await open_view(url, path) for _ in range(3)]
        bystander, owner = await open_view(url, other)
        for ws, tab_owner in tabs:
            for p in points:
                try:
                    await ws.send(gizmo_message(tab_owner, p))
                except websockets.exceptions.ConnectionClosed:
                    break
        for _ in range(30):  # read at the participant's share of the server's intake, which others' sending halves
            await asyncio.sleep(0.1)
            if 1008 in [ws.close_code for ws, _ in tabs]:
                break
        codes = [ws.close_code for ws, _ in tabs]
        for p in points[:20]:  # the other participant's tab is open and takes frames as before
            await bystander.send(gizmo_message(owner, p))
        await asyncio.sleep(0.3)
        still = bystander.close_code
        for ws, _ in [*tabs, (bystander, owner)]:
            ws.close_timeout = 0.5
            await ws.close()
        return codes, still

    codes, still = asyncio.run(run())
    assert 1008 in codes, codes
    assert still is None


def test_a_revoked_keys_sockets_close_at_once_even_idle(live):
    """Another tab taking over (a fresh X-Tab) revokes the view's key: the old key's sockets close then, not at
    their next frame, so rotating tabs cannot pile up open sockets."""
    url, _, _, _ = live
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()

    def view_for(tab: str) -> str:
        return httpx.post(f"{url}/api/arm", headers={"X-Token": info["token"], "X-Tab": tab}).json()["view"]

    async def drained(ws) -> None:  # what the server still sends, until it closes the socket
        try:
            while True:
                await ws.recv()
        except websockets.exceptions.ConnectionClosed:
            return

    async def run():
        old = [(await open_view(url, view_for("tab-a")))[0] for _ in range(3)]
        fresh = view_for("tab-b")  # takes over: tab-a's key is revoked
        started = time.monotonic()
        for ws in old:  # idle (no frame sent), and closed all the same
            await asyncio.wait_for(drained(ws), 5)
        waited = time.monotonic() - started
        ws, _ = await open_view(url, fresh)  # and their places are free again
        await ws.close()
        return waited

    assert asyncio.run(run()) < 3.0


def test_a_take_is_sampled_at_a_fixed_rate_from_the_latest_solved_pose(live):
    from asqrl.study.arm.recording import SAMPLE_RATE

    _, view, _, env = live
    number = 10_000  # a participant of the view alone: no tab, no server
    ends = env.arm.scene.endpoints
    goal = np.asarray(ends.targets["D"], dtype=float)
    view.record(number, "start")
    moves = []
    for s in np.linspace(0.2, 1.0, 4):  # four drags' worth, a quarter of a second apart
        time.sleep(0.25)
        view.move(number, ends.start + s * (goal - ends.start))
        moves.append(view.session(number).q.copy())
    time.sleep(0.1)
    view.record(number, "stop")
    take = view.take(number)
    t, q = np.array(take["t"]), np.array(take["q"])
    assert np.allclose(t[:-1], np.arange(len(t) - 1) / SAMPLE_RATE)  # on the grid, then the end
    assert abs(len(t) - t[-1] * SAMPLE_RATE) <= 2, (len(t), t[-1])  # about 30 a second, not one per move
    reached = [np.flatnonzero(np.all(np.isclose(q, m), axis=1)) for m in moves]
    assert all(len(r) >= 2 for r in reached)  # each pose is held until the next one is solved
    assert np.allclose(q[-1], moves[-1])
    view.record(number, "redo")



def test_the_relays_schemas_are_viser_1_1_1s_messages():
    import dataclasses
    import typing

    from asqrl.study.arm.relay import ALLOWED, SCHEMAS

    def shape(kind):  # typing.Tuple[float, float] and tuple[float, float] alike
        return (typing.get_origin(kind) or kind, typing.get_args(kind))

    assert set(SCHEMAS) == ALLOWED
    for name, schema in SCHEMAS.items():
        declared = getattr(_messages, name)
        hints = typing.get_type_hints(declared)
        theirs = {f.name: shape(hints[f.name]) for f in dataclasses.fields(declared) if f.init}
        assert {k: shape(v) for k, v in typing.get_type_hints(schema).items()} == theirs, name


def _read(intake, senders: dict[int, float], seconds: float, monkeypatch) -> dict[int, list[float]]:
    """When each participant's frames are read by ``intake``, each sending ``senders[p]`` frames a second (the
    frames not yet read wait in their socket), on a simulated clock."""
    import heapq
    import types

    from asqrl.study.arm import relay

    clock = [0.0]
    monkeypatch.setattr(relay, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    sent = {who: 0 for who in senders}  # frames read so far
    read: dict[int, list[float]] = {who: [] for who in senders}
    due = [(0.0, who) for who in senders]  # when each participant's relay next tries to read
    while due:
        clock[0], who = heapq.heappop(due)
        if clock[0] > seconds:
            break
        arrives = sent[who] / senders[who]  # when their next frame has come
        if arrives > clock[0]:  # nothing waits to be read: the relay waits for it
            heapq.heappush(due, (arrives, who))
            continue
        pause = intake.wait(who)
        if pause:
            heapq.heappush(due, (clock[0] + pause, who))
            continue
        sent[who] += 1
        read[who].append(clock[0])
        heapq.heappush(due, (clock[0], who))
    return read


def test_the_servers_intake_is_shared_and_a_crowd_of_pages_is_never_held_back(monkeypatch):
    """18 participants each just under their own frame limit are read no faster than :data:`INTAKE_RATE` together,
    an equal share each, and held back for HELD_FOR s with a share over a page's, they are no page (closed); 40 are
    only slowed; one flooding beside three who send a few takes what they leave; 50 dragging at 30 Hz with a camera
    update a second, and one page beside the flood, wait for none of their frames and are never taken for no page."""
    from asqrl.study.arm.relay import FRAME_LIMIT, INTAKE_RATE, Intake

    intake = Intake()
    flood = _read(intake, {who: FRAME_LIMIT - 1 for who in range(18)}, 3.0, monkeypatch)
    assert all(intake.no_page(who) for who in flood)  # a share of 111 a second, more than a page sends: closed
    late = [sum(1 for t in times if t >= 1.0) for times in flood.values()]  # past the first second's bursts
    assert sum(late) <= 2.0 * INTAKE_RATE * 1.02, sum(late)
    assert max(late) <= 1.1 * min(late), late

    intake = Intake()
    crowd = _read(intake, {who: 31.0 for who in range(50)}, 3.0, monkeypatch)
    assert all(len(times) >= 3 * 31 - 1 for times in crowd.values()), sorted(map(len, crowd.values()))[:3]
    assert not any(intake.no_page(who) for who in crowd)

    intake = Intake()
    many = _read(intake, {who: FRAME_LIMIT - 1 for who in range(40)}, 3.0, monkeypatch)
    assert not any(intake.no_page(who) for who in many)  # a share of 50, under a page's: only slowed

    alone = _read(Intake(), {0: 10 * INTAKE_RATE, 1: 5.0, 2: 5.0, 3: 5.0}, 2.0, monkeypatch)
    assert len(alone[0]) >= 0.8 * 2.0 * INTAKE_RATE, len(alone[0])  # what the others leave, not a quarter

    intake = Intake()
    beside = _read(intake, {**{who: FRAME_LIMIT - 1 for who in range(18)}, 99: 50.0}, 3.0, monkeypatch)
    assert not intake.no_page(99)
    assert len(beside[99]) >= 3 * 50 - 1
    assert max(b - a for a, b in zip(beside[99], beside[99][1:])) < 1 / 50 + 1e-6  # each read as it came


def test_many_participants_each_under_their_limit_are_read_at_the_servers_intake(live, monkeypatch):
    """Eight participants each sending 250 frames at once (within their own limit's burst, so none is closed) are
    read together at no more than the server's intake, then in equal shares, and nobody is closed; another who sends
    a few meanwhile is read as they come. The rest wait unread in their sockets."""
    from asqrl.study.arm import relay

    url, view, _, env = live
    rate = 400.0
    monkeypatch.setattr(view, "intake", relay.Intake(rate))
    reads: list[tuple[float, str]] = []
    allowed = relay.allowed

    def counted(frame):
        reads.append((time.monotonic(), msgspec.msgpack.decode(frame).get("owner", "")))
        return allowed(frame)

    monkeypatch.setattr(relay, "allowed", counted)
    ends = env.arm.scene.endpoints
    points = np.linspace(ends.start, ends.targets["F"], 250)

    async def run():
        tabs = [await open_view(url, join(url)[1]) for _ in range(8)]
        bystander, mine = await open_view(url, join(url)[1])
        sent = []
        for ws, owner in tabs:
            for p in points:
                await ws.send(gizmo_message(owner, p))
        for p in points[:5]:
            await asyncio.sleep(0.1)
            sent.append(time.monotonic())
            await bystander.send(gizmo_message(mine, p))
        await asyncio.sleep(1.0)
        codes = [ws.close_code for ws, _ in [*tabs, (bystander, mine)]]
        view.intake = relay.Intake()  # the rest read at once, so that closing waits for no backlog
        for ws, _ in [*tabs, (bystander, mine)]:
            ws.close_timeout = 1
        await asyncio.gather(*(ws.close() for ws, _ in [*tabs, (bystander, mine)]))
        return [owner for _, owner in tabs], mine, sent, codes

    owners, mine, sent, codes = asyncio.run(run())
    assert codes == [None] * 9, codes
    flood = [(t, owner) for t, owner in reads if owner in owners]
    first = flood[0][0]
    second = [owner for t, owner in flood if t < first + 1.0]
    assert len(second) <= 1.5 * rate, len(second)  # 73eaa82 read all 2,000 at once
    later = [owner for t, owner in flood if first + 0.5 <= t < first + 1.2]  # past the first to take what was left
    shares = [later.count(owner) for owner in owners]
    assert min(shares) >= 0.5 * max(shares) > 0, shares
    seen = [t for t, owner in reads if owner == mine][-5:]
    assert len(seen) == 5 and max(t - s for s, t in zip(sent, seen)) < 0.25, (sent, seen)
