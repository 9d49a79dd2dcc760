"""The 3D view's relay: only the page's messages reach viser, and a connection is its participant's by
construction (a per-connection secret), never by the order in which tabs connect."""

import asyncio
import threading
import time

import numpy as np
import pytest

pytest.importorskip("fastapi")
viser = pytest.importorskip("viser")
websockets = pytest.importorskip("websockets")
msgspec = pytest.importorskip("msgspec")

from viser import _messages  # noqa: E402
from viser.infra._messages import Message  # noqa: E402

from asqrl.study.arm.relay import ALLOWED, RELAY_HEADER, client_page, message_type  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import default_protocol, parse_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    import tomllib

    folder = tmp_path_factory.mktemp("relay")
    protocol = parse_protocol(tomllib.loads(default_protocol()))
    env = get_environment("franka", pairs=60)
    view = ArmView(env.arm)
    store = Store(folder / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env, view)
    app.state.study.prepare()
    with running(app) as url:
        yield url, view
    view.close()
    store.close()


def open_arm(url):
    import httpx

    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    arm = httpx.post(f"{url}/api/arm", headers={"X-Token": info["token"]}).json()
    return info["participant"], arm["view"].strip("/")  # "arm/KEY"


def encode(message) -> bytes:
    return msgspec.msgpack.encode(message.as_serializable_dict())


def camera(x=0.0) -> bytes:
    return encode(_messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(x, -1.0, 1.0), fov=0.9,
                                                near=0.01, far=100.0, image_height=600, image_width=800,
                                                look_at=(0.4, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0)))


def ws_url(url, path):
    return url.replace("http://", "ws://") + "/" + path


def wait_for(condition, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def test_the_relay_passes_only_the_pages_messages(live, monkeypatch, share_tunnel_calls):
    url, view = live
    participant, path = open_arm(url)
    reached: list[str] = []
    original = Message.deserialize.__func__

    def spy(cls, raw):  # every frame that reaches viser's server, whatever its type
        decoded = original(cls, raw)
        reached.append(type(decoded).__name__)
        return decoded

    monkeypatch.setattr(Message, "deserialize", classmethod(spy))
    others = sorted({m.__name__ for m in Message.get_subclasses()} - ALLOWED)
    assert {"ShareUrlRequest", "ShareUrlDisconnect", "GuiUpdateMessage", "FileTransferStartUpload"} <= set(others)

    async def run():
        async with websockets.connect(ws_url(url, path), subprotocols=[SUBPROTOCOL]) as ws:
            await ws.send(camera())
            await ws.send(encode(_messages.ShareUrlRequest()))
            await ws.send(encode(_messages.ShareUrlDisconnect()))
            for name in others:  # every other message type viser defines
                await ws.send(msgspec.msgpack.encode({"type": name}))
            await ws.send(b"\xc1 not msgpack")
            await ws.send("a text frame")
            await ws.send(camera(0.1))  # frames are relayed in order: once this one is in, all earlier ones are
            assert await asyncio.to_thread(wait_for, lambda: reached.count("ViewerCameraMessage") >= 2, 10)

    asyncio.run(run())
    assert set(reached) == {"ViewerCameraMessage"}, reached  # the allowed ones did arrive, nothing else
    assert share_tunnel_calls == []
    assert message_type(encode(_messages.ShareUrlRequest())) == "ShareUrlRequest"


def test_a_direct_connection_to_viser_is_closed_right_after_its_handshake_and_gets_no_ones_scene(live):
    url, view = live
    participant, path = open_arm(url)

    def scenes():
        return {n: set(view.session(n).clients) for n in range(1, participant + 1)}

    async def run():
        before = scenes()
        # the participant's tab is connecting (through the relay) when a local process connects to viser directly
        async with websockets.connect(ws_url(url, path), subprotocols=[SUBPROTOCOL]) as tab:
            for headers in ({}, {RELAY_HEADER: "a-guessed-secret"}):
                known = set(view.server.get_clients())
                async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=[SUBPROTOCOL],
                                              additional_headers=headers) as direct:
                    with pytest.raises(websockets.exceptions.ConnectionClosed) as closed:
                        async with asyncio.timeout(3):
                            await direct.send(camera())
                            while True:  # whatever viser sent before the close, then the close itself
                                await direct.recv()
                    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
                    assert await asyncio.to_thread(wait_for, lambda: set(view.server.get_clients()) <= known, 3)
                    assert scenes() == before  # nobody's scene was built for it
            await tab.send(camera())
            assert await asyncio.to_thread(wait_for, lambda: view.session(participant).clients, 5)

    asyncio.run(run())


