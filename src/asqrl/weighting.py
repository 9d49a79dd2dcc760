"""Which rationality to assume for each demonstration (the paper's weighting rule).

Initial demonstrations: β_low on the features believed underspecified, β_high
elsewhere. Targeted demonstrations: β_high on the requested features, β_low
elsewhere. Uniform weighting (ASQ-Unweighted) gives every demonstration β_high
on every feature. β_high and β_low are tuned on the validation split
(:mod:`asqrl.experiments.tuning`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AsqError


@dataclass(frozen=True)
class Rationality:
    """The two rationality levels of the weighting rule."""

    high: float = 1.0
    low: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.high) and np.isfinite(self.low)) or self.low < 0 or self.high <= 0:
            raise AsqError(f"need beta_high > 0 and beta_low >= 0, got {self.high} and {self.low}")

    def initial(self, underspecified: np.ndarray) -> np.ndarray:
        """β_init for a boolean mask of the underspecified features."""
        return np.where(underspecified, self.low, self.high)

    def targeted(self, requested: np.ndarray) -> np.ndarray:
        """β_extra for a boolean mask of the requested features."""
        return np.where(requested, self.high, self.low)

    def uniform(self, k: int) -> np.ndarray:
        """The same β for every feature and every demonstration (no weighting)."""
        return np.full(k, self.high)


WEIGHTINGS = ("asq", "uniform")


def demonstration_rationalities(
    names: tuple[str, ...] | list[str],
    n_initial: int,
    n_targeted: int,
    asked: tuple[str, ...] | list[str],
    levels: Rationality,
    weights: str = "asq",
) -> np.ndarray:
    """(n_initial + n_targeted, k) rationality vectors for a person's own demonstrations.

    ``asq``: the initial demonstrations get β_low on the ``asked`` features and
    β_high elsewhere, the targeted ones β_high on them and β_low elsewhere (the
    paper's rule). ``uniform``: β_high on every feature of every demonstration.

    >>> demonstration_rationalities(("a", "b"), 1, 1, ("b",), Rationality(2.0, 0.5)).tolist()
    [[2.0, 0.5], [0.5, 2.0]]
    """
    if weights not in WEIGHTINGS:
        raise AsqError(f"unknown weighting {weights!r}; choose {' or '.join(WEIGHTINGS)}")
    unknown = [a for a in asked if a not in names]
    if unknown:
        raise AsqError(f"unknown feature {', '.join(map(repr, unknown))}; known: {', '.join(names)}")
    k = len(names)
    if weights == "uniform":
        return np.tile(levels.uniform(k), (n_initial + n_targeted, 1))
    if n_targeted and not asked:
        raise AsqError("targeted demonstrations need the features they were asked about (--asked)")
    mask = np.isin(np.asarray(names, dtype=object), list(asked))
    return np.array([levels.initial(mask)] * n_initial + [levels.targeted(mask)] * n_targeted).reshape(-1, k)
