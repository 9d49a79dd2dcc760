"""Learning the reward: MaxEnt IRL where each demonstration has its own rationality.

Demonstration τ with rationality vector β_τ has likelihood
P(τ | θ, β_τ) = exp((β_τ∘θ)·φ(τ)) / Z(θ, β_τ), and the loss is the mean negative
log-likelihood over all demonstrations. The paper's two-set loss (Eqs. 6–8) is the
special case where every initial demonstration shares β_init and every targeted
one β_extra: |D_init|·L_init + |D_extra|·L_extra over |D| is exactly this mean.

log Z is estimated by importance sampling over a sample set (the training split)
with a uniform proposal: log Z ≈ logsumexp_j (β∘θ)·φ_j − log N. The gradient is
analytic: ∂L/∂θ = mean_τ β_τ∘(E_{θ,β_τ}[φ] − φ(τ)).

Two implementations of the same learner:

* :func:`loss_and_grad` and :func:`reference_fit` are the formula as written, one
  log Z per demonstration, one run at a time. They are the reference the tests
  hold the engine to.
* :class:`WeightedMaxEntIRL` (``fit`` and ``fit_many``) is the engine used
  everywhere else. It solves many independent runs on one sample set together:
  demonstrations of a run that share a β share one log Z, identical runs are
  solved once, and every step makes one pass over the sample set, in
  cache-sized blocks, for the log Z terms of all runs at once (one matrix product,
  one exp, one matrix product per block). Its θ equals the reference's to
  rounding (within 1e-10 relative in the tests; float64 throughout).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.special import logsumexp, softmax

from .errors import AsqError

#: Elements of one block of logits (rows × samples) in the engine: 512 KiB, within a core's L2 cache.
BLOCK_ELEMENTS = 1 << 16
#: Narrowest block (samples): below this the per-block overhead of numpy calls dominates.
MIN_BLOCK_WIDTH = 512
#: Largest gap allowed between the bound used as the log-sum-exp shift and the true maximum (nats).
MAX_SHIFT_GAP = 600.0
#: Columns of the second product of a step (E[φ] and Z) in float32, at least: padded with zeros up to this many.
PRODUCT_COLUMNS = 8
#: Seed of the subset a learner with ``samples`` estimates log Z on.
SUBSET_SEED = 0


def _check(demo_phi: np.ndarray, demo_beta: np.ndarray, sample_phi: np.ndarray) -> tuple[np.ndarray, ...]:
    demo_phi = np.atleast_2d(np.asarray(demo_phi, dtype=float))
    demo_beta = np.asarray(demo_beta, dtype=float)
    sample_phi = np.asarray(sample_phi, dtype=float)
    if demo_beta.ndim == 1:
        demo_beta = np.broadcast_to(demo_beta, demo_phi.shape)
    if demo_beta.shape != demo_phi.shape:
        raise AsqError(f"need one rationality vector per demonstration: {demo_beta.shape} vs {demo_phi.shape}")
    if sample_phi.ndim != 2 or sample_phi.shape[1] != demo_phi.shape[1]:
        raise AsqError("the sample set and the demonstrations must have the same features")
    if len(demo_phi) == 0:
        raise AsqError("IRL needs at least one demonstration")
    if len(sample_phi) == 0:
        raise AsqError("IRL needs a non-empty sample set")
    if not (np.all(np.isfinite(demo_phi)) and np.all(np.isfinite(demo_beta))):
        raise AsqError("the demonstrations' features and rationalities must be finite numbers")
    return demo_phi, demo_beta, sample_phi


def loss_and_grad(
    theta: np.ndarray, demo_phi: np.ndarray, demo_beta: np.ndarray, sample_phi: np.ndarray
) -> tuple[float, np.ndarray]:
    """Mean negative log-likelihood of the demonstrations and its gradient in θ (the reference).

    Written as the formula reads: one log Z, and one expectation E[φ], per demonstration.

    Parameters
    ----------
    theta: (k,) reward weights.
    demo_phi: (m, k) features of the demonstrations.
    demo_beta: (m, k) rationality vector of each demonstration (or one (k,) for all).
    sample_phi: (N, k) features of the importance-sampling set.
    """
    demo_phi, demo_beta, sample_phi = _check(demo_phi, demo_beta, sample_phi)
    w = demo_beta * np.asarray(theta, float)  # (m, k)
    logits = w @ sample_phi.T  # (m, N)
    log_z = logsumexp(logits, axis=1) - np.log(len(sample_phi))
    expected = softmax(logits, axis=1) @ sample_phi  # E_{θ,β_τ}[φ], (m, k)
    loss = float(np.mean(-(w * demo_phi).sum(axis=1) + log_z))
    grad = np.mean(demo_beta * (expected - demo_phi), axis=0)
    return loss, grad


@dataclass
class Adam:
    """Adam (Kingma & Ba, 2015) with the usual defaults; ``step`` works on any array shape."""

    lr: float = 0.01
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8

    def step(self, theta, grad, m, v, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One update at iteration ``t`` (from 1); returns the new (θ, m, v)."""
        m = self.beta1 * m + (1 - self.beta1) * grad
        v = self.beta2 * v + (1 - self.beta2) * grad * grad
        m_hat = m / (1 - self.beta1**t)
        v_hat = v / (1 - self.beta2**t)
        return theta - self.lr * m_hat / (np.sqrt(v_hat) + self.eps), m, v


