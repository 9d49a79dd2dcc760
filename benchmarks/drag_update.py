"""One drag update's cost in the study server, before and after issue 31 and with issue 32's checked IK, per part,
on the study's FR3.

A drag update is :meth:`ArmView.move`: the IK to the gizmo's point, the arm's joint
poses, viser's setters on every tab's joint frames, and the rest (the point kept
over the table, the gizmo's tilt, the target the cup is at, the take's sample).
One real viser client (a websocket on the view's own port, admitted with the
relay's secret, in a process of its own, its messages read and thrown away) holds
the participant's scene, so the setters do what they do for a browser tab.

- **before**: the view as it was before issue 31, reimplemented here: the IK as
  ``inverse_kinematics`` for 25 iterations a round, up to 6 rounds until the tool
  is within 1 mm (a target out of reach runs all 150); the forward kinematics of
  the time (column blocks at every batch size); yourdfpy's ``update_cfg`` and
  ``get_transform`` for the joint poses; one setter call per frame and value. (Once
  the view's ``_show`` enters the tab's ``atomic()`` itself, both ways get that.)
- **track** (issue 31, as at 7231ea6): :meth:`Chain.track` warm from the arm's pose (at most 6 steps, its result
  never checked); :class:`JointPoses`;
  setters only for the frames a new q moves (the 7 joints' rotations of the 11
  frames' 22 values: viser compares each value with ``np.allclose`` before it
  sends), inside the tab's ``atomic()`` (one wake-up of viser's event loop for the
  arm instead of one per message: each wake-up is a write to its self-pipe).
- **tiers** (issue 32): the view's own IK, :meth:`asqrl.study.arm.reach.Reach.solve` (a warm start of at most 3
  steps, a fallback from the map of poses over the table when it did not converge and the point is within reach,
  else the edge or the pose held, each result checked), with the rest as in **track**.
- **now**: the view as it is: **tiers**' IK, and the view's own setters (:func:`asqrl.study.arm.model.place`: the
  messages viser's setters send, without their per-call type-hint lookup and ``np.allclose``), for the joint frames
  and for the plumb line, shadow and footprint that follow the cup (in **rest**).

The dragged path: the cup taken from the start around the table on a smooth loop
(a few mm per update, as at 30 Hz), its tilt swaying by up to 10 degrees, and every
150 updates a quick pull (2 cm an update) out to the table's far edge, 0.4 m above it and
out of the arm's reach, held there for 10 updates and brought back. The
same path runs ``--rounds`` times for each way, the two interleaved; printed: p50,
p99 and mean over every update of every round, per part, by the wall clock and by
the updating thread's CPU time (what the update costs with a core to itself: on a
shared machine the wall clock also counts the time other processes held the core),
the process's CPU time per update (all its threads: viser's event loop too), and
the IK's iterations (tiers: the tiers' counts instead).

Run: ``.venv/bin/python benchmarks/drag_update.py [--updates 600] [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import threading
import time
from collections import defaultdict

import numpy as np

import asqrl.robots as robots
from asqrl.envs import get_environment
from asqrl.robots import JointPoses

from asqrl.study.arm import ArmModel, ArmView
from asqrl.study.arm.reach import Reached

PARTS = ("ik", "poses", "setters")
WAYS = ("before", "track", "tiers", "now")
TOLERANCE = 1e-3  # metres, as the view's IK_TOLERANCE
FK_BLOCKS_ONLY = 0  # robots.SMALL_BATCH before issue 31: the column-block FK at every batch size


def path(view: ArmView, updates: int) -> tuple[np.ndarray, np.ndarray]:
    """(updates, 3) gizmo positions and (updates, 4) gizmo orientations along the dragged path."""
    start_q = view.start_q
    p0 = view._tool(start_q)
    t = np.arange(updates) / 30.0
    loop = np.column_stack([0.12 * np.sin(0.6 * t), 0.18 * np.sin(0.4 * t), 0.05 * (1 - np.cos(0.8 * t))])
    points = p0 + loop
    sc = view.scene
    low, high = sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2
    far = np.array([[high[0], low[1], sc.table_top + 0.4], [high[0], p0[1], sc.table_top + 0.4]])
    for k, begin in enumerate(range(150, updates - 40, 150)):  # out at 2 cm an update, held, and back
        there = far[k % 2]
        leave, back = points[begin], points[begin + 40]
        steps = np.linspace(0, 1, 16)[1:, None]
        points[begin:begin + 15] = leave + steps * (there - leave)
        points[begin + 15:begin + 25] = there
        points[begin + 25:begin + 40] = there + steps * (back - there)
    sway = np.radians(10.0) * np.sin(0.5 * t)  # the tilt, about the world x axis, after the gizmo's own turn
    base = view._gizmo_wxyz(start_q)
    tilt = np.column_stack([np.cos(sway / 2), np.sin(sway / 2), np.zeros_like(t), np.zeros_like(t)])
    w0, v0, w1, v1 = tilt[:, 0], tilt[:, 1:], base[0], base[1:]
    wxyz = np.column_stack([w0 * w1 - v0 @ v1, w0[:, None] * v1 + w1 * v0 + np.cross(v0, v1)])
    return points, wxyz


def before_ik(view: ArmView, iterations: list):
    axis = "xyz".index(view.scene.upright)

    def ik(q, position, up):
        out = q[None]
        for rounds in range(1, 7):
            out, err = view.chain.inverse_kinematics(position[None], out, link=view.scene.tool, axis=axis,
                                                     direction=up, iterations=25)
            if err[0] < TOLERANCE:
                break
        iterations.append(25 * rounds)
        return out[0]
    return ik


def track_ik(view: ArmView, iterations: list):
    axis = "xyz".index(view.scene.upright)

    def ik(q, position, up):
        out = view.chain.track(q, position, up, link=view.scene.tool, axis=axis, tolerance=TOLERANCE)
        iterations.append(int(out.iterations))
        return out.q
    return ik


def solver(view: ArmView, way: str, iterations: list):
    """The view's ``_solve`` for ``way``: before's and track's IK as the view had them (a pose, taken unchecked),
    or the view's own tiers (counting which tier answered)."""
    if way in ("tiers", "now"):
        own = type(view)._solve.__get__(view)

        def solve(session, goal, up):
            reached = own(session, goal, up)
            iterations.append(reached.tier)
            return reached
        return solve
    ik = (before_ik if way == "before" else track_ik)(view, iterations)
    return lambda session, goal, up: Reached(ik(session.q, goal, up), "warm", 0.0)


