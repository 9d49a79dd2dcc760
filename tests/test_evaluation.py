import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.evaluation import normalized_reward, normalized_rewards, top_rows


def test_top_k_mean_rescaled_by_the_range():
    phi = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0], [2.0, 2.0]])  # true rewards 0, 1, 3, 4
    theta_star = np.ones(2)
    assert normalized_reward(np.array([0.0, 1.0]), phi, theta_star, top_k=2) == pytest.approx((3.5 - 0) / 4)
    assert normalized_reward(np.array([1.0, -1.0]), phi, theta_star, top_k=1) == pytest.approx(0.25)
    assert normalized_reward(-theta_star, phi, theta_star, top_k=1) == 0.0


def test_bad_k_and_constant_reward():
    phi = np.ones((5, 2))
    with pytest.raises(AsqError, match="top_k"):
        normalized_reward(np.ones(2), phi, np.ones(2), top_k=6)
    with pytest.raises(AsqError, match="constant"):
        normalized_reward(np.ones(2), phi, np.ones(2), top_k=2)


def plain_normalized_reward(theta, phi, theta_star, top_k):
    """The formula with a full stable sort: the reference the partition is held to."""
    true, learned = phi @ theta_star, phi @ theta
    top = np.argsort(-learned, kind="stable")[:top_k]
    return (true[top].mean() - true.min()) / (true.max() - true.min())


@pytest.mark.parametrize("seed", range(6))
def test_the_partition_gives_the_sorts_numbers_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(25, 400)), int(rng.integers(1, 6))
    phi = rng.random((n, k))
    if seed % 2:  # coarse values and repeated rows: many ties, at the cut too
        phi = np.round(phi * 3) / 3
        phi[rng.integers(0, n, n // 3)] = phi[0]
    thetas = rng.normal(size=(12, k))
    thetas[0] = 0.0  # every trajectory tied
    theta_star = rng.normal(size=k)
    for top_k in (1, 7, 20, n - 1, n):  # n itself takes the sort; n - 1 is the partition's last cut
        fast = normalized_rewards(thetas, phi, theta_star, top_k)
        plain = [plain_normalized_reward(t, phi, theta_star, top_k) for t in thetas]
        assert fast.tolist() == plain
        assert [normalized_reward(t, phi, theta_star, top_k) for t in thetas] == plain


def test_top_rows_is_a_stable_descending_sort():
    values = np.array([[3.0, 1.0, 3.0, 2.0, 3.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    assert top_rows(values, 2).tolist() == [[0, 2], [5, 0]]
    assert top_rows(values, 4).tolist() == [[0, 2, 4, 3], [5, 0, 1, 2]]
    assert top_rows(np.array([[1.0, np.nan, 2.0]]), 2).tolist() == [[2, 0]]  # NaN last, as the sort puts it
    signed = np.array([[0.0, -0.0, np.inf, -np.inf, 0.0, np.inf]])  # −0.0 ties with 0.0; infinities take the sort
    assert top_rows(signed, 3).tolist() == [[2, 5, 0]]
    zeros = np.array([[0.0, -0.0, 1.0, -0.0, 0.0]])
    assert top_rows(zeros, 3).tolist() == [[2, 0, 1]] == np.argsort(-zeros, kind="stable")[:, :3].tolist()
    assert normalized_rewards(np.empty((0, 2)), np.eye(3, 2), np.ones(2), top_k=1).shape == (0,)
