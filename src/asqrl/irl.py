"""Learning the reward: MaxEnt IRL where each demonstration has its own rationality.

Demonstration τ with rationality vector β_τ has likelihood
P(τ | θ, β_τ) = exp((β_τ∘θ)·φ(τ)) / Z(θ, β_τ), and the loss is the mean negative
log-likelihood over all demonstrations. The paper's two-set loss (Eqs. 6–8) is the
special case where every initial demonstration shares β_init and every targeted
one β_extra: |D_init|·L_init + |D_extra|·L_extra over |D| is exactly this mean.

log Z is estimated by importance sampling over a sample set (the training split)
with a uniform proposal: log Z ≈ logsumexp_j (β∘θ)·φ_j − log N. Demonstrations
sharing a β share one log Z, so a step costs O(N·G·k) for G distinct β vectors.
The gradient is analytic:
∂L/∂θ = mean_τ β_τ∘(E_{θ,β_τ}[φ] − φ(τ)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import AsqError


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
    return demo_phi, demo_beta, sample_phi


def loss_and_grad(
    theta: np.ndarray, demo_phi: np.ndarray, demo_beta: np.ndarray, sample_phi: np.ndarray
) -> tuple[float, np.ndarray]:
    """Mean negative log-likelihood of the demonstrations and its gradient in θ.

    Parameters
    ----------
    theta: (k,) reward weights.
    demo_phi: (m, k) features of the demonstrations.
    demo_beta: (m, k) rationality vector of each demonstration (or one (k,) for all).
    sample_phi: (N, k) features of the importance-sampling set.
    """
    demo_phi, demo_beta, sample_phi = _check(demo_phi, demo_beta, sample_phi)
    groups, inverse = np.unique(demo_beta, axis=0, return_inverse=True)
    counts = np.bincount(inverse.ravel(), minlength=len(groups)) / len(demo_phi)
    sample_t = np.ascontiguousarray(sample_phi.T)
    return _loss_and_grad(np.asarray(theta, float), demo_phi, demo_beta, sample_t, groups, counts)


def _loss_and_grad(theta, demo_phi, demo_beta, sample_phi_t, groups, counts):
    """Core of :func:`loss_and_grad`; ``sample_phi_t`` is the (k, N) transposed sample set."""
    data_term = (demo_beta * demo_phi).mean(axis=0)
    weights = (groups * theta) @ sample_phi_t  # (G, N) logits, one row per distinct β
    peak = weights.max(axis=1, keepdims=True)
    weights -= peak
    np.exp(weights, out=weights)  # in place: this array is the step's main memory traffic
    total = weights.sum(axis=1)
    log_z = np.log(total) + peak[:, 0] - np.log(sample_phi_t.shape[1])
    expected = (sample_phi_t @ weights.T).T / total[:, None]  # E_{θ,β_g}[φ], (G, k)
    loss = float(-data_term @ theta + counts @ log_z)
    grad = -data_term + counts @ (groups * expected)
    return loss, grad


@dataclass
class Adam:
    """Adam (Kingma & Ba, 2015) with the usual defaults."""

    lr: float = 0.01
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8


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

    def fit(self, demo_phi: np.ndarray, demo_beta: np.ndarray, sample_phi: np.ndarray) -> "WeightedMaxEntIRL":
        """Learn θ; sets ``theta_`` and ``loss_`` (the loss at every iteration)."""
        demo_phi, demo_beta, sample_phi = _check(demo_phi, demo_beta, sample_phi)
        groups, inverse = np.unique(demo_beta, axis=0, return_inverse=True)
        counts = np.bincount(inverse.ravel(), minlength=len(groups)) / len(demo_phi)
        opt = Adam(lr=self.lr)
        theta = np.zeros(demo_phi.shape[1])
        m = np.zeros_like(theta)
        v = np.zeros_like(theta)
        losses = np.empty(self.n_iter)
        sample_t = np.ascontiguousarray(sample_phi.T)
        for t in range(1, self.n_iter + 1):
            losses[t - 1], g = _loss_and_grad(theta, demo_phi, demo_beta, sample_t, groups, counts)
            m = opt.beta1 * m + (1 - opt.beta1) * g
            v = opt.beta2 * v + (1 - opt.beta2) * g * g
            m_hat = m / (1 - opt.beta1**t)
            v_hat = v / (1 - opt.beta2**t)
            theta = theta - opt.lr * m_hat / (np.sqrt(v_hat) + opt.eps)
        self.theta_ = theta
        self.loss_ = losses
        return self