def reference_fit(
    demo_phi: np.ndarray, demo_beta: np.ndarray, sample_phi: np.ndarray, n_iter: int, lr: float
) -> np.ndarray:
    """θ after ``n_iter`` Adam steps from 0 on :func:`loss_and_grad`: the straightforward per-run learner."""
    opt = Adam(lr=lr)
    theta = np.zeros(np.shape(demo_phi)[-1])
    m, v = np.zeros_like(theta), np.zeros_like(theta)
    for t in range(1, n_iter + 1):
        _, g = loss_and_grad(theta, demo_phi, demo_beta, sample_phi)
        theta, m, v = opt.step(theta, g, m, v, t)
    return theta


@dataclass
class _Batch:
    """Runs reduced to what the loss depends on: a data term and (β, share) rows for the log Z terms."""

    data: np.ndarray  # (R, k): mean over a run's demonstrations of β_τ∘φ(τ)
    beta: np.ndarray  # (M, k): one row per distinct β of a run
    share: np.ndarray  # (M,): fraction of that run's demonstrations with this β
    owner: np.ndarray  # (M,): which run a row belongs to (each run's rows are contiguous)
    first: np.ndarray  # (R,): index of each run's first row
    runs_of: np.ndarray  # (number of problems,): the unique run solving each problem


def _reduce(problems: Sequence[tuple[np.ndarray, np.ndarray]], sample_phi: np.ndarray) -> _Batch:
    data, beta, share, owner, runs_of, seen = [], [], [], [], [], {}
    for demo_phi, demo_beta in problems:
        demo_phi, demo_beta, _ = _check(demo_phi, demo_beta, sample_phi)
        groups, inverse = np.unique(demo_beta, axis=0, return_inverse=True)
        counts = np.bincount(inverse.ravel(), minlength=len(groups)) / len(demo_phi)
        d = (demo_beta * demo_phi).mean(axis=0)
        key = (d.tobytes(), groups.tobytes(), counts.tobytes())
        if key not in seen:  # the loss depends on the demonstrations only through these
            seen[key] = len(data)
            data.append(d)
            beta.append(groups)
            share.append(counts)
            owner.append(np.full(len(groups), seen[key]))
        runs_of.append(seen[key])
    owner = np.concatenate(owner)
    first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    return _Batch(np.array(data), np.vstack(beta), np.concatenate(share), owner, first, np.array(runs_of))


