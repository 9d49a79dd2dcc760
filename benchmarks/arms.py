"""Arms from their URDF: forward kinematics against PyBullet, pool generation, and importing a recording.

* FK: :class:`asqrl.robots.Chain` on a batch against a PyBullet loop (reset the
  joints, read every link frame) on the same random configurations of the same
  URDF, per configuration, medians of repeated runs, side by side in one process:
  the Jaco, the FR3 (to its cup frame) and PyBullet's own Panda.
* Pools: the full 5000-pair pools of ``jaco`` and ``franka``, wall time and peak
  traced memory, once each.
* Import: a 60 s recording at 1 kHz (60,000 JointState messages) written as a ROS 2
  bag in each storage format, read, cut at pauses and resampled by
  ``asq demos import``'s code, median of three.

Run: `.venv/bin/python benchmarks/arms.py [--skip-pool]`.
"""

from __future__ import annotations

import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from timing import median_seconds

from asqrl.envs.arm import Arm, generate_pool
from asqrl.envs.arm.demos import import_demonstrations
from asqrl.envs.arm.scene import load_scene, package_asset
from asqrl.robots import Chain


def bullet_seconds(urdf: str, chain: Chain, q: np.ndarray) -> float:
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(urdf, useFixedBase=True, physicsClientId=cid)
        info = [p.getJointInfo(body, i, physicsClientId=cid) for i in range(p.getNumJoints(body, physicsClientId=cid))]
        joints = [next(r[0] for r in info if r[1].decode() == n) for n in chain.joint_names]
        links = [next(r[0] for r in info if r[12].decode() == n) for n in chain.link_names]

        def loop() -> None:
            for row in q:
                for j, v in zip(joints, row):
                    p.resetJointState(body, j, v, physicsClientId=cid)
                for link in links:
                    p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=cid)

        return median_seconds(loop, 5) / len(q)
    finally:
        p.disconnect(cid)


def fk() -> None:
    rng = np.random.default_rng(0)
    cases = [("jaco", str(package_asset("jaco", "j2s7s300.urdf")), None),
             ("fr3", str(package_asset("franka", "fr3.urdf")), None),
             ("panda (pybullet_data)", f"{pybullet_data.getDataPath()}/franka_panda/panda.urdf", "panda_hand")]
    for name, urdf, tip in cases:
        chain = Chain.from_urdf(urdf, tip)
        low = np.where(np.isfinite(chain.lower), chain.lower, -np.pi)
        high = np.where(np.isfinite(chain.upper), chain.upper, np.pi)
        q = rng.uniform(low, high, size=(100_000, chain.dof))
        ours = median_seconds(lambda: chain.forward_kinematics(q), 5) / len(q)
        theirs = bullet_seconds(urdf, chain, q[:2000])
        print(f"FK {name:22s} {len(chain.link_names):2d} frames: Chain {ours * 1e6:6.3f} us, PyBullet loop "
              f"{theirs * 1e6:7.3f} us per configuration, {theirs / ours:5.1f}x")


def pools() -> None:
    for name in ("jaco", "franka"):
        arm = Arm.from_scene(load_scene(package_asset(name, "scene.json")))
        tracemalloc.start()
        start = time.perf_counter()
        data = generate_pool(arm, 5000, 10, 0)
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"pool {name:6s} {len(data.q)} trajectories: {seconds:6.1f} s, peak traced memory {peak / 1e9:.2f} GB")


def recording_import() -> None:
    sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
    from rosbags.rosbag2 import StoragePlugin
    from test_recordings import write_bag

    arm = Arm.from_scene(load_scene(package_asset("franka", "scene.json")))
    t = np.arange(0, 60, 0.001)
    q = np.tile([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], (len(t), 1))
    for a, b in [(2, 14), (20, 34), (40, 56)]:  # three demonstrations with rests between them
        m = (t >= a) & (t <= b)
        q[m] += np.sin((t[m, None] - a) / (b - a) * np.pi) * np.linspace(0.1, 0.5, 7)
    with tempfile.TemporaryDirectory() as scratch:
        for storage in (StoragePlugin.SQLITE3, StoragePlugin.MCAP):
            bag = write_bag(Path(scratch) / storage.name, 100 + t, q, names=arm.chain.joint_names, storage=storage)
            seconds = median_seconds(lambda: import_demonstrations(arm, [bag], split_gap=2.0), 3)
            demos = import_demonstrations(arm, [bag], split_gap=2.0)
            print(f"import a 60 s recording at 1 kHz ({storage.name.lower()}, {len(t)} messages): {seconds:5.2f} s, "
                  f"{len(demos)} demonstrations")


if __name__ == "__main__":
    fk()
    recording_import()
    if "--skip-pool" not in sys.argv:
        pools()
