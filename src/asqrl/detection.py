"""Which features did the demonstrations underspecify? Bayesian model selection.

Each hypothesis φ_hyp ⊆ φ is a set of underspecified (non-optimised) features.
Its posterior (the paper's Eqs. 3–4) is

    P(φ_hyp | {σ²_i}) ∝ P(φ_hyp) · Π_i P(σ²_i | o_i),   o_i = 0 iff φ_i ∈ φ_hyp,

with the likelihoods from :mod:`asqrl.reference`. When the prior factorises over
features, so does the posterior: feature i is underspecified with marginal
probability sigmoid(a_i), a_i = log P(σ²_i|o=0) − log P(σ²_i|o=1) + logit p_i,
the MAP set is {i : a_i > 0}, and the most probable hypotheses are found by
flipping the cheapest features of the MAP set, all without enumerating 2^k
subsets. A prior that does not factorise is handled by enumeration, up to
:data:`ENUMERATE_PRIOR_UP_TO` features.

That is the paper's detector (``independent``): it assumes the features' variances
are independent given the hypothesis. Given ``joint`` references
(:class:`asqrl.joint.JointReferences`) the detector is ``joint``: each hypothesis's
likelihood is the density of the whole log-variance vector under a Gaussian fitted
to its simulated demonstrators, and the posterior P(φ_hyp) · P(σ² | φ_hyp) is
normalised over the hypotheses: all 2^k of them up to 10 features, the sampled
subsets above (``Detection.scored`` says how many).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.special import expit, log_expit, logsumexp

from .errors import AsqError
from .reference import LOGLIK_FLOOR, ReferenceDistributions

ENUMERATE_PRIOR_UP_TO = 20  # features; a prior that does not factorise enumerates 2^k hypotheses
DETECTORS = ("independent", "joint")
ALL_HYPOTHESES_UP_TO = 10
TOP_HYPOTHESES = 20


class Prior(Protocol):
    """P(φ_hyp): log-probabilities of hypotheses given as an (M, k) boolean matrix."""

    def log_prob(self, hypotheses: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class FactorisedPrior:
    """Independent per-feature prior: feature i is underspecified with probability ``p[i]``.

    ``p = 0.5`` everywhere is the uniform prior over subsets; ``p[i] = 0`` removes
    feature i from the hypothesis space (it is never underspecified).

    >>> FactorisedPrior(np.array([0.5, 0.0])).log_odds().tolist()
    [0.0, -inf]
    """

    p: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.p, dtype=float)
        if p.ndim != 1 or np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
            raise AsqError("prior probabilities must be a vector of numbers in [0, 1]")
        object.__setattr__(self, "p", p)

    def log_odds(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.log(self.p) - np.log1p(-self.p)

    def log_prob(self, hypotheses: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            log_in, log_out = np.log(self.p), np.log1p(-self.p)
        h = np.asarray(hypotheses, dtype=bool)
        return np.where(h, log_in, log_out).sum(axis=-1)


def uniform_prior(k: int) -> FactorisedPrior:
    """The default: every subset of the k features equally probable."""
    return FactorisedPrior(np.full(k, 0.5))


@dataclass(frozen=True)
class SubsetPrior:
    """A prior that need not factorise, given as a function of the (M, k) hypothesis matrix."""

    log_prob_fn: Callable[[np.ndarray], np.ndarray]

    def log_prob(self, hypotheses: np.ndarray) -> np.ndarray:
        return np.asarray(self.log_prob_fn(hypotheses), dtype=float)


@dataclass
class Detection:
    """The detector's answer.

    Attributes
    ----------
    names: feature names, in column order.
    variances: σ²_i of the demonstrations (normalised features).
    log_likelihood: (k, 2) log P(σ²_i | o_i), column 0 for o=0 (underspecified).
    marginals: P(feature i underspecified | variances).
    underspecified: the MAP set φ_under, in feature order.
    posterior: (hypothesis, probability) pairs, most probable first; every
        hypothesis for k ≤ 10, else the top 20.
    floored: features whose variance lies outside the support of both reference
        fits (both log-likelihoods at the floor): the data say nothing about them
        and they count as specified only by default. Callers should report them.
    """

    names: tuple[str, ...]
    variances: np.ndarray
    log_likelihood: np.ndarray
    marginals: np.ndarray
    underspecified: tuple[str, ...]
    posterior: list[tuple[tuple[str, ...], float]]
    floored: tuple[str, ...] = ()
    detector: str = "independent"
    scored: int = 0  # hypotheses the joint detector scored (2^k up to 10 features, else the sampled subsets)

    def marginal(self, name: str) -> float:
        return float(self.marginals[self.names.index(name)])


def sample_variances(demo_phi: np.ndarray) -> np.ndarray:
    """Each feature's sample variance (ddof=1) across demonstrations, (k,)."""
    demo_phi = np.asarray(demo_phi, dtype=float)
    if demo_phi.ndim != 2 or len(demo_phi) < 2:
        raise AsqError(f"need at least 2 demonstrations to compute a variance, got {len(demo_phi)}")
    return demo_phi.var(axis=0, ddof=1)


