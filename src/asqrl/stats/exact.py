"""Exact tests for small counts: the multinomial test of preferences against uniform.

:func:`multinomial_test` enumerates every way ``n`` people can split over the
``k`` options (91 outcomes for the paper's 12 participants over 3 conditions) and
adds the null probabilities of the outcomes at least as extreme as the observed
one, in two orderings:

* ``p``: outcomes no more probable than the observed one (the classical exact
  multinomial test);
* ``p_chi2``: outcomes whose Pearson χ² is at least the observed one (what a
  Monte Carlo χ² goodness-of-fit test estimates, e.g. R's ``chisq.test`` with
  ``simulate.p.value = TRUE``).

For the paper's 5, 5, 2 (section "Analysis", H3: χ² = 1.50, p = .616) these are
0.518 and 0.622: the paper's .616 matches the χ² ordering, up to the Monte Carlo
error of a simulated p-value.

>>> r = multinomial_test([5, 5, 2])
>>> round(r["chi2"], 2), round(r["p"], 3), round(r["p_chi2"], 3)
(1.5, 0.518, 0.622)
"""

from __future__ import annotations

from itertools import combinations
from math import lgamma

import numpy as np

from ..errors import AsqError

MAX_OUTCOMES = 5_000_000


def _compositions(n: int, k: int):
    """Every (c_1, …, c_k) of non-negative integers summing to n (stars and bars)."""
    for bars in combinations(range(n + k - 1), k - 1):
        prev, counts = -1, []
        for b in bars:
            counts.append(b - prev - 1)
            prev = b
        counts.append(n + k - 2 - prev)
        yield counts


def multinomial_test(counts, probabilities=None) -> dict:
    """Exact multinomial test of ``counts`` against ``probabilities`` (uniform by default), and Pearson's χ²."""
    counts = [int(c) for c in counts]
    k, n = len(counts), sum(counts)
    if k < 2 or n < 1 or min(counts) < 0:
        raise AsqError("the multinomial test needs two or more options and at least one non-negative count")
    p = np.full(k, 1.0 / k) if probabilities is None else np.asarray(probabilities, dtype=float)
    if p.shape != (k,) or np.any(p <= 0) or not np.isclose(p.sum(), 1):
        raise AsqError("probabilities must be positive and sum to 1, one per option")
    outcomes = np.exp(lgamma(n + k) - lgamma(k) - lgamma(n + 1))
    if outcomes > MAX_OUTCOMES:
        raise AsqError(f"{outcomes:.0f} outcomes are too many to enumerate; use the χ² approximation")
    logp = np.log(p)

    def log_prob(c) -> float:
        return lgamma(n + 1) - sum(lgamma(x + 1) for x in c) + sum(x * lp for x, lp in zip(c, logp))

    expected = n * p

    def chi2_of(c) -> float:
        return float(np.sum((np.asarray(c) - expected) ** 2 / expected))

    observed, observed_chi2 = log_prob(counts), chi2_of(counts)
    by_probability = by_chi2 = 0.0
    for c in _compositions(n, k):
        lp = log_prob(c)
        if lp <= observed + 1e-9:
            by_probability += np.exp(lp)
        if chi2_of(c) >= observed_chi2 - 1e-9:
            by_chi2 += np.exp(lp)
    return {"counts": counts, "n": n, "chi2": observed_chi2, "df": k - 1, "p": float(min(1.0, by_probability)),
            "p_chi2": float(min(1.0, by_chi2)), "outcomes": int(round(outcomes))}


