"""The demonstrators' rationality β: estimated from the demonstrations, and how far the detection depends on it.

The detector compares the demonstrations' variances with those of simulated
demonstrators of rationality β_ref (:mod:`asqrl.reference`), so its answer can
move with β. Two tools make that visible:

* :func:`estimate_beta` fits β by maximum likelihood under the Boltzmann model of
  the paper's Eq. 2: a demonstrator who attends to the features of a set A (θ = 1
  there, 0 elsewhere) picks trajectory τ with probability
  exp(β·s(τ)) / Σ_τ' exp(β·s(τ')), s = Σ_{i∈A} φ_i, over the pool's training
  trajectories, and gives *distinct* demonstrations, as
  :class:`asqrl.demonstrators.SimulatedHuman` does: each drawn from what the ones
  before left. The set's probability, summed over the orders it could have been
  drawn in, is P(S) = ∫₀^∞ e^{−t} Π_{s∈S} (1 − e^{−t·w_s/w_rest}) dt with
  w = exp(β·s) and w_rest the weight of the candidates not in S (Kool, van Hoof
  and Welling 2020, "Estimating gradients for discrete random variables by
  sampling without replacement", their Eq. 4, with u = e^{−t}); it is integrated
  in log space on a grid of log t. Treating the draws as independent underestimates
  β badly (at β = 120, 20 distinct demonstrations reach far down the ranking, and
  such a fit said β ≈ 10), and taking one order only overestimates it (β = 20 came
  out as 47). A demonstration that is not one of the pool's rows joins the
  candidates. Which features are attended is unknown and changes the fitted β,
  so the two are estimated together: for every attended set A (every subset up to
  :data:`asqrl.reference.ALL_SUBSETS_UP_TO` features) the log-likelihood of the
  demonstrations is maximised over log β on a grid refined by a bounded scalar
  search, and the (A, β) with the highest likelihood wins. Sets with nothing
  attended have no β and do not compete.
* :func:`beta_sensitivity` runs the detection again at β/2 and 2β (references
  cached like any other) and says which features change verdict, and where.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

from .errors import AsqError
from .reference import subsets

BETA_RANGE = (0.5, 1000.0)  # the search's bounds for β
SENSITIVITY = (0.5, 1.0, 2.0)  # multiples of β at which the detection is run again


@dataclass(frozen=True)
class BetaEstimate:
    """The maximum-likelihood β, the attended set it goes with, and the log-likelihood there."""

    beta: float
    attended: tuple[str, ...]
    log_likelihood: float
    at_bound: bool  # the maximum lies on the search's bound: the data want a β beyond it


LOG_T = np.linspace(-35.0, np.log(400.0), 4000)  # the grid of log t for the set probability's integral


def boltzmann_log_likelihood(demos: np.ndarray, pool: np.ndarray, weights: np.ndarray,
                             betas: np.ndarray) -> np.ndarray:
    """log P(the set of distinct demonstrations) for each β of ``betas`` (B,), drawn without replacement from
    the pool's rows (and any demonstration that is not one): demonstrations (n, k) and pool (N, k) of normalised
    features, the demonstrator's weights (k,). Log-space throughout."""
    betas = np.asarray(betas, dtype=float)[:, None]
    demos, pool = np.asarray(demos, dtype=float), np.asarray(pool, dtype=float)
    inside = (np.abs(demos[:, None, :] - pool[None, :, :]).max(axis=2) <= 1e-12)  # (n, N) the pool row it is
    rest = ~inside.any(axis=0)  # pool rows that are not demonstrations
    log_rest = logsumexp(betas * (pool[rest] @ weights)[None, :], axis=1)[:, None]  # (B, 1)
    log_a = betas * (demos @ weights)[None, :] - log_rest  # (B, n): log(w_s / w_rest)
    t = np.exp(LOG_T)
    # log of 1 − exp(−a·t), stably: log(−expm1(−x)) for x = a·t
    x = np.exp(np.minimum(log_a[:, :, None] + LOG_T[None, None, :], 700.0))  # (B, n, G); e^-700 is 0 already
    with np.errstate(divide="ignore"):  # both branches are evaluated; each is used where it is exact
        log_one_minus = np.where(x < 0.7, np.log(-np.expm1(-x)), np.log1p(-np.exp(-x)))
    integrand = -t[None, :] + log_one_minus.sum(axis=1) + LOG_T[None, :]  # dt = t·d(log t)
    step = LOG_T[1] - LOG_T[0]
    trapezoid = logsumexp(integrand, axis=1, b=np.r_[0.5, np.ones(len(LOG_T) - 2), 0.5][None, :]) + np.log(step)
    return trapezoid