def before_poses(view: ArmView):
    """The joint poses from yourdfpy (``update_cfg``, then ``get_transform`` per joint, one pose at a time), and one
    setter call per frame and value, as the view had them."""
    from viser import transforms

    urdf, lock = view.model.urdf, threading.Lock()

    def poses(q):
        with lock:
            urdf.update_cfg(np.asarray(q, dtype=float))
            out = []
            for joint in view.model.joints:
                t = urdf.get_transform(joint.child, joint.parent)
                out.append((tuple(transforms.SO3.from_matrix(t[:3, :3]).wxyz), tuple(t[:3, 3])))
        return out

    def pose(frames, poses):
        for frame, (wxyz, position) in zip(frames, poses):
            frame.wxyz, frame.position = wxyz, position
    return poses, pose


def after_poses(view: ArmView, clients: dict):
    """The joint poses from :class:`JointPoses`, and the setters for only the frames that a new q moves, inside
    the tab's ``atomic()``."""
    local = JointPoses.from_urdf(view.scene.urdf, view.model.urdf.actuated_joint_names)
    assert local.names == tuple(j.name for j in view.model.joints)

    def poses(q):
        wxyz, xyz = local(np.asarray(q, dtype=float))
        return [(tuple(w), tuple(p)) for w, p in zip(wxyz.tolist(), xyz.tolist())]

    def pose(frames, poses):
        with clients[id(frames)].atomic():
            for k in local.turning:
                frames[k].wxyz = poses[k][0]
            for k in local.sliding:
                frames[k].position = poses[k][1]
    return poses, pose


def timed(part: str, function, spent: dict):
    """``function``, adding its wall-clock and its thread's CPU seconds to ``spent[part]`` (a (2,) array)."""
    def wrapper(*args, **kwargs):
        begin = np.array([time.perf_counter(), time.thread_time()])
        try:
            return function(*args, **kwargs)
        finally:
            spent[part] += np.array([time.perf_counter(), time.thread_time()]) - begin
    return wrapper


CLIENT = """
import asyncio, sys
import msgspec, viser, websockets
from viser import _messages
from asqrl.study.arm.relay import RELAY_HEADER

async def main(port, secret):
    camera = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -1.0, 1.0), fov=0.9, near=0.01,
                                           far=100.0, image_height=600, image_width=800, look_at=(0.4, 0.0, 0.0),
                                           up_direction=(0.0, 0.0, 1.0))
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                  additional_headers={RELAY_HEADER: secret}, max_size=None) as ws:
        await ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))  # a tab's first word: its camera
        try:
            async for _ in ws:
                pass
        except websockets.ConnectionClosed:
            pass

asyncio.run(main(int(sys.argv[1]), sys.argv[2]))
"""


