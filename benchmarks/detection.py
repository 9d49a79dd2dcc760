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

``--robustness`` prints instead the table of pools and demonstrators that do not
follow the model: feature margins (uniform, skewed, heavy-tailed, bimodal, few
values), correlation ρ, n = 5, 10, 20 demonstrations, and demonstrators more or
less rational than the references (β_ref/2, 2·β_ref) or not Boltzmann at all
(ε-optimal: the best trajectories after noise); for each detector and cell the
MAP accuracy, the posterior's Brier score and how often P(MAP) > 0.95 on a wrong
set, 60 episodes a cell (30, and a subset of the cells, with ``--quick``, a few
minutes on 2 cores); then what ``--beta auto`` estimates for demonstrators of β
20, 50 and 120 and what it does to accuracy.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import dataclass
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


MARGINS = ("uniform", "skewed", "heavy-tailed", "bimodal", "few values")
DEMONSTRATORS = ("Boltzmann", "β/2", "2β", "ε-optimal")
EPSILON = 0.3  # the ε-optimal demonstrator's noise, in standard deviations of its score over the pool


def margin_pool(margin: str, rho: float = 0.0, k: int = 4, n: int = 5000, seed: int = 0) -> TrajectoryPool:
    """k features with the given margin, the first two dependent through a Gaussian copula with correlation ρ.

    uniform: U(0, 1); skewed: gamma with shape 0.7 (most trajectories near the low end, a long tail); heavy-tailed:
    Student t with 2 degrees of freedom (a few far-out trajectories, most in the middle); bimodal: Beta(0.3, 0.3)
    (two clusters at the ends); few values: five distinct levels (as in grid worlds). The pool normalises each
    to [0, 1] on its training split.
    """
    from scipy.stats import beta as beta_dist
    from scipy.stats import gamma, norm, t

    cov = np.eye(k)
    cov[0, 1] = cov[1, 0] = rho
    u = norm.cdf(np.random.default_rng(seed).multivariate_normal(np.zeros(k), cov, size=n))
    x = {"uniform": lambda: u, "skewed": lambda: gamma.ppf(u, 0.7), "heavy-tailed": lambda: t.ppf(u, 2),
         "bimodal": lambda: beta_dist.ppf(u, 0.3, 0.3), "few values": lambda: np.floor(u * 5) / 4}[margin]()
    return TrajectoryPool(x, [Feature(f"f{i + 1}") for i in range(k)])


def demonstrations(pool: TrajectoryPool, kind: str, neglected, beta: float, n: int, rng) -> np.ndarray:
    """``n`` demonstration rows of a person who neglects ``neglected``: Boltzmann at β (or β/2, 2β: a person more
    or less rational than the references assume), or ε-optimal (the n best under their weights after noise)."""
    if kind == "ε-optimal":
        rows = pool.indices("train")
        score = pool.phi_all[rows] @ (~np.isin(pool.names, neglected)).astype(float)
        noisy = score + EPSILON * score.std() * rng.standard_normal(len(score))
        return rows[np.argsort(-noisy)[:n]]
    factor = {"Boltzmann": 1.0, "β/2": 0.5, "2β": 2.0}[kind]
    return SimulatedHuman(pool, np.ones(pool.k), neglected=neglected, beta=beta * factor).demonstrate(n, rng=rng)


@dataclass(frozen=True)
class Cell:
    margin: str = "uniform"
    rho: float = 0.0
    n: int = 10
    demonstrator: str = "Boltzmann"

    def label(self) -> str:
        return f"{self.margin}, ρ {self.rho:g}, n {self.n}, {self.demonstrator}"


def robustness_cells(quick: bool) -> list[Cell]:
    """Each factor varied from the baseline (uniform, ρ 0, n 10, Boltzmann); the full table also crosses the
    margins with the demonstrators and with n."""
    cells = [Cell(margin=m) for m in MARGINS]
    cells += [Cell(rho=r) for r in (0.3, 0.6, 0.9)]
    cells += [Cell(n=n) for n in (5, 20)]
    cells += [Cell(demonstrator=d) for d in DEMONSTRATORS[1:]]
    cells += [Cell(margin="skewed", demonstrator=d) for d in DEMONSTRATORS[1:]]
    if not quick:
        cells += [Cell(margin=m, demonstrator=d) for m in MARGINS[2:] for d in DEMONSTRATORS[1:]]
        cells += [Cell(margin=m, n=n) for m in MARGINS[1:] for n in (5, 20)]
        cells += [Cell(margin="skewed", rho=r) for r in (0.3, 0.6, 0.9)]
    return list(dict.fromkeys(cells))


def episode_scores(detection, truth: tuple[str, ...]) -> tuple[bool, float, bool]:
    """MAP = truth, the posterior's Brier score over the hypotheses, and P(MAP) > 0.95 on a wrong set."""
    hit = set(detection.underspecified) == set(truth)
    brier = sum((p - (set(h) == set(truth))) ** 2 for h, p in detection.posterior)
    if not any(set(h) == set(truth) for h, _ in detection.posterior):
        brier += 1.0
    return hit, brier, (not hit) and detection.posterior[0][1] > 0.95


