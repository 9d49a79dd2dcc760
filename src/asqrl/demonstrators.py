"""Who gives demonstrations: the Boltzmann model of Eq. 2 and a simulated human.

A demonstrator with rationality vector β and true weights θ* picks trajectory τ
with probability P(τ) ∝ exp(Σ_i β_i θ*_i φ_i(τ)) (the paper's Eq. 2). A person
does not repeat one demonstration exactly, so a demonstrator gives *distinct*
trajectories: n draws without replacement, made in one pass with the Gumbel-top-n
trick (add Gumbel noise to the logits, keep the n largest), which has the same
distribution as n successive softmax draws, each excluding the ones before.

Simulated and real demonstrators share :class:`Demonstrator`: asked for ``n``
demonstrations, optionally focusing on some features, they answer with rows of
the pool. The simulated human also answers yes/no questions "does this feature
matter?" (:meth:`SimulatedHuman.answer`, for ASQ-AskFirst): truthfully (yes iff
θ*_f ≠ 0), each answer flipped with a given error probability.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .errors import AsqError
from .features import feature_mask
from .pool import TrajectoryPool


def sample_distinct(
    logits: np.ndarray,
    n: int,
    rng: np.random.Generator,
    blocked: np.ndarray | None = None,
) -> np.ndarray:
    """Draw ``n`` distinct indices from ``softmax(logits)`` along the last axis.

    Parameters
    ----------
    logits:
        (..., N) unnormalised log-probabilities; leading axes are independent batches.
    n:
        How many distinct indices to draw from each batch.
    blocked:
        Optional boolean mask (N,) of the indices that may not be drawn.

    Returns
    -------
    (..., n) integer array, in draw order (first = most probable draw first).

    >>> rng = np.random.default_rng(0)
    >>> sorted(sample_distinct(np.array([0.0, 50.0, 49.0, -9.0]), 2, rng).tolist())
    [1, 2]
    """
    logits = np.asarray(logits, dtype=float)
    available = logits.shape[-1] - (0 if blocked is None else int(np.count_nonzero(blocked)))
    if n > available:
        raise AsqError(f"asked for {n} distinct demonstrations but only {available} trajectories are available")
    keys = logits + rng.gumbel(size=logits.shape)
    if blocked is not None:
        keys = np.where(blocked, -np.inf, keys)
    top = np.argpartition(-keys, n - 1, axis=-1)[..., :n]
    order = np.argsort(-np.take_along_axis(keys, top, axis=-1), axis=-1, kind="stable")
    return np.take_along_axis(top, order, axis=-1)


class Demonstrator(Protocol):
    """Anything that answers a request for demonstrations with pool rows."""

    def demonstrate(
        self,
        n: int,
        focus: Sequence[str] | None = None,
        *,
        rng: np.random.Generator,
        exclude_rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Return ``n`` global pool indices, none of ``exclude_rows``; ``focus`` names the requested features."""
        ...


@dataclass
class SimulatedHuman:
    """A Boltzmann-rational person who neglects some features at first.

    Initial demonstrations (``focus=None``) attend with ``beta`` to every feature
    except the ``neglected`` ones (β = 0 there). Asked to focus on some features,
    the person attends with ``beta`` only to those and ignores the rest; if none of
    the requested features matters to them (θ* = 0 on all), they behave as in
    their initial demonstrations, the paper's rule for the random baselines.

    Example
    -------
    >>> from asqrl.features import Feature
    >>> pool = TrajectoryPool(np.random.default_rng(0).random((50, 2)), [Feature("a"), Feature("b")])
    >>> human = SimulatedHuman(pool, theta_star=np.ones(2), neglected=("b",), beta=50.0)
    >>> human.rationality().tolist(), human.rationality(["b"]).tolist()
    ([50.0, 0.0], [0.0, 50.0])
    """

    pool: TrajectoryPool
    theta_star: np.ndarray
    neglected: Sequence[str] = ()
    beta: float = 50.0
    split: str = "train"

    def __post_init__(self) -> None:
        self.theta_star = np.asarray(self.theta_star, dtype=float)
        if self.theta_star.shape != (self.pool.k,):
            raise AsqError(f"theta_star needs {self.pool.k} weights, got shape {self.theta_star.shape}")
        self.neglected = tuple(self.neglected)
        self._neglected = feature_mask(self.pool.names, self.neglected)
        self._rows = self.pool.indices(self.split)
        self._phi = self.pool.phi_all[self._rows]

    def rationality(self, focus: Sequence[str] | None = None) -> np.ndarray:
        """The rationality vector β used to answer a request (``None``: the initial demonstrations)."""
        if focus is not None:
            mask = feature_mask(self.pool.names, focus)
            if np.any(self.theta_star[mask] != 0):
                return np.where(mask, self.beta, 0.0)
        return np.where(self._neglected, 0.0, self.beta)

    def answer(self, features: Sequence[str], rng: np.random.Generator, error: float = 0.0) -> dict[str, bool]:
        """"Does {feature} matter for this task?" for each of ``features``: ``True`` (yes) iff θ*_f ≠ 0, each
        answer wrong with probability ``error``.

        One uniform number is drawn per feature of the pool (all of them, in pool order, whichever are asked),
        so a feature's answer does not depend on which others are asked, and an answer wrong at one error
        rate is wrong at every higher one (the same ``rng`` state).
        """
        if not (np.isfinite(error) and 0.0 <= error <= 1.0):
            raise AsqError(f"the answer error rate must be a probability in [0, 1], got {error}")
        unknown = [f for f in features if f not in self.pool.names]
        if unknown:
            raise AsqError(f"unknown feature {', '.join(map(repr, unknown))}; known: {', '.join(self.pool.names)}")
        wrong = dict(zip(self.pool.names, rng.random(self.pool.k) < error))
        matters = dict(zip(self.pool.names, self.theta_star != 0))
        return {f: bool(matters[f] != wrong[f]) for f in features}

    def demonstrate(
        self,
        n: int,
        focus: Sequence[str] | None = None,
        *,
        rng: np.random.Generator,
        exclude_rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Draw ``n`` distinct demonstrations, none of the pool rows ``exclude_rows`` (those already given)."""
        logits = self._phi @ (self.rationality(focus) * self.theta_star)
        mask = None
        if exclude_rows is not None and len(exclude_rows):
            mask = np.isin(self._rows, exclude_rows)
        return self._rows[sample_distinct(logits, n, rng, mask)]
