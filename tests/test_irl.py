import numpy as np
import pytest
from scipy.special import logsumexp

from asqrl.errors import AsqError
from asqrl.evaluation import normalized_reward
from asqrl.irl import WeightedMaxEntIRL, loss_and_grad


@pytest.fixture
def problem(rng):
    sample = rng.random((300, 3))
    demos = sample[:12] + 0.1
    betas = np.repeat(np.array([[1.0, 0.2, 3.0], [0.5, 2.0, 0.0], [1.0, 1.0, 1.0]]), 4, axis=0)
    return demos, betas, sample


def test_gradient_matches_finite_differences(problem, rng):
    demos, betas, sample = problem
    for _ in range(5):
        theta = rng.normal(scale=2.0, size=3)
        _, grad = loss_and_grad(theta, demos, betas, sample)
        h = 1e-6
        numeric = np.array([
            (loss_and_grad(theta + h * e, demos, betas, sample)[0]
             - loss_and_grad(theta - h * e, demos, betas, sample)[0]) / (2 * h)
            for e in np.eye(3)
        ])
        assert np.allclose(grad, numeric, rtol=1e-6, atol=1e-6)


def test_two_groups_equal_the_papers_two_set_loss(rng):
    sample = rng.random((200, 2))
    init, extra = sample[:7], sample[7:10]
    b_init, b_extra = np.array([2.0, 0.1]), np.array([0.1, 2.0])
    theta = np.array([0.7, -0.4])

    def set_loss(d, b):  # Eq. 7 / 8 with the importance-sampled log Z
        return np.mean(-(d * b) @ theta) + logsumexp(sample @ (b * theta)) - np.log(len(sample))

    paper = (len(init) * set_loss(init, b_init) + len(extra) * set_loss(extra, b_extra)) / 10  # Eq. 6
    ours, _ = loss_and_grad(theta, np.vstack([init, extra]), np.vstack([[b_init] * 7, [b_extra] * 3]), sample)
    assert np.isclose(ours, paper)


def test_log_space_survives_huge_rewards(problem):
    demos, betas, sample = problem
    loss, grad = loss_and_grad(np.array([1e4, -3e4, 2e4]), demos, betas, sample)
    assert np.isfinite(loss) and np.all(np.isfinite(grad))


def test_zero_rationality_leaves_a_weight_at_zero(rng):
    sample = rng.random((500, 2))
    demos = sample[np.argsort(-sample[:, 0])[:10]]
    theta = WeightedMaxEntIRL(n_iter=100).fit(demos, np.array([1.0, 0.0]), sample).theta_
    assert theta[1] == 0.0 and theta[0] > 0.5


def test_loss_decreases_and_recovers_direction(rng):
    sample = rng.random((2000, 2))
    demos = sample[np.argsort(-(sample @ [1.0, 1.0]))[:15]]
    irl = WeightedMaxEntIRL(n_iter=200, lr=0.01).fit(demos, np.ones(2), sample)
    assert irl.loss_[-1] < irl.loss_[0]
    assert np.all(irl.theta_ > 0) and 0.5 < irl.theta_[0] / irl.theta_[1] < 2


def test_weighting_helps_when_a_feature_was_random(rng):
    """Demonstrations optimise a and ignore b; a and b trade off in the pool.

    Unweighted IRL reads the demonstrations' low b as a preference against b;
    giving b a low rationality (β_low = 0) in those demonstrations does not.
    """
    cov = [[1.0, -0.6], [-0.6, 1.0]]
    pool = rng.multivariate_normal([0, 0], cov, size=6000)
    train, test = pool[:4000], pool[4000:]
    logits = 3.0 * train[:, 0]
    demos = train[np.argsort(-(logits + rng.gumbel(size=len(train))))[:10]]
    irl = WeightedMaxEntIRL(n_iter=200, lr=0.01)
    unweighted = irl.fit(demos, np.array([1.0, 1.0]), train).theta_
    weighted = irl.fit(demos, np.array([1.0, 0.0]), train).theta_
    theta_star = np.ones(2)
    assert unweighted[1] < 0
    assert normalized_reward(weighted, test, theta_star) > normalized_reward(unweighted, test, theta_star) + 0.05


def test_shapes_are_checked(problem):
    demos, betas, sample = problem
    with pytest.raises(AsqError, match="one rationality vector per demonstration"):
        loss_and_grad(np.zeros(3), demos, betas[:3], sample)
    with pytest.raises(AsqError, match="same features"):
        loss_and_grad(np.zeros(3), demos, betas, sample[:, :2])
