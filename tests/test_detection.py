import numpy as np
import pytest

from asqrl.demonstrators import SimulatedHuman
from asqrl.detection import (
    FactorisedPrior,
    SubsetPrior,
    detect,
    uniform_prior,
)
from asqrl.errors import AsqError


class FakeReferences:
    """Gives fixed log-likelihoods, to test the model selection on its own."""

    def __init__(self, ll):
        self.ll = np.asarray(ll, float)
        self.names = tuple(f"f{i}" for i in range(len(ll)))

    def log_likelihood(self, variances):
        return self.ll


def demos_for(k):
    return np.random.default_rng(0).random((5, k))


def test_factorised_posterior_equals_enumeration(rng):
    k = 6
    refs = FakeReferences(rng.normal(scale=2.0, size=(k, 2)))
    prior = FactorisedPrior(rng.uniform(0.1, 0.9, size=k))
    fast = detect(demos_for(k), refs, prior)
    slow = detect(demos_for(k), refs, SubsetPrior(prior.log_prob))
    assert fast.underspecified == slow.underspecified
    assert np.allclose(fast.marginals, slow.marginals)
    assert [h for h, _ in fast.posterior] == [h for h, _ in slow.posterior]
    assert np.allclose([p for _, p in fast.posterior], [p for _, p in slow.posterior])
    assert len(fast.posterior) == 2**k and np.isclose(sum(p for _, p in fast.posterior), 1)


def test_map_is_the_features_that_look_unoptimised():
    ll = [[-1.0, -5.0], [-6.0, -1.0], [-2.0, -2.5]]  # column 0: underspecified
    d = detect(demos_for(3), FakeReferences(ll))
    assert d.underspecified == ("f0", "f2")
    assert d.posterior[0][0] == ("f0", "f2")
    assert d.marginal("f1") < 0.01


def test_forty_features_without_enumeration(rng):
    k = 40
    refs = FakeReferences(rng.normal(scale=3.0, size=(k, 2)))
    d = detect(demos_for(k), refs)  # 2^40 subsets would never finish; its cost: benchmarks/detection_cost.py
    probs = [p for _, p in d.posterior]
    assert len(d.posterior) == 20 and probs == sorted(probs, reverse=True)
    assert len({h for h, _ in d.posterior}) == 20
    expected_map = tuple(n for n, (a, b) in zip(refs.names, refs.ll) if a > b)
    assert d.underspecified == expected_map == d.posterior[0][0]


def test_non_factorised_prior_above_the_limit_is_an_error(rng):
    with pytest.raises(AsqError, match="does not factorise"):
        detect(demos_for(21), FakeReferences(np.zeros((21, 2))), SubsetPrior(lambda h: np.zeros(len(h))))


def test_non_factorised_prior_changes_the_answer():
    ll = [[-1.0, -2.0], [-1.0, -2.0]]  # each feature alone looks underspecified
    at_most_one = SubsetPrior(lambda h: np.where(h.sum(axis=1) <= 1, 0.0, -np.inf))
    d = detect(demos_for(2), FakeReferences(ll), at_most_one)
    assert len(d.underspecified) == 1 and all(len(h) <= 1 for h, p in d.posterior if p > 0)


def test_zero_prior_removes_a_feature():
    ll = [[-1.0, -9.0], [-1.0, -9.0]]
    d = detect(demos_for(2), FakeReferences(ll), FactorisedPrior(np.array([0.5, 0.0])))
    assert d.underspecified == ("f0",)
    assert d.marginal("f1") == 0.0
    assert all("f1" not in h for h, _ in d.posterior)
    assert np.isclose(sum(p for _, p in d.posterior), 1)


def test_floored_likelihoods_give_a_proper_posterior(grid_refs):
    for variances in ([0.0, 0.0], [1e8, 1e8], [0.0, 1e8]):
        demos = np.array([[0.0, 0.0], [np.sqrt(2 * v) for v in variances]])
        d = detect(demos, grid_refs)
        probs = np.array([p for _, p in d.posterior])
        assert np.all(np.isfinite(probs)) and np.isclose(probs.sum(), 1)
        assert np.all(np.isfinite(d.marginals))


def test_needs_two_demonstrations(grid_refs):
    with pytest.raises(AsqError, match="at least 2"):
        detect(np.zeros((1, 2)), grid_refs)


@pytest.mark.parametrize("neglected", ["goal", "obstacle"])
def test_recovers_the_planted_feature_on_grid(grid_pool, grid_refs, neglected):
    human = SimulatedHuman(grid_pool, np.ones(2), neglected=(neglected,), beta=50.0)
    hits = 0
    for seed in range(10):
        picks = human.demonstrate(10, rng=np.random.default_rng(seed))
        hits += detect(grid_pool.phi_all[picks], grid_refs).underspecified == (neglected,)
    assert hits >= 9


def test_uniform_prior_is_half():
    assert uniform_prior(3).p.tolist() == [0.5, 0.5, 0.5]
    with pytest.raises(AsqError):
        FactorisedPrior(np.array([1.5]))



# --- properties -------------------------------------------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402

_finite = st.floats(-30.0, 30.0, allow_nan=False)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(k=st.integers(1, 7), data=st.data())
def test_factorised_posterior_equals_enumeration_for_any_prior_and_likelihood(k, data):
    """The O(k) factorised path is the 2^k enumeration of the same prior, hypothesis by hypothesis."""
    ll = data.draw(arrays(float, (k, 2), elements=_finite))
    p = data.draw(arrays(float, k, elements=st.floats(0.02, 0.98)))
    prior = FactorisedPrior(p)
    fast = detect(demos_for(k), FakeReferences(ll), prior)
    slow = detect(demos_for(k), FakeReferences(ll), SubsetPrior(prior.log_prob))
    assert np.allclose(fast.marginals, slow.marginals, atol=1e-12)
    fast_post, slow_post = dict(fast.posterior), dict(slow.posterior)
    assert set(fast_post) == set(slow_post) and len(fast_post) == 2**k
    assert all(np.isclose(fast_post[h], slow_post[h], rtol=1e-9, atol=1e-300) for h in fast_post)
    probs = [q for _, q in fast.posterior]
    assert probs == sorted(probs, reverse=True)
    best = max(slow_post.values())
    assert np.isclose(slow_post[fast.underspecified], best, rtol=1e-9)  # the MAP set is a most probable one