def estimate_beta(demos: np.ndarray, pool: np.ndarray, names: Sequence[str],
                  bounds: tuple[float, float] = BETA_RANGE) -> BetaEstimate:
    """The (attended set, β) of highest Boltzmann likelihood for demonstrations (n, k) over pool rows (N, k)."""
    demos, pool = np.asarray(demos, dtype=float), np.asarray(pool, dtype=float)
    if demos.ndim != 2 or pool.ndim != 2 or demos.shape[1] != pool.shape[1] or demos.shape[1] != len(names):
        raise AsqError("the demonstrations and the pool need the same feature columns to estimate β")
    if len(demos) < 2:
        raise AsqError("estimating β needs at least 2 demonstrations")
    low, high = np.log(bounds[0]), np.log(bounds[1])
    grid = np.linspace(low, high, 41)
    best = None
    for attended in subsets(demos.shape[1]):
        if not attended.any():
            continue
        weights = attended.astype(float)
        values = boltzmann_log_likelihood(demos, pool, weights, np.exp(grid))
        i = int(np.argmax(values))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        found = minimize_scalar(lambda b: -boltzmann_log_likelihood(demos, pool, weights, np.exp([b]))[0],
                                bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
        log_beta, value = (found.x, -found.fun) if -found.fun >= values[i] else (grid[i], values[i])
        if best is None or value > best[0]:
            best = (value, float(np.exp(log_beta)), attended, bool(np.isclose(log_beta, (low, high)).any()))
    value, beta, attended, at_bound = best
    return BetaEstimate(beta, tuple(n for n, a in zip(names, attended) if a), float(value), at_bound)


@dataclass(frozen=True)
class Sensitivity:
    """The MAP set at each β tried, and the features whose verdict is not the same at all of them."""

    betas: tuple[float, ...]
    underspecified: tuple[tuple[str, ...], ...]
    flips: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"betas": list(self.betas), "underspecified": [list(u) for u in self.underspecified],
                "flips": {f: [b for b, u in zip(self.betas, self.underspecified) if f in u] for f in self.flips}}

    def line(self) -> str:
        """One line for people: stable, or which features flip and where."""
        where = ", ".join(f"{{{', '.join(u) or 'nothing'}}} at β {b:.3g}" for b, u in zip(self.betas, self.underspecified))
        if not self.flips:
            return f"the answer is the same from β {self.betas[0]:.3g} to {self.betas[-1]:.3g} ({where})"
        changed = "; ".join(f"{f} is underspecified at β {', '.join(f'{b:.3g}' for b in bs) or 'none'}"
                            for f, bs in self.to_dict()["flips"].items())
        return f"the answer depends on β: {changed} (MAP sets: {where})"


def beta_sensitivity(detect_at: Callable[[float], Sequence[str]], beta: float, names: Sequence[str],
                     factors: Sequence[float] = SENSITIVITY) -> Sensitivity:
    """Run ``detect_at(β')`` (the MAP set at β') for β' = factor·β, and collect which of ``names`` flip."""
    betas = tuple(float(f * beta) for f in factors)
    sets = tuple(tuple(detect_at(b)) for b in betas)
    flips = tuple(n for n in names if any(n in s for s in sets) and not all(n in s for s in sets))
    return Sensitivity(betas, sets, flips)
