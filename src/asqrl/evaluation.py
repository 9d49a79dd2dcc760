"""How good is a learned reward? The paper's normalised top-k reward.

Rank the evaluation trajectories by the learned reward θᵀφ, take the top k
(k = 20), and report their mean true reward θ*ᵀφ rescaled by the range of true
rewards over the whole evaluation split: 0 is the worst trajectory, 1 the best.
"""

from __future__ import annotations

import numpy as np

from .errors import AsqError

TOP_K = 20


def normalized_reward(theta: np.ndarray, phi: np.ndarray, theta_star: np.ndarray, top_k: int = TOP_K) -> float:
    """(mean θ*ᵀφ over the top-k under θ − min θ*ᵀφ) / (max − min) over ``phi``.

    Ties in the learned reward are broken by row order, so the result is deterministic.

    >>> phi = np.array([[0.0], [1.0], [2.0]])
    >>> normalized_reward(np.array([1.0]), phi, np.array([1.0]), top_k=1)
    1.0
    """
    phi = np.asarray(phi, dtype=float)
    if not 1 <= top_k <= len(phi):
        raise AsqError(f"top_k must be between 1 and {len(phi)}, got {top_k}")
    true = phi @ np.asarray(theta_star, float)
    learned = phi @ np.asarray(theta, float)
    top = np.argsort(-learned, kind="stable")[:top_k]
    span = true.max() - true.min()
    if span <= 0:
        raise AsqError("the true reward is constant over the evaluation split")
    return float((true[top].mean() - true.min()) / span)
