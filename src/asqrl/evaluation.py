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
    return float(normalized_rewards(np.asarray(theta, float)[None], phi, theta_star, top_k)[0])


def normalized_rewards(thetas: np.ndarray, phi: np.ndarray, theta_star: np.ndarray, top_k: int = TOP_K) -> np.ndarray:
    """:func:`normalized_reward` of every row of ``thetas`` (R, k), in one pass over ``phi``.

    The top k are found by a partition, not a sort: the same rows, in the same order, as a stable descending
    sort would give (ties by row order), so the numbers are those of the sort (the tests hold it to one).
    """
    phi = np.asarray(phi, dtype=float)
    if not 1 <= top_k <= len(phi):
        raise AsqError(f"top_k must be between 1 and {len(phi)}, got {top_k}")
    true = phi @ np.asarray(theta_star, float)
    span = true.max() - true.min()
    if span <= 0:
        raise AsqError("the true reward is constant over the evaluation split")
    # one matrix-vector product per θ, not one matrix product: BLAS rounds the two differently in the last bit,
    # and a ranking read off these values should not depend on how many θ were scored together
    thetas = np.asarray(thetas, float)
    if len(thetas) == 0:
        return np.empty(0)
    learned = np.stack([phi @ theta for theta in thetas])  # (R, n)
    top = top_rows(learned, top_k)
    return (true[top].mean(axis=1) - true.min()) / span


def top_rows(values: np.ndarray, k: int) -> np.ndarray:
    """(R, k): the indices of each row's k largest ``values`` (R, n), largest first, ties by lower index first,
    exactly as ``np.argsort(-row, kind="stable")[:k]``, in O(n) a row."""
    r, n = values.shape
    if k >= n or not np.isfinite(values).all():  # NaN orders differently in a partition: take the sort
        return np.argsort(-values, axis=1, kind="stable")[:, :k]
    kth = np.partition(values, n - k, axis=1)[:, n - k, None]  # each row's k-th largest value
    above, at = values > kth, values == kth
    needed = k - above.sum(axis=1, keepdims=True)  # how many of the ties at the k-th value make the cut
    chosen = above | (at & (np.cumsum(at, axis=1) <= needed))
    rows = np.nonzero(chosen)[1].reshape(r, k)  # row order
    order = np.argsort(-np.take_along_axis(values, rows, axis=1), axis=1, kind="stable")
    return np.take_along_axis(rows, order, axis=1)
