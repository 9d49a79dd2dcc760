from itertools import product
from math import factorial

import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.stats.exact import multinomial_test


def test_the_papers_preferences():
    """Five of twelve preferred Explanation, five Rollout, two Unguided: the paper reports χ² = 1.50, p = .616 (H3).

    The exact test by probability gives 0.518; by χ² it gives 0.622, which a simulated p-value of the paper's
    kind estimates as .616 within its Monte Carlo error (about 0.01 with 2000 draws).
    """
    r = multinomial_test([5, 5, 2])
    assert r["chi2"] == pytest.approx(1.5) and r["df"] == 2 and r["outcomes"] == 91
    assert round(r["p"], 3) == 0.518 and round(r["p_chi2"], 3) == 0.622
    draws = np.random.default_rng(0).multinomial(12, [1 / 3] * 3, size=200_000)
    simulated = np.mean(((draws - 4.0) ** 2 / 4.0).sum(axis=1) >= 1.5 - 1e-9)
    assert abs(simulated - r["p_chi2"]) < 0.005 and abs(0.616 - r["p_chi2"]) < 0.01


def test_it_equals_brute_force_over_every_assignment():
    """Sum over all 3^n assignments of n people (each equally likely): the same p."""
    counts, n = [4, 1, 1], 6
    observed = factorial(n) / np.prod([factorial(c) for c in counts])
    tally = {}
    for choice in product(range(3), repeat=n):
        key = tuple(choice.count(j) for j in range(3))
        tally[key] = tally.get(key, 0) + 1
    p = sum(m for key, m in tally.items() if m <= observed + 1e-9) / 3**n
    assert multinomial_test(counts)["p"] == pytest.approx(p, rel=1e-12)
    chi = lambda c: sum((x - 2) ** 2 / 2 for x in c)  # noqa: E731
    p_chi2 = sum(m for key, m in tally.items() if chi(key) >= chi(counts) - 1e-9) / 3**n
    assert multinomial_test(counts)["p_chi2"] == pytest.approx(p_chi2, rel=1e-12)
    assert multinomial_test([2, 2, 2])["p"] == pytest.approx(1.0)


def test_bad_counts():
    with pytest.raises(AsqError, match="two or more options"):
        multinomial_test([3])
    with pytest.raises(AsqError, match="sum to 1"):
        multinomial_test([1, 2], [0.5, 0.6])
