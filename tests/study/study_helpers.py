"""What several study tests need: a demonstration that passes the study's checks (it ends at its target)."""

import contextlib

import numpy as np


def reaching(env, target: str, seconds: float = 2.5, rate: float = 20.0) -> tuple[list, list]:
    """t and q of one of the pool's trajectories to ``target``, sampled at ``rate`` Hz over ``seconds``: a take
    that moves the cup, for long enough, and ends within the tolerance of its target."""
    pool = env.make_pool()
    row = int(np.flatnonzero(np.asarray(pool.info["target"]) == target)[0])
    q = pool.info["q"][row]
    coarse = np.linspace(0, seconds, len(q))
    t = np.arange(0, int(seconds * rate) + 1) / rate
    samples = np.column_stack([np.interp(t, coarse, q[:, j]) for j in range(q.shape[1])])
    return t.tolist(), samples.tolist()


@contextlib.contextmanager
def live_study(folder, protocol_text: str | None = None, with_arm: bool = True, workers: int = 0):
    """A study server in this process on a free port (uvicorn in a thread) with the franka arm in the browser
    (``workers``: in that many worker processes, :class:`asqrl.study.arm.workers.ArmWorkers`; 0: in this one):
    yields (url, view, store, env); the rollouts are learned before it answers."""
    import tomllib

    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import default_protocol, parse_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    text = protocol_text or default_protocol()
    env = get_environment("franka", pairs=60)
    if not with_arm:
        view = None
    elif workers:
        from asqrl.study.arm.workers import ArmWorkers

        view = ArmWorkers(env.arm, workers)
    else:
        view = ArmView(env.arm)
    store = Store(folder / "study.sqlite")
    app = create_app(parse_protocol(tomllib.loads(text)), store, env.arm, "admin-secret", text, env, view)
    app.state.study.prepare()
    try:
        with running(app) as url:
            yield url, view, store, env
    finally:
        if view is not None:
            view.close()
        store.close()


def camera_message(x: float = 0.0) -> bytes:
    """What a browser tab sends first through the relay: its camera (viser then builds the tab's scene)."""
    import msgspec
    from viser import _messages

    message = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(x, -1.0, 1.0), fov=0.9,
                                            near=0.01, far=100.0, image_height=600, image_width=800,
                                            look_at=(0.4, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
    return msgspec.msgpack.encode(message.as_serializable_dict())


def scene_messages(frame: bytes) -> list[dict]:
    """The messages in one frame viser sends a tab (zstd-compressed msgpack after two sizes, binary after)."""
    import msgspec
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + packed], max_output_size=size)
    return msgspec.msgpack.decode(inner).get("messages", [])


def gizmo_message(owner: str, position=None, phase: str = "update") -> bytes:
    """A frame a tab sends while dragging the cup's gizmo (``phase`` start, update or end) in the scene ``owner``."""
    import msgspec

    kind = {"start": "TransformControlsDragStartMessage", "update": "TransformControlsUpdateMessage",
            "end": "TransformControlsDragEndMessage"}[phase]
    message = {"type": kind, "name": "/cup", "owner": owner}
    if phase == "update":  # the cup pulled to ``position``: the gizmo, which sits GIZMO_LIFT above the cup, to above it
        from asqrl.study.arm.drag import GIZMO_LIFT

        message.update(wxyz=[1.0, 0.0, 0.0, 0.0], position=[float(x) for x in np.add(position, [0.0, 0.0, GIZMO_LIFT])])
    return msgspec.msgpack.encode(message)


async def open_view(url: str, path: str, seconds: float = 15.0):
    """A tab's websocket through the relay (``path``: the view's ``/arm/KEY/``), once its scene has come: (the
    websocket, the owner id of its scene, which a gizmo message must echo)."""
    import time

    import viser
    import websockets

    ws = await websockets.connect(url.replace("http://", "ws://") + path.rstrip("/"),
                                  subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
    await ws.send(camera_message())
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for message in scene_messages(await ws.recv()):
            if message.get("type") == "TransformControlsMessage" and message.get("name") == "/cup":
                return ws, message["owner"]
    raise AssertionError("the tab's scene never came")


async def echo(ws, frame: bytes, seconds: float) -> float | None:
    """Send a gizmo update and wait for the tab's arm to move in its own scene: the seconds it took, or None."""
    import asyncio
    import time

    while True:  # what the tab was sent before this update is not its echo
        try:
            await asyncio.wait_for(ws.recv(), 0.05)
        except asyncio.TimeoutError:
            break
    start = time.monotonic()
    await ws.send(frame)
    while (left := start + seconds - time.monotonic()) > 0:
        try:
            messages = scene_messages(await asyncio.wait_for(ws.recv(), left))
        except asyncio.TimeoutError:
            break
        if any(str(m.get("name", "")).startswith("/arm/") for m in messages):
            return time.monotonic() - start
    return None


def key_of(alias: str, protocol=None) -> str:
    """The store's key (:attr:`asqrl.study.protocol.Step.key`) of the step the page calls ``alias`` (its screen's
    ``key``, :meth:`asqrl.study.protocol.Protocol.alias`), under ``protocol`` (the paper's by default)."""
    import re
    import tomllib

    from asqrl.study.protocol import default_protocol, parse_protocol

    protocol = protocol or parse_protocol(tomllib.loads(default_protocol()))
    task = protocol.task_of(alias)
    return alias if task is None else re.sub(r"/t[0-9]+(/[a-z]+(?:/[0-9]+)?)$", rf"/{task.name}\1", alias)


def task_name(screen: dict, protocol=None) -> str:
    """The name of the task a screen belongs to ("" outside any): the screen names none (its ``key`` is the step's
    alias), so this reads it from the alias under ``protocol`` (the paper's by default), as the study file's
    holder can."""
    import tomllib

    from asqrl.study.protocol import default_protocol, parse_protocol

    protocol = protocol or parse_protocol(tomllib.loads(default_protocol()))
    task = protocol.task_of(screen.get("key", ""))
    return task.name if task is not None else ""
