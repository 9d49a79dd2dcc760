"""β from the demonstrations, and how the detection's answer moves with β (asqrl.beta)."""

import itertools

import numpy as np
import pytest

from asqrl.beta import beta_sensitivity, boltzmann_log_likelihood, estimate_beta
from asqrl.demonstrators import SimulatedHuman
from asqrl.features import Feature
from asqrl.pool import TrajectoryPool


def plain_log_likelihood(demos, pool, weights, beta):
    """The reference: the probability of drawing these distinct demonstrations one after another, each from what
    the ones before left, summed over every order they could have come in."""
    candidates = [tuple(p) for p in pool] + [tuple(d) for d in demos if tuple(d) not in {tuple(p) for p in pool}]
    w = {c: np.exp(beta * float(np.dot(weights, c))) for c in candidates}
    total = 0.0
    for order in itertools.permutations(tuple(d) for d in demos):
        left, p = sum(w.values()), 1.0
        for d in order:
            p *= w[d] / left
            left -= w[d]
        total += p
    return np.log(total)


def test_the_likelihood_of_distinct_demonstrations_sums_over_the_orders_they_came_in():
    rng = np.random.default_rng(0)
    pool, weights = rng.random((30, 3)), np.array([1.0, 0.0, 1.0])
    demos = np.vstack([pool[[3, 17]], rng.random((1, 3))])  # two of the pool's rows, one from elsewhere
    betas = (0.5, 5.0, 20.0)
    fast = boltzmann_log_likelihood(demos, pool, weights, np.array(betas))
    assert fast == pytest.approx([plain_log_likelihood(demos, pool, weights, b) for b in betas], rel=1e-6)


@pytest.fixture(scope="module")
def pool():
    return TrajectoryPool(np.random.default_rng(3).random((4000, 4)), [Feature(f"f{i + 1}") for i in range(4)])


@pytest.mark.parametrize("beta_true", [10.0, 20.0, 120.0])
def test_beta_and_the_attended_features_are_recovered(pool, beta_true):
    human = SimulatedHuman(pool, np.ones(4), neglected=("f2",), beta=beta_true)
    rows = human.demonstrate(20, rng=np.random.default_rng(6))
    estimate = estimate_beta(pool.phi_all[rows], pool.phi("train"), pool.names)
    assert estimate.attended == ("f1", "f3", "f4") and not estimate.at_bound
    assert beta_true / 1.6 < estimate.beta < beta_true * 1.6


def test_an_estimate_the_data_push_past_the_bound_says_so(pool):
    best = pool.indices("train")[np.argsort(-pool.phi("train").sum(axis=1))[:10]]  # the ten best: β → ∞
    estimate = estimate_beta(pool.phi_all[best], pool.phi("train"), pool.names, bounds=(0.5, 10.0))
    assert estimate.at_bound and estimate.beta == pytest.approx(10.0, rel=1e-3)


def test_sensitivity_names_the_features_that_flip_and_where():
    answers = {25.0: ("laptop",), 50.0: ("laptop",), 100.0: ("laptop", "cup")}
    s = beta_sensitivity(lambda b: answers[b], 50.0, ("laptop", "table", "cup"))
    assert s.betas == (25.0, 50.0, 100.0) and s.flips == ("cup",)
    assert s.to_dict()["flips"] == {"cup": [100.0]}
    assert s.line().startswith("the answer depends on β: cup is underspecified at β 100")
    same = beta_sensitivity(lambda b: ("laptop",), 80.0, ("laptop", "table"))
    assert same.flips == () and same.line().startswith("the answer is the same from β 40 to 160")
