"""The five ways of asking and weighting compared in the paper ("Methods").

A method decides two things: what to request for each extra demonstration, and
which rationality vector to assume for every demonstration when learning.

* **ASQ** requests the detector's MAP set φ_under and weights by the rule of
  :mod:`asqrl.weighting` (β_init from φ_under, β_extra from the request).
* **ASQ-Unweighted** asks the same, but gives every demonstration β_high on every feature.
* **Random-Demo** requests N random features (N = the true number of
  underspecified features, which the random baselines are told) anew for each
  extra demonstration. Each extra demonstration is weighted by its own request;
  the initial ones by the union of the requests made so far (none: β_high everywhere).
* **Random-Feat** draws N random features once; every extra demonstration
  requests them; weighting is ASQ's rule with that set in place of φ_under.
* **Oracle** is ASQ with the true underspecified set in place of the detected one.

If ASQ detects nothing it asks no focused question; its extra demonstrations
are then plain requests (the person behaves as initially) and are weighted like
the initial demonstrations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import AsqError
from .features import feature_mask
from .weighting import Rationality

METHODS = ("ASQ", "ASQ-Unweighted", "Random-Demo", "Random-Feat", "Oracle")

Request = tuple[str, ...] | None


@dataclass(frozen=True)
class Plan:
    """What a method asks for, one request per extra demonstration, and how it weights."""

    method: str
    requests: tuple[Request, ...]
    believed: tuple[str, ...] | None

    def asked(self, names: Sequence[str], n_extra: int) -> tuple[str, ...]:
        """The features treated as underspecified after ``n_extra`` extra demonstrations."""
        if self.believed is not None:
            return self.believed
        seen = {f for r in self.requests[:n_extra] if r for f in r}
        return tuple(n for n in names if n in seen)

    def rationalities(self, names: Sequence[str], n_init: int, n_extra: int, levels: Rationality) -> np.ndarray:
        """(n_init + n_extra, k) rationality vectors for the first ``n_extra`` extra demonstrations."""
        k = len(names)
        if self.method == "ASQ-Unweighted":
            return np.tile(levels.uniform(k), (n_init + n_extra, 1))
        init = levels.initial(feature_mask(names, self.asked(names, n_extra)))
        extra = [init if r is None else levels.targeted(feature_mask(names, r)) for r in self.requests[:n_extra]]
        return np.array([init] * n_init + extra).reshape(n_init + n_extra, k)


def make_plan(
    method: str,
    names: Sequence[str],
    detected: Sequence[str],
    truth: Sequence[str],
    n_extra: int,
    rng: np.random.Generator,
) -> Plan:
    """Decide the requests of ``method`` for ``n_extra`` extra demonstrations.

    Parameters
    ----------
    detected: the detector's MAP set (used by ASQ and ASQ-Unweighted).
    truth: the truly underspecified features (Oracle; its size N for the random baselines).
    rng: randomness of the random baselines.
    """
    if method not in METHODS:
        raise AsqError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")

    def ordered(chosen: Sequence[str]) -> tuple[str, ...]:
        return tuple(n for n in names if n in set(chosen))

    def random_set() -> tuple[str, ...]:
        return ordered(rng.choice(np.asarray(names, dtype=object), size=len(truth), replace=False))

    if method in ("ASQ", "ASQ-Unweighted"):
        fixed = ordered(detected)
        return Plan(method, (fixed or None,) * n_extra, fixed)
    if method == "Oracle":
        return Plan(method, (ordered(truth) or None,) * n_extra, ordered(truth))
    if method == "Random-Feat":
        chosen = random_set()
        return Plan(method, (chosen or None,) * n_extra, chosen)
    return Plan(method, tuple(random_set() or None for _ in range(n_extra)), None)