def _k_cheapest_flips(costs: np.ndarray, limit: int) -> Iterator[tuple[float, tuple[int, ...]]]:
    """Subsets of ``costs`` (finite, ≥ 0) in order of increasing total cost, empty set first."""
    order = np.argsort(costs, kind="stable")
    c = costs[order]
    yield 0.0, ()
    if len(c) == 0 or limit <= 1:
        return
    heap: list[tuple[float, int, tuple[int, ...]]] = [(float(c[0]), 0, (0,))]
    produced = 1
    while heap and produced < limit:
        total, last, chosen = heapq.heappop(heap)
        yield total, tuple(int(order[j]) for j in chosen)
        produced += 1
        if last + 1 < len(c):
            nxt = float(c[last + 1])
            heapq.heappush(heap, (total + nxt, last + 1, chosen + (last + 1,)))
            heapq.heappush(heap, (total - float(c[last]) + nxt, last + 1, chosen[:-1] + (last + 1,)))


def _normalised(hyp: np.ndarray, log_post: np.ndarray, top: int, as_names) -> tuple:
    """Marginals, MAP mask and the ``top`` most probable (names, probability) of enumerated hypotheses
    (H, k) with unnormalised log-posteriors (H,)."""
    if not np.any(np.isfinite(log_post)):
        raise AsqError("the prior gives zero probability to every hypothesis")
    post = np.exp(log_post - logsumexp(log_post))
    order = np.argsort(-post, kind="stable")[:top]
    return post @ hyp, hyp[order[0]], [(as_names(hyp[j]), float(post[j])) for j in order]


def detect(
    demo_phi: np.ndarray,
    references: ReferenceDistributions,
    prior: Prior | None = None,
    top: int | None = None,
    names: tuple[str, ...] | None = None,
    joint=None,
) -> Detection:
    """Infer the underspecified features of some demonstrations.

    Parameters
    ----------
    demo_phi: (n, k) normalised trajectory features of the demonstrations.
    references: fitted reference distributions for the analysed features.
    prior: P(φ_hyp) over the analysed features; uniform over subsets by default.
    top: how many hypotheses to list (default: all for k ≤ 10, else 20).
    names: the feature names of ``demo_phi``'s columns, when the references
        analyse only some of them (features filtered out as irrelevant).
    joint: :class:`asqrl.joint.JointReferences` of the same features: use the joint
        detector (the log-variance vector's density under each hypothesis) instead
        of the paper's (per-feature likelihoods, multiplied).
    """
    if names is not None and tuple(names) != tuple(references.names):
        missing = [n for n in references.names if n not in names]
        if missing:
            raise AsqError(f"the demonstrations lack the analysed feature {', '.join(missing)}")
        demo_phi = np.asarray(demo_phi)[:, [list(names).index(n) for n in references.names]]
    names = references.names
    k = len(names)
    variances = sample_variances(demo_phi)
    if variances.shape != (k,):
        raise AsqError(f"demonstrations have {variances.shape[0]} features, the references {k}")
    ll = references.log_likelihood(variances)
    prior = prior if prior is not None else uniform_prior(k)
    if top is None:
        top = 2**k if k <= ALL_HYPOTHESES_UP_TO else TOP_HYPOTHESES

    def as_names(mask: np.ndarray) -> tuple[str, ...]:
        return tuple(n for n, m in zip(names, mask) if m)

    if joint is not None:
        if tuple(joint.names) != tuple(names):
            raise AsqError(f"the joint references are of {', '.join(joint.names)}, the references of "
                           f"{', '.join(names)}")
        if isinstance(prior, FactorisedPrior) and prior.p.shape != (k,):
            raise AsqError(f"the prior has {prior.p.shape[0]} features, the references {k}")
        hyp, log_lik = joint.log_likelihood(variances)
        marginals, map_mask, posterior = _normalised(hyp, log_lik + prior.log_prob(hyp), top, as_names)
        floored = as_names(np.all(ll <= LOGLIK_FLOOR, axis=1))
        return Detection(names, variances, ll, marginals, as_names(map_mask), posterior, floored, "joint",
                         int(len(hyp)))
    if isinstance(prior, FactorisedPrior):
        if prior.p.shape != (k,):
            raise AsqError(f"the prior has {prior.p.shape[0]} features, the references {k}")
        log_odds = ll[:, 0] - ll[:, 1] + prior.log_odds()
        marginals = expit(log_odds)
        map_mask = log_odds > 0
        free = np.isfinite(log_odds)
        log_map = float(log_expit(np.abs(log_odds[free])).sum())
        free_idx = np.flatnonzero(free)
        posterior = []
        for cost, flips in _k_cheapest_flips(np.abs(log_odds[free]), top):
            mask = map_mask.copy()
            mask[free_idx[list(flips)]] ^= True
            posterior.append((as_names(mask), float(np.exp(log_map - cost))))
    else:
        if k > ENUMERATE_PRIOR_UP_TO:
            raise AsqError(
                f"a prior that does not factorise needs all 2^k hypotheses; k = {k} is above the "
                f"limit of {ENUMERATE_PRIOR_UP_TO} features (use a FactorisedPrior)"
            )
        codes = np.arange(2**k)[:, None]
        hyp = ((codes >> np.arange(k)) & 1).astype(bool)
        log_post = np.where(hyp, ll[:, 0], ll[:, 1]).sum(axis=1) + prior.log_prob(hyp)
        marginals, map_mask, posterior = _normalised(hyp, log_post, top, as_names)
    floored = as_names(np.all(ll <= LOGLIK_FLOOR, axis=1))
    return Detection(names, variances, ll, marginals, as_names(map_mask), posterior, floored)
