"""The batched IRL engine against the per-run reference, on the paper's Jaco settings.

For each Jaco setting (4 and 8 features; 30,000 training trajectories; 1000 Adam
steps at lr 0.001) this takes the IRL runs of two real episodes (every method, 0–5
extra demonstrations, β at the values tuning picked in the README's full run: 1/0
and 50/0) and times, in one process, one core each (BLAS threads pinned to 1):

* the reference: the loss as written, one log Z per demonstration, one run at a
  time (``asqrl.irl.reference_fit``);
* the per-run learner of commit 89f1a6a (log Z shared per β, one run at a
  time), read from git history when the checkout has it;
* the engine one run at a time (``WeightedMaxEntIRL.fit``);
* the engine on all distinct runs of the episodes at once (``fit_many``), and on
  all runs with the duplicates left in (which it solves once).

Per-run learners are timed on the same five runs spread over the batch (their
demonstration counts differ) and averaged; the batches are medians of three
repeats divided by the number of runs. Run: `python benchmarks/irl_batch.py`.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core for each contender (set before numpy loads BLAS)

import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

from asqrl.envs.base import get_environment
from asqrl.experiments.experiment import prepare_setting
from asqrl.experiments.runner import environment_episodes
from asqrl.irl import WeightedMaxEntIRL, _reduce, reference_fit
from asqrl.weighting import Rationality

SETTINGS = ((4, Rationality(1.0, 0.0)), (8, Rationality(50.0, 0.0)))
EPISODES = ((("coffee",), 0), (("laptop", "human"), 1))
PER_RUN_COMMIT = "89f1a6a"  # the last commit with a per-run learner


def _previous_learner():
    """``WeightedMaxEntIRL`` of commit 89f1a6a, or None outside a git checkout."""
    try:
        source = subprocess.run(["git", "show", f"{PER_RUN_COMMIT}:src/asqrl/irl.py"], capture_output=True,
                                text=True, check=True, cwd=Path(__file__).parent).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    module = types.ModuleType("previous_irl")
    sys.modules[module.__name__] = module  # dataclasses look their module up
    exec(compile(source.replace("from .errors", "from asqrl.errors"), "previous_irl.py", "exec"), module.__dict__)
    return module.WeightedMaxEntIRL


def _timed(fn) -> tuple[float, object]:
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def main() -> None:
    previous = _previous_learner()
    for features, levels in SETTINGS:
        env = get_environment("jaco" if features == 4 else "jaco8")
        with tempfile.TemporaryDirectory() as scratch:
            s = prepare_setting(env, Path(scratch))  # pool, references, relevance prior as in the experiments
        pool, sample = s.pool, s.pool.phi("train")
        problems = [p for cond, seed in EPISODES
                    for p in environment_episodes(env, pool, s.references, levels, prior=s.prior).plan(cond, seed).problems]
        batch = _reduce(problems, sample)
        runs_of = list(batch.runs_of)
        distinct = [problems[runs_of.index(r)] for r in range(len(batch.data))]
        irl = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr)
        picks = np.linspace(0, len(distinct) - 1, 5).astype(int)
        ref = [_timed(lambda i=i: reference_fit(*distinct[i], sample, env.n_iter, env.lr)) for i in picks]
        t_ref = statistics.mean(t for t, _ in ref)
        t_one = statistics.mean(_timed(lambda i=i: irl.fit(*distinct[i], sample))[0] for i in picks)
        t_prev = None
        if previous is not None:
            old = previous(n_iter=env.n_iter, lr=env.lr)
            t_prev = statistics.mean(_timed(lambda i=i: old.fit(*distinct[i], sample))[0] for i in picks)
        timed = [_timed(lambda: irl.fit_many(distinct, sample)) for _ in range(3)]
        t_batch = statistics.median(t for t, _ in timed) / len(distinct)
        t_dup = statistics.median(_timed(lambda: irl.fit_many(problems, sample))[0] for _ in range(3)) / len(problems)
        theta = timed[0][1].theta
        err = max(np.max(np.abs(theta[i] - r)) / np.max(np.abs(r)) for i, (_, r) in zip(picks, ref))
        demos = np.mean([len(distinct[i][0]) for i in picks])
        print(f"Jaco {features} features, β {levels.high:g}/{levels.low:g}, N={len(sample)}, {env.n_iter} Adam steps, "
              f"{len(problems)} runs of {len(EPISODES)} episodes ({len(distinct)} distinct, "
              f"{np.bincount(batch.owner).mean():.2f} β groups per run, {demos:.1f} demonstrations per timed run):")
        print(f"  reference, one log Z per demonstration, per run:  {t_ref * 1e3:8.1f} ms")
        if t_prev is not None:
            print(f"  per-run learner of {PER_RUN_COMMIT}, log Z per β:      {t_prev * 1e3:8.1f} ms   "
                  f"{t_ref / t_prev:6.1f}x the reference")
        print(f"  engine, one run at a time:                        {t_one * 1e3:8.1f} ms   "
              f"{t_ref / t_one:6.1f}x the reference")
        print(f"  engine, all distinct runs in one batch, per run:  {t_batch * 1e3:8.1f} ms   "
              f"{t_ref / t_batch:6.1f}x the reference, {t_one / t_batch:4.2f}x one at a time"
              + (f", {t_prev / t_batch:4.2f}x the per-run learner" if t_prev is not None else ""))
        print(f"  engine, the episodes' runs with duplicates:       {t_dup * 1e3:8.1f} ms   "
              f"{t_ref / t_dup:6.1f}x the reference")
        print(f"  max relative difference of θ, batch vs reference, {len(picks)} runs: {err:.1e}")


if __name__ == "__main__":
    main()
