"""What one detection costs as the number of features grows.

With the uniform (factorised) prior the posterior factorises and the top
hypotheses come from a heap, so the cost grows about linearly in k; a prior that
does not factorise enumerates all 2^k hypotheses. Both are timed side by side on
the same log-likelihoods (random, fixed seed), medians of repeated calls, and the
ratio of the two is printed where both run. Run: `python benchmarks/detection_cost.py`.
"""

from __future__ import annotations

import numpy as np

from timing import median_seconds

from asqrl.detection import SubsetPrior, detect, uniform_prior


class FixedReferences:
    """Reference stand-in with given log-likelihoods (the fits' cost is the references', not detection's)."""

    def __init__(self, ll: np.ndarray):
        self.ll = ll
        self.names = tuple(f"f{i}" for i in range(len(ll)))

    def log_likelihood(self, variances: np.ndarray) -> np.ndarray:
        return self.ll


def main() -> None:
    rng = np.random.default_rng(0)
    print(f"{'k':>4} {'factorised':>14} {'enumerated':>14} {'ratio':>8}")
    for k in (2, 4, 8, 10, 12, 16, 20, 40, 100, 1000):
        refs = FixedReferences(rng.normal(scale=3.0, size=(k, 2)))
        demos = rng.random((10, k))
        prior = uniform_prior(k)
        fast = median_seconds(lambda: detect(demos, refs, prior), 15)
        line = f"{k:>4} {fast * 1e3:11.3f} ms"
        if k <= 16:
            slow = median_seconds(lambda: detect(demos, refs, SubsetPrior(prior.log_prob)), 5)
            line += f" {slow * 1e3:11.3f} ms {slow / fast:7.1f}x"
        else:
            line += f" {'(2^k: not run)':>14}"
        print(line)


if __name__ == "__main__":
    main()
