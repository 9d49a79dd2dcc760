"""Speed of the vectorised Jaco forward kinematics against a PyBullet loop, and pool generation.

Both compute the 8 frames (links 1-7 and the end effector) of the same random
configurations; the ratio is per configuration, medians of repeated runs, in one
process. Target: at least 20x faster than PyBullet. Also times the full
50,000-trajectory pool (target: under 60 s on 2 cores) once.
Run: `.venv/bin/python benchmarks/jaco_fk.py [--skip-pool]`.
"""

from __future__ import annotations

import sys
import time
import tracemalloc

import numpy as np
import pybullet as p

from timing import median_seconds

from asqrl.envs.jaco import forward_kinematics, generate_pool
from asqrl.envs.jaco.render import urdf_path


def main() -> None:
    rng = np.random.default_rng(0)
    n_numpy, n_bullet = 100_000, 2_000
    q = rng.uniform(-np.pi, np.pi, size=(n_numpy, 7))
    cid = p.connect(p.DIRECT)
    robot = p.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=cid)

    def bullet_loop() -> None:
        for row in q[:n_bullet]:
            for j in range(7):
                p.resetJointState(robot, j, row[j], physicsClientId=cid)
            for link in range(8):
                p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=cid)

    t_numpy = median_seconds(lambda: forward_kinematics(q), 5) / n_numpy
    t_bullet = median_seconds(bullet_loop, 5) / n_bullet
    p.disconnect(cid)
    print(f"forward kinematics, numpy (batch of {n_numpy}):  {t_numpy * 1e6:8.3f} us per configuration")
    print(f"forward kinematics, PyBullet loop:             {t_bullet * 1e6:8.3f} us per configuration")
    print(f"ratio: numpy is {t_bullet / t_numpy:.1f}x faster (target: 20x)")
    if "--skip-pool" in sys.argv:
        return
    tracemalloc.start()
    start = time.perf_counter()
    data = generate_pool(pairs=5000, per_pair=10, seed=0)
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"jaco pool, {len(data.q)} trajectories: {seconds:.1f} s (target 60 s), "
          f"peak traced memory {peak / 1e9:.2f} GB (target 3 GB)")


if __name__ == "__main__":
    main()