def test_tabs_connecting_at_once_each_get_their_own_scene_and_a_silent_one_delays_nobody(live):
    url, view = live
    silent_participant, silent_path = open_arm(url)
    people = [open_arm(url) for _ in range(3)]

    async def silent():
        async with websockets.connect(ws_url(url, silent_path), subprotocols=[SUBPROTOCOL]):
            await asyncio.sleep(6.0)  # connects and never speaks

    async def speaker(path):
        async with websockets.connect(ws_url(url, path), subprotocols=[SUBPROTOCOL]) as ws:
            await ws.send(camera())
            got = 0
            start = time.monotonic()
            while time.monotonic() - start < 4.0:
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                    got += 1
                except asyncio.TimeoutError:
                    pass
            return got

    built: dict[int, float] = {}

    def watch(start):
        while time.monotonic() - start < 6 and len(built) < len(people):
            for number, _ in people:
                if number not in built and view.session(number).clients:
                    built[number] = time.monotonic() - start
            time.sleep(0.01)

    async def run():
        quiet = asyncio.create_task(silent())
        await asyncio.sleep(0.3)  # the silent tab is connected first
        start = time.monotonic()
        watcher = threading.Thread(target=watch, args=(start,))
        watcher.start()
        counts = await asyncio.gather(*(speaker(path) for _, path in people))  # at the same instant
        watcher.join()
        await quiet
        return counts

    counts = asyncio.run(run())
    assert all(c > 0 for c in counts)  # each tab got its scene's messages
    assert sorted(built) == sorted(n for n, _ in people), built
    assert max(built.values()) < 2.0, built  # within 2 s, with a silent tab connected before them
    assert not view.session(silent_participant).clients
    assert wait_for(lambda: not any(view.session(n).clients for n, _ in people), 5)  # closed tabs are dropped


def test_participants_see_no_developer_controls():
    page = client_page().decode("utf-8", "replace")
    start = page.index('<style id="asq-participant-view">')
    end = page.index("</style>", start)
    assert start < end < page.index("</head>")  # in the head, before viser's own code runs
    for selector in ('[data-testid="floating-panel"]', ".mantine-Notifications-root"):
        assert selector in page[start:end]


def test_a_reissued_link_takes_the_arm_from_whoever_held_the_old_one(live):
    import httpx

    url, view = live
    participant, path = open_arm(url)

    async def run():
        async with websockets.connect(ws_url(url, path), subprotocols=[SUBPROTOCOL]) as old_tab:
            await old_tab.send(camera())
            assert await asyncio.to_thread(wait_for, lambda: view.session(participant).clients, 5)
            reply = await asyncio.to_thread(httpx.post, f"{url}/api/admin/participants/{participant}/link",
                                            headers=ADMIN)
            assert reply.status_code == 200
            with pytest.raises(websockets.exceptions.ConnectionClosed):  # closed at once, or at its next frame
                await old_tab.send(camera(0.2))
                for _ in range(200):
                    await asyncio.wait_for(old_tab.recv(), 5)
        assert await asyncio.to_thread(wait_for, lambda: not view.session(participant).clients, 5)

    asyncio.run(run())
    assert httpx.get(f"{url}/{path}/").status_code == 404  # the old view's page is gone too


@pytest.mark.slow
def test_simulated_participants_hold_their_3d_views_open_and_each_gets_their_own(tmp_path):
    """`simulate --arm` at once: every simulated participant's tab gets its scene, and no scene is shared."""
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import default_protocol, parse_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.simulate import simulate
    from asqrl.study.store import Store

    import tomllib

    text = default_protocol().replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
    protocol = parse_protocol(tomllib.loads(text))
    env = get_environment("franka", pairs=60)
    view = ArmView(env.arm)
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", text, env, view)
    mixups, seen = [], {}
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            owners = {}
            for participant, session in list(view._sessions.items()):
                with session.lock:
                    clients = list(session.clients)
                seen.setdefault(participant, set()).update(clients)
                for client in clients:
                    if client in owners:
                        mixups.append((client, owners[client], participant))
                    owners[client] = participant
                if len(clients) > 1:
                    mixups.append((participant, clients))
            time.sleep(0.05)

    with running(app) as url:
        sampler = threading.Thread(target=sample)
        sampler.start()
        result = simulate(url, "admin-secret", 6, 0, 60, concurrent=6, arm=True)
        stop.set()
        sampler.join()
    view.close()
    assert result["took_part_now"] == 6 and len(result["scene_s"]) == 6
    assert all(np.isfinite(result["scene_s"])), result["scene_s"]  # every tab got its scene
    assert not mixups, mixups[:3]
    assert sorted(seen) == list(range(1, 7)) and all(seen.values())  # each participant's own tab was seen
    assert len(set().union(*seen.values())) == sum(len(v) for v in seen.values())  # no client in two scenes
    rows = store.rows()
    assert sum(r["kind"] == "demonstration" for r in rows) == 6 * 3 * 3
    assert {r["answer"]["source"] for r in rows if r["kind"] == "demonstration"} == {"simulated"}
    store.close()


def test_the_shared_arm_model_poses_each_configuration_as_its_own_urdf_would(live):
    """Every tab's arm comes from one loaded URDF (its meshes exported once); poses asked for from many threads
    at once are each the pose of their own configuration (a URDF of its own, one pose at a time, is the
    reference)."""
    from concurrent.futures import ThreadPoolExecutor

    from asqrl.study.arm import ArmModel

    url, view = live
    reference = ArmModel(view.scene.urdf)
    chain = view.chain
    rng = np.random.default_rng(0)
    qs = chain.lower + rng.random((40, chain.dof)) * (chain.upper - chain.lower)
    expected = [reference.poses(q) for q in qs]
    with ThreadPoolExecutor(8) as pool:
        got = list(pool.map(view.model.poses, qs))
    for want, have in zip(expected, got):
        assert np.allclose(np.array([w for w, _ in have]), np.array([w for w, _ in want]), atol=1e-9)
        assert np.allclose(np.array([p for _, p in have]), np.array([p for _, p in want]), atol=1e-9)
    assert len(view.model.meshes) > 0 and all(glb[:4] == b"glTF" for _, glb in view.model.meshes)