def connect(view: ArmView, participant: int) -> subprocess.Popen:
    """A viser client in ``participant``'s scene, in a process of its own (as a browser is), reading every frame."""
    secret = view.admit(participant, view.key_for(participant))
    client = subprocess.Popen([sys.executable, "-c", CLIENT, str(view.port), secret])
    session = view.session(participant)
    deadline = time.monotonic() + 60
    while not session.clients:
        if time.monotonic() > deadline or client.poll() is not None:
            client.kill()
            raise SystemExit("the viser client got no scene within 60 s")
        time.sleep(0.05)
    return client


def drag(view: ArmView, participant: int, way: str, points: np.ndarray, wxyz: np.ndarray) -> tuple[dict, list]:
    """Every update's (wall, CPU) seconds per part (and in all) along the path, the IK's iterations, one way."""
    session = view.session(participant)
    clients = {id(frames): client for client, frames, _ in session.clients.values()}
    spent: dict = defaultdict(lambda: np.zeros(2))
    iterations: list = []
    own_pose = ArmModel.__dict__["pose"]
    if way == "now":
        poses, pose = view.model.poses, own_pose
    else:
        poses, pose = before_poses(view) if way == "before" else after_poses(view, clients)
    view._solve = timed("ik", solver(view, way, iterations), spent)
    view.model.poses = timed("poses", poses, spent)
    ArmModel.pose = timed("setters", pose, spent) if way == "now" else staticmethod(timed("setters", pose, spent))
    robots_small = robots.SMALL_BATCH
    robots.SMALL_BATCH = FK_BLOCKS_ONLY if way == "before" else robots_small
    out: dict = defaultdict(list)
    try:
        with session.lock:
            session.q = view.start_q.copy()
        process = time.process_time()
        for point, turn in zip(points, wxyz):
            spent.clear()
            begin = np.array([time.perf_counter(), time.thread_time()])
            view.move(participant, point, turn)
            total = np.array([time.perf_counter(), time.thread_time()]) - begin
            for part in PARTS:
                out[part].append(spent[part])
            out["rest"].append(total - sum(spent[p] for p in PARTS))
            out["update"].append(total)
        time.sleep(0.1)  # viser's event loop sends what the last updates queued
        out["process"].append((time.process_time() - process) / len(points))
    finally:
        del view._solve, view.model.poses
        ArmModel.pose = own_pose
        robots.SMALL_BATCH = robots_small
    return out, iterations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=600, help="drag updates along the path (30 a second)")
    parser.add_argument("--rounds", type=int, default=3, help="times the path runs for each way, interleaved")
    args = parser.parse_args()

    view = ArmView(get_environment("franka", pairs=60).arm)
    client = None
    try:
        client = connect(view, 1)
        points, wxyz = path(view, args.updates)
        results = {way: defaultdict(list) for way in WAYS}
        iterations = {way: [] for way in results}
        drag(view, 1, "tiers", points[:30], wxyz[:30])  # warm-up: imports, caches
        for _ in range(args.rounds):
            for way in results:
                out, its = drag(view, 1, way, points, wxyz)
                for part, values in out.items():
                    results[way][part].extend(values)
                iterations[way].extend(its)
    finally:
        view.close()
        if client is not None:
            client.wait(10)

    print(f"one drag update ({args.updates} along the path x {args.rounds} rounds, each way), "
          f"{platform.processor() or platform.machine()}, {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}")
    for clock, name in enumerate(("wall clock (perf_counter)", "CPU of the updating thread (thread_time)")):
        print(f"\n{name}, ms")
        print(f"{'part':<10}" + "".join(f"{way + ' p50':>12}{'p99':>9}{'mean':>9}" for way in WAYS))
        for part in (*PARTS, "rest", "update"):
            row = [np.asarray(results[way][part])[:, clock] * 1e3 for way in results]
            print(f"{part:<10}" + "".join(f"{np.median(r):12.2f}{np.percentile(r, 99):9.2f}{r.mean():9.2f}"
                                          for r in row))
    print()
    for way in results:
        print(f"process CPU per update ({way}; every thread, viser's event loop sending the frames included): "
              f"{np.mean(results[way]['process']) * 1e3:.2f} ms")
    for way, its in iterations.items():
        if way in ("tiers", "now"):
            tiers, counts = np.unique(its, return_counts=True)
            print(f"IK tiers ({way}): " + ", ".join(f"{t} {c / len(its):.1%}" for t, c in zip(tiers, counts)))
            continue
        its = np.asarray(its)
        print(f"IK iterations {way}: median {np.median(its):g}, p99 {np.percentile(its, 99):g}, max {its.max()}")


if __name__ == "__main__":
    main()