def run_cell(cell: Cell, episodes: int, beta: float = 50.0, detectors=("independent", "joint")) -> dict:
    """Each detector's MAP accuracy, mean Brier score and confident-wrong rate over ``episodes`` episodes,
    cycling through every neglected set of 1 to k-1 features."""
    pool = margin_pool(cell.margin, cell.rho)
    refs = cached_references(pool, beta, cell.n)
    joint = cached_joint_references(pool, beta, cell.n)
    conds = [c for r in range(1, pool.k) for c in itertools.combinations(pool.names, r)]
    scores = {d: [] for d in detectors}
    for e in range(episodes):
        truth = conds[e % len(conds)]
        rows = demonstrations(pool, cell.demonstrator, truth, beta, cell.n, np.random.default_rng([e, 11]))
        for d in detectors:
            scores[d].append(episode_scores(detect(pool.phi_all[rows], refs, joint=joint if d == "joint" else None),
                                            truth))
    return {d: np.array(v, dtype=float).mean(axis=0) for d, v in scores.items()}


def binomial_se(p: float, n: int) -> float:
    return float(np.sqrt(max(p * (1 - p), 1 / n) / n))  # never 0, so that 0/30 still has a margin


def robustness_table(quick: bool, episodes: int) -> tuple[list[str], list[tuple[Cell, dict]]]:
    rows = ["| pool and demonstrator | paper's: MAP = truth | joint | paper's: Brier | joint | paper's: P(MAP) > 0.95 "
            "and wrong | joint | joint no worse |", "|---|---|---|---|---|---|---|---|"]
    results = []
    for cell in robustness_cells(quick):
        start = time.perf_counter()
        r = run_cell(cell, episodes)
        results.append((cell, r))
        (ai, bi, ci), (aj, bj, cj) = r["independent"], r["joint"]
        fine = aj >= ai - 2 * binomial_se(ai, episodes) and cj <= ci + 2 * binomial_se(ci, episodes)
        rows.append(f"| {cell.label()} | {ai:.2f} | {aj:.2f} | {bi:.3f} | {bj:.3f} | {ci:.2f} | {cj:.2f} | "
                    f"{'yes' if fine else '**no**'} |")
        print(f"{cell.label()}: {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return rows, results


def beta_auto_table(episodes: int, margins=("uniform", "skewed"), n: int = 10, beta_ref: float = 50.0) -> list[str]:
    """For demonstrators of β_true 20, 50 and 120: the estimate of ``asq detect --beta auto`` (median and
    quartiles, how often at the search's bound) and each detector's MAP accuracy with references at β_ref and at
    the estimate."""
    from asqrl.beta import estimate_beta
    from asqrl.joint import JointReferences
    from asqrl.reference import ReferenceDistributions

    rows = ["| pool | β_true | β estimated: median (quartiles) | at the bound | paper's at β_ref 50 | at the estimate | "
            "joint at β_ref 50 | at the estimate |", "|---|---|---|---|---|---|---|---|"]
    for margin in margins:
        pool = margin_pool(margin)
        fixed = (cached_references(pool, beta_ref, n), cached_joint_references(pool, beta_ref, n))
        conds = [c for r in range(1, pool.k) for c in itertools.combinations(pool.names, r)]
        for beta_true in (20.0, 50.0, 120.0):
            start = time.perf_counter()
            found, bound, hits = [], 0, np.zeros(4)
            for e in range(episodes):
                truth = conds[e % len(conds)]
                rows_ = SimulatedHuman(pool, np.ones(pool.k), neglected=truth, beta=beta_true).demonstrate(
                    n, rng=np.random.default_rng([e, 13]))
                phi = pool.phi_all[rows_]
                estimate = estimate_beta(phi, pool.phi("train"), pool.names)
                found.append(estimate.beta)
                bound += estimate.at_bound
                refs = (ReferenceDistributions.build(pool, estimate.beta, n), JointReferences.build(pool, estimate.beta, n))
                for j, (r, jr) in enumerate((fixed, refs)):
                    hits[j] += set(detect(phi, r).underspecified) == set(truth)
                    hits[2 + j] += set(detect(phi, r, joint=jr).underspecified) == set(truth)
            q1, med, q3 = np.percentile(found, [25, 50, 75])
            acc = hits / episodes
            rows.append(f"| {margin} | {beta_true:g} | {med:.0f} ({q1:.0f}–{q3:.0f}) | {bound}/{episodes} | {acc[0]:.2f} | "
                        f"{acc[1]:.2f} | {acc[2]:.2f} | {acc[3]:.2f} |")
            print(f"beta auto {margin} {beta_true:g}: {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--skip-arms", action="store_true", help="only Grid and the synthetic pools")
    parser.add_argument("--robustness", action="store_true",
                        help="only the table of pools and demonstrators that do not follow the model")
    parser.add_argument("--quick", action="store_true", help="with --robustness: its documented subset")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes per cell of the robustness table (default: 30 quick, 60 full)")
    args = parser.parse_args()
    if args.robustness:
        rows, _ = robustness_table(args.quick, args.episodes or (30 if args.quick else 60))
        print("\n".join(rows))
        print()
        print("\n".join(beta_auto_table(10 if args.quick else 30, ("uniform",) if args.quick else ("uniform", "skewed"))))
        return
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