class _SampleSet:
    """The sample set cut into blocks of columns, with the per-feature range used to bound logits."""

    def __init__(self, sample_phi: np.ndarray, rows: int, dtype: type = np.float64, max_gap: float = MAX_SHIFT_GAP):
        n = len(sample_phi)
        self.max_gap = max_gap
        width = int(min(n, max(MIN_BLOCK_WIDTH, BLOCK_ELEMENTS // max(rows, 1))))
        self.n = n
        # A row (column) of ones appended to each block folds the shift and the sum into the two products.
        ones = np.ones((n, 1))
        self.blocks = [np.ascontiguousarray(np.hstack([sample_phi[a:a + width], ones[a:a + width]]).T, dtype=dtype)
                       for a in range(0, n, width)]  # (k + 1, c)
        # in float32 the second product's operand is zero-padded to PRODUCT_COLUMNS columns: BLAS's float32 kernels
        # for 8 output columns are faster than those for 3-7 (the zeros add nothing to the sums). float64 gains
        # nothing from it and keeps its unpadded operand, so its θ keeps every bit.
        self.k = sample_phi.shape[1]
        columns = max(self.k + 1, PRODUCT_COLUMNS) if np.dtype(dtype) == np.float32 else self.k + 1
        self.blocks_t = [np.zeros((b.shape[1], columns), dtype=dtype) for b in self.blocks]  # (c, columns)
        for b, b_t in zip(self.blocks, self.blocks_t):
            b_t[:, : self.k + 1] = b.T
        low, high = sample_phi.min(axis=0), sample_phi.max(axis=0)
        self.middle, self.half_span = (low + high) / 2, (high - low) / 2
        self.buffer = np.empty((rows, width), dtype=dtype)
        self.w_shifted = np.empty((rows, sample_phi.shape[1] + 1), dtype=dtype)

    def log_z_and_expectation(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """log Z (importance-sampled) and E[φ] under exp(w·φ) for every row of ``w`` (M, k)."""
        # A shift at or above every logit keeps exp from overflowing; the bound needs no pass over the data:
        # over the box of the sample set, w·φ ≤ w·middle + |w|·half_span, at most 2|w|·half_span above the minimum.
        slack = np.abs(w) @ self.half_span
        shift = w @ self.middle + slack
        if 2 * slack.max() > self.max_gap:  # the bound could be too loose: take the exact maxima
            shift = np.full(len(w), -np.inf)
            for b in self.blocks:
                np.maximum(shift, (w @ b[:-1]).max(axis=1), out=shift)
        w_shifted = self.w_shifted
        w_shifted[:, :-1] = w
        w_shifted[:, -1] = -shift
        sums = np.zeros((len(w), self.blocks_t[0].shape[1]))  # Σ_j e_j φ_j, then Σ_j e_j, then padding
        for b, b_t in zip(self.blocks, self.blocks_t):
            e = self.buffer[:, : b.shape[1]]
            np.matmul(w_shifted, b, out=e)  # logits − shift
            np.exp(e, out=e)
            sums += e @ b_t
        total = sums[:, self.k]
        return np.log(total) + shift - np.log(self.n), sums[:, : self.k] / total[:, None]


@dataclass
class BatchFit:
    """Result of :meth:`WeightedMaxEntIRL.fit_many`: one row per problem, in the order given."""

    theta: np.ndarray  # (R, k)
    loss: np.ndarray  # (R, n_iter): the loss at every iteration
    unique_runs: int  # how many distinct runs were actually solved


@dataclass
class WeightedMaxEntIRL:
    """Weighted MaxEnt IRL trained by Adam from θ₀ = 0.

    The paper's settings: GridRobot 200 iterations at lr 0.01, JacoRobot 1000 at 0.001.

    Example
    -------
    >>> rng = np.random.default_rng(0)
    >>> pool = rng.random((500, 2))
    >>> demos = pool[np.argsort(-pool[:, 0])[:10]]
    >>> theta = WeightedMaxEntIRL(n_iter=200, lr=0.01).fit(demos, np.ones(2), pool).theta_
    >>> bool(theta[0] > abs(theta[1]))
    True
    """

    n_iter: int = 200
    lr: float = 0.01
    #: Floating type of the sample set and the logits (θ, Adam and the sums are float64 whatever it is).
    dtype: ClassVar[type] = np.float64
    #: Largest gap between the log-sum-exp shift bound and the true maximum before the exact maxima are taken.
    max_shift_gap: ClassVar[float] = MAX_SHIFT_GAP
    #: Estimate log Z on at most this many of the sample set (a fixed random subset, the same for every call
    #: with a sample set of that size); None, the default, uses all of it. Fewer is faster (about 2.7x at a third
    #: of Jaco's 30,000) and moves θ (docs/reproduce.md#speed has what it did to the results).
    samples: int | None = None

    def __post_init__(self) -> None:
        if self.samples is not None and (isinstance(self.samples, bool) or int(self.samples) != self.samples
                                         or self.samples < 1):
            raise AsqError(f"the importance-sampling set needs at least one sample, got {self.samples!r}")

    def importance_set(self, sample_phi: np.ndarray) -> np.ndarray:
        """The rows of ``sample_phi`` that log Z is estimated on: all, or a fixed random ``samples`` of them."""
        n = len(sample_phi)
        if self.samples is None or self.samples >= n:
            return sample_phi
        return sample_phi[np.sort(np.random.default_rng(SUBSET_SEED).choice(n, int(self.samples), replace=False))]

    def fit(self, demo_phi: np.ndarray, demo_beta: np.ndarray, sample_phi: np.ndarray) -> "WeightedMaxEntIRL":
        """Learn θ; sets ``theta_`` and ``loss_`` (the loss at every iteration)."""
        result = self.fit_many([(demo_phi, demo_beta)], sample_phi)
        self.theta_, self.loss_ = result.theta[0], result.loss[0]
        return self

    def fit_many(self, problems: Sequence[tuple[np.ndarray, np.ndarray]], sample_phi: np.ndarray) -> BatchFit:
        """Learn θ for many independent (demo_phi, demo_beta) problems on one sample set, together.

        Each problem gets exactly the θ that :meth:`fit` would give it alone (up to
        rounding); problems with the same data term and β groups are solved once.
        """
        if len(problems) == 0:
            raise AsqError("fit_many needs at least one problem")
        sample_phi = np.asarray(sample_phi, dtype=float)
        if sample_phi.ndim != 2 or not np.all(np.isfinite(sample_phi)):
            raise AsqError("the sample set must be a 2-D array of finite numbers")
        sample_phi = self.importance_set(sample_phi)
        batch = _reduce(problems, sample_phi)
        samples = _SampleSet(sample_phi, len(batch.beta), self.dtype, self.max_shift_gap)
        runs, k = batch.data.shape
        opt = Adam(lr=self.lr)
        theta = np.zeros((runs, k))
        m, v = np.zeros_like(theta), np.zeros_like(theta)
        losses = np.empty((runs, self.n_iter))
        for t in range(1, self.n_iter + 1):
            w = batch.beta * theta[batch.owner]
            log_z, expected = samples.log_z_and_expectation(w)
            # each run's sum over its own rows only
            losses[:, t - 1] = -(batch.data * theta).sum(axis=1) + np.add.reduceat(batch.share * log_z, batch.first)
            grad = np.add.reduceat(batch.share[:, None] * batch.beta * expected, batch.first, axis=0) - batch.data
            theta, m, v = opt.step(theta, grad, m, v, t)
        return BatchFit(theta[batch.runs_of], losses[batch.runs_of], runs)


@dataclass
class WeightedMaxEntIRL32(WeightedMaxEntIRL):
    """:class:`WeightedMaxEntIRL` with the sample set and the logits in float32: an option, not the default.

    About 1.4-2.3x faster per step on this 2-core machine (the exp and the two products in float32); θ
    agrees with float64 to about 1e-5 relative, so a run's top-k set, and so its normalised reward,
    rarely changes (docs/how-it-works.md#learning has the measured movements of the summary cells). The
    shift bound is trusted only within 60 nats, as float32's exp underflows below about −87. A
    different class, so everything learned with it is keyed apart from the float64 engine's.
    """

    dtype: ClassVar[type] = np.float32
    max_shift_gap: ClassVar[float] = 60.0


#: The learner's floating precision, by name (``--precision`` of ``asq experiment`` and ``asq reproduce``).
PRECISIONS = {"float64": WeightedMaxEntIRL, "float32": WeightedMaxEntIRL32}


def learner(n_iter: int, lr: float, precision: str = "float64", samples: int | None = None) -> WeightedMaxEntIRL:
    """The engine at ``precision`` ("float64", the default and the reference's, or "float32"), estimating log Z
    on all of the sample set or, given ``samples``, on a fixed random subset of that many."""
    if precision not in PRECISIONS:
        raise AsqError(f"unknown precision {precision!r}; choose {' or '.join(PRECISIONS)}")
    return PRECISIONS[precision](n_iter=n_iter, lr=lr, samples=samples)
