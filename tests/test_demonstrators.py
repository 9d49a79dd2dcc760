import numpy as np
import pytest

from asqrl.demonstrators import SimulatedHuman, sample_distinct
from asqrl.errors import AsqError
from asqrl.features import Feature
from asqrl.pool import TrajectoryPool


def test_draws_are_distinct_and_respect_exclusion(rng):
    logits = rng.normal(size=(50, 40))
    exclude = np.zeros(40, bool)
    exclude[:5] = True
    picks = sample_distinct(logits, 12, rng, exclude)
    assert picks.shape == (50, 12)
    assert all(len(set(row)) == 12 for row in picks)
    assert not np.isin(picks, np.arange(5)).any()


def test_too_many_draws_is_an_error(rng):
    with pytest.raises(AsqError, match="only 3"):
        sample_distinct(np.zeros(3), 4, rng)


def test_gumbel_top_n_matches_sequential_sampling_without_replacement(rng):
    logits = np.log(np.array([0.5, 0.3, 0.2]))
    draws = sample_distinct(np.tile(logits, (200_000, 1)), 2, rng)
    p = np.exp(logits)
    # P(first = i, second = j) = p_i * p_j / (1 - p_i)
    for i, j in [(0, 1), (1, 0), (2, 0), (1, 2)]:
        expected = p[i] * p[j] / (1 - p[i])
        observed = np.mean((draws[:, 0] == i) & (draws[:, 1] == j))
        assert abs(observed - expected) < 0.005


@pytest.fixture
def small_pool():
    raw = np.random.default_rng(0).random((400, 3))
    return TrajectoryPool(raw, [Feature("a"), Feature("b"), Feature("c")])


def test_rationality_of_initial_and_targeted_demonstrations(small_pool):
    human = SimulatedHuman(small_pool, np.array([1.0, 1.0, 0.0]), neglected=("b",), beta=40.0)
    assert human.rationality().tolist() == [40.0, 0.0, 40.0]
    assert human.rationality(["b"]).tolist() == [0.0, 40.0, 0.0]
    # asked only about a feature they do not care about: they behave as initially
    assert human.rationality(["c"]).tolist() == human.rationality().tolist()


def test_demonstrations_come_from_the_training_split_and_follow_beta(small_pool, rng):
    human = SimulatedHuman(small_pool, np.ones(3), neglected=("b",), beta=200.0)
    picks = human.demonstrate(10, rng=rng)
    assert np.all(small_pool.split[picks] == 0)
    train = small_pool.phi("train")
    score = small_pool.phi_all[picks][:, [0, 2]].sum(axis=1)
    assert score.mean() > np.quantile(train[:, [0, 2]].sum(axis=1), 0.95)
    again = human.demonstrate(10, rng=rng, exclude_rows=picks)
    assert not np.isin(again, picks).any()


def test_theta_star_shape_is_checked(small_pool):
    with pytest.raises(AsqError, match="3 weights"):
        SimulatedHuman(small_pool, np.ones(2))


# --- properties -------------------------------------------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=40, deadline=None, derandomize=True)
@given(logits=arrays(float, st.integers(2, 30), elements=st.floats(-20.0, 20.0)), data=st.data())
def test_gumbel_top_n_never_repeats_nor_draws_a_blocked_index(logits, data):
    n_all = len(logits)
    blocked = data.draw(arrays(bool, n_all))
    available = n_all - int(blocked.sum())
    if available == 0:
        return
    n = data.draw(st.integers(1, available))
    picks = sample_distinct(np.tile(logits, (50, 1)), n, np.random.default_rng(data.draw(st.integers(0, 2**32))),
                            blocked)
    assert picks.shape == (50, n)
    assert all(len(set(row)) == n for row in picks.tolist())
    assert not blocked[picks].any()


def _sequential_law(p: np.ndarray, n: int) -> dict[tuple[int, ...], float]:
    """Exact law of n successive softmax draws, each excluding the ones before."""
    law = {(): 1.0}
    for _ in range(n):
        law = {seq + (j,): q * p[j] / (1 - p[list(seq)].sum())
               for seq, q in law.items() for j in range(len(p)) if j not in seq}
    return law


@settings(max_examples=25, deadline=None, derandomize=True)
@given(logits=arrays(float, st.integers(2, 5), elements=st.floats(-3.0, 3.0)), n=st.integers(1, 3))
def test_gumbel_top_n_has_the_law_of_sequential_sampling(logits, n):
    n = min(n, len(logits))
    p = np.exp(logits - logits.max())
    p /= p.sum()
    draws = 40_000
    picks = sample_distinct(np.tile(logits, (draws, 1)), n, np.random.default_rng(7))
    codes = picks @ (len(p) ** np.arange(n))
    for seq, q in _sequential_law(p, n).items():
        observed = np.mean(codes == np.dot(seq, len(p) ** np.arange(n)))
        assert abs(observed - q) < 6 * np.sqrt(q * (1 - q) / draws) + 1e-3, (seq, q, observed)
