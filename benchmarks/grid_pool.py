"""GridRobot pool generation time (target: under 5 s for 30,000 trajectories).

Also times one Grid IRL run (200 Adam steps over the 18,000 training
trajectories) and the reference distributions, the other steps of `asq demo`.
Prints medians of repeated runs; run with `python benchmarks/grid_pool.py`.
"""

from __future__ import annotations


import numpy as np

from timing import median_seconds

from asqrl.envs.grid import make_pool
from asqrl.irl import WeightedMaxEntIRL
from asqrl.reference import ReferenceDistributions


def main() -> None:
    pool_s = median_seconds(lambda: make_pool(seed=0), 7)
    pool = make_pool(seed=0)
    print(f"grid pool, 30000 trajectories:         median {pool_s:7.3f} s  ({5.0 / pool_s:6.1f}x under the 5 s target)")
    refs_s = median_seconds(lambda: ReferenceDistributions.build(pool, 50.0, 10), 5)
    print(f"reference distributions (4 subsets):   median {refs_s:7.3f} s")
    train = pool.phi("train")
    demos = train[:15]
    betas = np.array([[1.0, 0.1]] * 10 + [[0.1, 1.0]] * 5)
    irl_s = median_seconds(lambda: WeightedMaxEntIRL(200, 0.01).fit(demos, betas, train), 9)
    print(f"one IRL run (200 Adam steps, N=18000): median {irl_s * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
