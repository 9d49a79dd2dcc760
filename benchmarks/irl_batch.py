"""The batched IRL engine against the per-run reference, on the paper's Jaco settings.

For each Jaco setting (4 and 8 features; 30,000 training trajectories; 1000 Adam
steps at lr 0.001) this takes the IRL runs of real episodes (every method, 0–5
extra demonstrations, β at the values tuning picked: 20/0 and 50/0) and times,
in one process, side by side:

* the reference: the loss as written, one log Z per demonstration, one run at a
  time (``asqrl.irl.reference_fit``);
* the engine one run at a time (``WeightedMaxEntIRL.fit``): shared log Z per β;
* the engine on all runs of the episodes at once (``fit_many``).

Per-run figures are medians (reference, one at a time) or batch time / runs; the
batch is timed on distinct runs only, and again with the episodes' duplicate runs
left in (which the engine solves once). Everything runs on one core (BLAS
threads pinned to 1). Run: `python benchmarks/irl_batch.py`.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core for each contender (set before numpy loads BLAS)

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from asqrl.envs.base import get_environment
from asqrl.experiments.experiment import prepare_setting
from asqrl.experiments.runner import episode_runs
from asqrl.irl import WeightedMaxEntIRL, _reduce, reference_fit
from asqrl.weighting import Rationality

SETTINGS = ((4, Rationality(20.0, 0.0)), (8, Rationality(50.0, 0.0)))
EPISODES = ((("coffee",), 0), (("laptop", "human"), 1))


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    for features, levels in SETTINGS:
        env = get_environment("jaco", features=features)
        with tempfile.TemporaryDirectory() as scratch:
            s = prepare_setting(env, Path(scratch))  # pool, references, relevance prior as in the experiments
        pool, sample = s.pool, s.pool.phi("train")
        problems = [p for cond, seed in EPISODES
                    for p in episode_runs(env, pool, s.references, cond, seed, levels, prior=s.prior).problems]
        # distinct runs only: one problem per (data term, β groups)
        batch = _reduce(problems, sample)
        distinct = [problems[list(batch.runs_of).index(r)] for r in range(len(batch.data))]
        irl = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr)
        picks = np.linspace(0, len(distinct) - 1, 3).astype(int)
        ref_theta = [reference_fit(*distinct[i], sample, env.n_iter, env.lr) for i in picks[:1]]  # warm-up and check
        t_ref = statistics.median(_timed(lambda i=i: reference_fit(*distinct[i], sample, env.n_iter, env.lr))
                                  for i in picks)
        t_one = statistics.median(_timed(lambda i=i: irl.fit(*distinct[i], sample)) for i in picks)
        fit = None

        def run_distinct():
            nonlocal fit
            fit = irl.fit_many(distinct, sample)

        t_batch = _timed(run_distinct) / len(distinct)
        t_dup = _timed(lambda: irl.fit_many(problems, sample)) / len(problems)
        err = max(np.max(np.abs(fit.theta[i] - r)) / np.max(np.abs(r)) for i, r in zip(picks[:1], ref_theta))
        groups = np.bincount(batch.owner)
        print(f"Jaco {features} features, N={len(sample)}, {env.n_iter} Adam steps, {len(problems)} runs of "
              f"{len(EPISODES)} episodes ({len(distinct)} distinct, {groups.mean():.2f} β groups per run):")
        print(f"  reference, per run (one log Z per demonstration): {t_ref * 1e3:8.1f} ms")
        print(f"  engine, one run at a time:                        {t_one * 1e3:8.1f} ms   "
              f"{t_ref / t_one:6.1f}x the reference")
        print(f"  engine, all distinct runs in one batch, per run:  {t_batch * 1e3:8.1f} ms   "
              f"{t_ref / t_batch:6.1f}x the reference, {t_one / t_batch:4.2f}x one at a time")
        print(f"  engine, the episodes' runs with duplicates:       {t_dup * 1e3:8.1f} ms   "
              f"{t_ref / t_dup:6.1f}x the reference")
        print(f"  max relative difference of θ, batch vs reference: {err:.1e}")


if __name__ == "__main__":
    main()
