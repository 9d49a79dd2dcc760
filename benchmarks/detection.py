"""The paper's detector against the joint one, where features are and are not correlated.

For every pool and every condition (each single feature and each pair left
unattended by the initial demonstrator), 10 seeds: a simulated person gives 10
initial demonstrations (as in the experiments), both detectors run on them, and we
count the episodes whose MAP set is exactly the truth and average the posterior
mass on the truth. Pools: GridRobot; JacoRobot with capped distances (the shipped
``jaco``); JacoRobot with plain distances (``jaco-plain``); the study's Franka; and
a synthetic pool of 4 uniform features whose first two are correlated with ρ from
0 to 0.9 (so each detector's decline can be seen; β_ref 50, GridRobot's). Also printed: the median cost of
one detection with each detector, and the joint one above 10 features (sampled
hypotheses). Writes ``docs/detection_correlation.png`` (accuracy against ρ).

Run: `.venv/bin/python benchmarks/detection.py [--seeds 10] [--skip-arms]`.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

from timing import median_seconds

from asqrl.demonstrators import SimulatedHuman
from asqrl.detection import detect
from asqrl.features import Feature
from asqrl.joint import cached_joint_references
from asqrl.pool import TrajectoryPool
from asqrl.reference import cached_references

RHOS = (0.0, 0.3, 0.5, 0.7, 0.9)


def synthetic_pool(rho: float, k: int = 4, n: int = 5000, seed: int = 0) -> TrajectoryPool:
    """k features uniform on [0, 1], the first two dependent through a Gaussian copula with correlation ``rho``
    (uniform margins, as a bounded feature has; Gaussian ones put a few extreme trajectories at the ends of the
    normalised range, and then a feature's spread depends on the others' attention even at ρ = 0)."""
    from scipy.stats import norm

    cov = np.eye(k)
    cov[0, 1] = cov[1, 0] = rho
    z = np.random.default_rng(seed).multivariate_normal(np.zeros(k), cov, size=n)
    return TrajectoryPool(norm.cdf(z), [Feature(f"f{i + 1}") for i in range(k)])


def conditions(names) -> list[tuple[str, ...]]:
    return [(f,) for f in names] + list(itertools.combinations(names, 2))


def score(pool, theta_star, beta, seeds: int, n_init: int = 10) -> dict:
    refs = cached_references(pool, beta, n_init)
    joint = cached_joint_references(pool, beta, n_init)
    out = {}
    for condition in conditions(pool.names):
        human = SimulatedHuman(pool, theta_star, neglected=condition, beta=beta)
        for label, j in (("independent", None), ("joint", joint)):
            hits, mass = 0, 0.0
            for seed in range(seeds):
                rows = human.demonstrate(n_init, rng=np.random.default_rng([seed, 7]))
                d = detect(pool.phi_all[rows], refs, joint=j)
                hits += set(d.underspecified) == set(condition)
                mass += dict(d.posterior).get(tuple(n for n in pool.names if n in condition), 0.0)
            out[label, condition] = (hits / seeds, mass / seeds)
    return out


def summary(name: str, result: dict, pool) -> list[str]:
    lines = []
    for label in ("independent", "joint"):
        singles = [result[label, c][0] for c in conditions(pool.names) if len(c) == 1]
        pairs = [result[label, c][0] for c in conditions(pool.names) if len(c) == 2]
        mass = np.mean([v[1] for (lab, _), v in result.items() if lab == label])
        per = " ".join(f"{c[0]} {result[label, c][0]:.1f}" for c in conditions(pool.names) if len(c) == 1)
        lines.append(f"| {name} | {label} | {np.mean(singles):.2f} ({per}) | {np.mean(pairs):.2f} | {mass:.2f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--skip-arms", action="store_true", help="only Grid and the synthetic pools")
    args = parser.parse_args()
    from asqrl.envs import get_environment

    rows = ["| pool | detector | single features: MAP = truth (per feature) | pairs: MAP = truth | "
            "posterior on truth |", "|---|---|---|---|---|"]
    envs = ["grid"] + ([] if args.skip_arms else ["jaco", "jaco-plain", "franka"])
    for name in envs:
        env = get_environment(name)
        pool = env.make_pool()
        start = time.perf_counter()
        result = score(pool, env.theta_star, env.beta_ref, args.seeds)
        rows += summary(name, result, pool)
        print(f"{name}: {time.perf_counter() - start:.1f} s", file=sys.stderr)
    curve = {}
    for rho in RHOS:
        pool = synthetic_pool(rho)
        result = score(pool, np.ones(pool.k), 50.0, args.seeds)
        rows += summary(f"synthetic ρ = {rho:g}", result, pool)
        curve[rho] = {label: np.mean([v[0] for (lab, _), v in result.items() if lab == label])
                      for label in ("independent", "joint")}
    print("\n".join(rows))

    # cost of one detection
    env = get_environment("jaco")
    pool = env.make_pool()
    refs, joint = cached_references(pool, env.beta_ref, 10), cached_joint_references(pool, env.beta_ref, 10)
    demo = pool.phi_all[:10]
    t_ind = median_seconds(lambda: detect(demo, refs), 200)
    t_joint = median_seconds(lambda: detect(demo, refs, joint=joint), 200)
    print(f"\none detection, 4 features: independent {t_ind * 1e3:.2f} ms, joint {t_joint * 1e3:.2f} ms "
          f"({t_joint / t_ind:.1f}x)")
    big = synthetic_pool(0.0, k=12, n=3000)
    start = time.perf_counter()
    refs12, joint12 = cached_references(big, 50.0, 10), cached_joint_references(big, 50.0, 10)
    built = time.perf_counter() - start
    demo = big.phi_all[:10]
    t_ind = median_seconds(lambda: detect(demo, refs12), 50)
    t_joint = median_seconds(lambda: detect(demo, refs12, joint=joint12), 50)
    print(f"one detection, 12 features: independent {t_ind * 1e3:.2f} ms, joint {t_joint * 1e3:.2f} ms over "
          f"{len(joint12.masks)} sampled hypotheses of 4096 ({t_joint / t_ind:.1f}x); both references built in "
          f"{built:.1f} s")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    for label, marker in (("independent", "o"), ("joint", "s")):
        ax.plot(RHOS, [curve[r][label] for r in RHOS], marker=marker, label=label)
    ax.set_xlabel("correlation of two features across the pool (ρ)")
    ax.set_ylabel("episodes with MAP = truth")
    ax.set_ylim(0, 1.02)
    ax.set_title("Detection as features correlate (singles and pairs)")
    ax.legend(frameon=False)
    fig.tight_layout()
    out = Path(__file__).resolve().parents[1] / "docs" / "detection_correlation.png"
    fig.savefig(out, dpi=130)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
