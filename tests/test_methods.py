import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.methods import make_plan
from asqrl.weighting import Rationality

NAMES = ("laptop", "table", "human", "coffee")
LEVELS = Rationality(high=2.0, low=0.5)


def plan(method, detected=("human",), truth=("laptop",), n_extra=5, seed=0):
    return make_plan(method, NAMES, detected, truth, n_extra, np.random.default_rng(seed))


def test_asq_asks_what_it_detected_and_weights_by_the_rule():
    p = plan("ASQ")
    assert p.requests == (("human",),) * 5
    betas = p.rationalities(NAMES, n_init=3, n_extra=2, levels=LEVELS)
    assert betas.shape == (5, 4)
    assert betas[:3].tolist() == [[2.0, 2.0, 0.5, 2.0]] * 3
    assert betas[3:].tolist() == [[0.5, 0.5, 2.0, 0.5]] * 2
    # before any extra demonstration ASQ already discounts the detected feature
    assert p.rationalities(NAMES, 3, 0, LEVELS).tolist() == [[2.0, 2.0, 0.5, 2.0]] * 3


def test_unweighted_asks_the_same_but_weights_uniformly():
    p = plan("ASQ-Unweighted")
    assert p.requests == plan("ASQ").requests
    assert np.all(p.rationalities(NAMES, 3, 4, LEVELS) == LEVELS.high)


def test_oracle_uses_the_truth():
    p = plan("Oracle", detected=("human",), truth=("coffee", "laptop"))
    assert p.requests == (("laptop", "coffee"),) * 5
    assert p.asked(NAMES, 0) == ("laptop", "coffee")


def test_random_feat_draws_once_random_demo_each_time():
    sizes = set()
    varied = False
    for seed in range(20):
        feat = plan("Random-Feat", truth=("laptop", "human"), seed=seed)
        assert len(set(feat.requests)) == 1 and len(feat.requests[0]) == 2
        demo = plan("Random-Demo", truth=("laptop", "human"), seed=seed)
        sizes |= {len(r) for r in demo.requests}
        varied |= len(set(demo.requests)) > 1
    assert sizes == {2} and varied


def test_random_demo_weights_initial_demos_by_the_union_of_requests_so_far():
    p = plan("Random-Demo", truth=("laptop",), seed=3)
    first, second = p.requests[0], p.requests[1]
    betas = p.rationalities(NAMES, n_init=2, n_extra=2, levels=LEVELS)
    union = set(first) | set(second)
    assert betas[:2].tolist() == [[0.5 if n in union else 2.0 for n in NAMES]] * 2
    assert betas[2].tolist() == [2.0 if n in first else 0.5 for n in NAMES]
    assert betas[3].tolist() == [2.0 if n in second else 0.5 for n in NAMES]
    assert np.all(p.rationalities(NAMES, 2, 0, LEVELS) == 2.0)


def test_nothing_detected_means_plain_requests_weighted_like_the_initial_ones():
    p = plan("ASQ", detected=())
    assert p.requests == (None,) * 5
    assert np.all(p.rationalities(NAMES, 2, 3, LEVELS) == LEVELS.high)


def test_unknown_method():
    with pytest.raises(AsqError, match="unknown method 'Greedy'; choose from ASQ, ASQ-Unweighted"):
        plan("Greedy")
