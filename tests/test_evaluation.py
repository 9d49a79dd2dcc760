import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.evaluation import normalized_reward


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
