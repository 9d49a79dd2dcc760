import numpy as np
import pytest
from scipy.special import logsumexp

from asqrl.errors import AsqError
from asqrl.evaluation import normalized_reward
import asqrl.irl as irl_module
from asqrl.irl import WeightedMaxEntIRL, loss_and_grad, reference_fit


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


def _relative(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def _problems(rng, sample, k, count=8):
    """Runs shaped like an episode's: 10 initial demonstrations with one β, extra ones with others."""
    levels = np.array([3.0, 0.0, 0.5])
    out = []
    for r in range(count):
        m = 10 + r % 4
        betas = np.full((m, k), levels[0])
        betas[:10, r % k] = levels[r % 3]
        for j in range(10, m):
            betas[j] = np.where(np.arange(k) == (r + j) % k, levels[0], levels[1])
        out.append((sample[rng.choice(len(sample), m, replace=False)] + 0.05, betas))
    return out


@pytest.mark.parametrize("k", [2, 4, 7, 8, 9])  # 7 and more: as many product columns as float32's padding, or more
def test_batched_engine_gives_the_references_theta(rng, k):
    sample = rng.random((2000, k))
    problems = _problems(rng, sample, k)
    batch = WeightedMaxEntIRL(n_iter=150, lr=0.05).fit_many(problems, sample)
    for (demos, betas), theta in zip(problems, batch.theta):
        assert _relative(theta, reference_fit(demos, betas, sample, 150, 0.05)) < 1e-10
    assert batch.loss.shape == (len(problems), 150)


def test_batch_equals_one_run_at_a_time_and_keeps_the_order(rng):
    sample = rng.random((1500, 3))
    problems = _problems(rng, sample, 3, count=6)
    irl = WeightedMaxEntIRL(n_iter=80, lr=0.05)
    batch = irl.fit_many(problems[::-1], sample)
    for (demos, betas), theta, loss in zip(problems[::-1], batch.theta, batch.loss):
        one = irl.fit(demos, betas, sample)
        assert _relative(theta, one.theta_) < 1e-12 and np.allclose(loss, one.loss_, rtol=1e-12)


def test_identical_runs_are_solved_once(rng):
    sample = rng.random((800, 2))
    a, b = _problems(rng, sample, 2, count=2)
    shuffled = (a[0][::-1], a[1][::-1])  # same demonstrations in another order: the same run
    batch = WeightedMaxEntIRL(n_iter=50, lr=0.05).fit_many([a, b, a, shuffled], sample)
    assert batch.unique_runs == 2
    assert np.array_equal(batch.theta[0], batch.theta[2]) and np.array_equal(batch.theta[0], batch.theta[3])
    assert not np.allclose(batch.theta[0], batch.theta[1])


def test_huge_weights_take_the_exact_shift_and_still_match(rng, monkeypatch):
    """With β·θ large, the bound on the logits is too loose; the engine falls back to exact maxima."""
    sample = rng.random((500, 2)) * 40
    demos = sample[np.argsort(-sample[:, 0])[:10]]
    betas = np.full((10, 2), 60.0)
    calls = []
    original = irl_module._SampleSet.log_z_and_expectation
    monkeypatch.setattr(irl_module._SampleSet, "log_z_and_expectation",
                        lambda self, w: calls.append(np.abs(w).sum()) or original(self, w))
    theta = WeightedMaxEntIRL(n_iter=60, lr=0.1).fit(demos, betas, sample).theta_
    assert max(calls) * 40 > irl_module.MAX_SHIFT_GAP  # the fallback was needed
    assert _relative(theta, reference_fit(demos, betas, sample, 60, 0.1)) < 1e-10


def test_fit_many_needs_problems(problem):
    with pytest.raises(AsqError, match="at least one problem"):
        WeightedMaxEntIRL().fit_many([], problem[2])


@pytest.mark.parametrize("scale", [1.0, 40.0])
def test_float32_engine_stays_close_to_float64(rng, scale):
    """The float32 option: θ within 1e-4 relative of float64, also where the exact shift is needed (scale 40)."""
    from asqrl.irl import WeightedMaxEntIRL32

    sample = rng.random((3000, 3)) * scale
    problems = _problems(rng, sample, 3, count=5)
    exact = WeightedMaxEntIRL(n_iter=150, lr=0.05).fit_many(problems, sample).theta
    fast = WeightedMaxEntIRL32(n_iter=150, lr=0.05).fit_many(problems, sample).theta
    assert np.all(np.isfinite(fast))
    for a, b in zip(exact, fast):
        assert 0 < _relative(b, a) < 1e-4  # close, and not secretly the float64 engine


def test_precision_names_the_engine_and_keys_it_apart():
    from asqrl.artefacts import artefact_key
    from asqrl.irl import WeightedMaxEntIRL32, learner

    assert type(learner(10, 0.1)) is WeightedMaxEntIRL and type(learner(10, 0.1, "float32")) is WeightedMaxEntIRL32
    assert artefact_key(learner(10, 0.1)) == artefact_key(WeightedMaxEntIRL(n_iter=10, lr=0.1))
    assert artefact_key(learner(10, 0.1, "float32")) != artefact_key(learner(10, 0.1))
    with pytest.raises(AsqError, match="unknown precision 'float16'"):
        learner(10, 0.1, "float16")


def test_samples_learns_on_a_fixed_subset_of_the_sample_set(rng):
    """samples=N: log Z on N rows of the sample set, the same N every call, as if that subset had been given."""
    from asqrl.artefacts import artefact_key
    from asqrl.irl import learner

    sample = rng.random((1000, 3))
    problems = _problems(rng, sample, 3, count=4)
    few = learner(60, 0.05, samples=200)
    subset = few.importance_set(sample)
    assert subset.shape == (200, 3) and np.array_equal(subset, few.importance_set(sample))
    assert len({tuple(r) for r in subset}) == 200 and {tuple(r) for r in subset} <= {tuple(r) for r in sample}
    assert np.array_equal(few.fit_many(problems, sample).theta,
                          WeightedMaxEntIRL(n_iter=60, lr=0.05).fit_many(problems, subset).theta)
    assert not np.array_equal(few.fit_many(problems, sample).theta,
                              WeightedMaxEntIRL(n_iter=60, lr=0.05).fit_many(problems, sample).theta)
    assert learner(60, 0.05, samples=1000).importance_set(sample) is sample  # all of it: the set itself
    assert artefact_key(few) != artefact_key(learner(60, 0.05))
    for bad in (0, -3, 2.5, True):
        with pytest.raises(AsqError, match="at least one sample"):
            learner(60, 0.05, samples=bad)


@pytest.mark.parametrize("k", [2, 4, 9])
def test_float32_padding_changes_the_sums_only_by_rounding_and_float64_not_at_all(rng, k, monkeypatch):
    """float32 pads the second product to 8 columns; the padding is zeros (E[φ] and log Z within float32 rounding
    of the unpadded product) and float64 does not pad (the same bits)."""
    from asqrl import irl

    sample = rng.random((3000, k))
    w = rng.normal(size=(6, k))
    for dtype, padded in ((np.float32, max(k + 1, 8)), (np.float64, k + 1)):
        with_padding = irl._SampleSet(sample, len(w), dtype)
        assert with_padding.blocks_t[0].shape[1] == padded
        monkeypatch.setattr(irl, "PRODUCT_COLUMNS", 1)
        without = irl._SampleSet(sample, len(w), dtype)
        monkeypatch.undo()
        (z1, e1), (z0, e0) = with_padding.log_z_and_expectation(w), without.log_z_and_expectation(w)
        if dtype is np.float64:
            assert np.array_equal(z1, z0) and np.array_equal(e1, e0)
        else:
            assert np.allclose(z1, z0, rtol=1e-5) and np.allclose(e1, e0, rtol=1e-5)


@pytest.mark.slow
def test_batched_engine_matches_the_reference_at_jaco_scale(rng):
    """The paper's Jaco learner: 30,000 sample trajectories, 1000 Adam steps at lr 0.001, β up to 50."""
    sample = rng.random((30000, 4))
    problems = _problems(rng, sample, 4, count=3)
    problems = [(d, b * 50 / 3) for d, b in problems]
    batch = WeightedMaxEntIRL(n_iter=1000, lr=0.001).fit_many(problems, sample)
    for (demos, betas), theta in zip(problems[:2], batch.theta):
        assert _relative(theta, reference_fit(demos, betas, sample, 1000, 0.001)) < 1e-6


def test_non_finite_input_is_refused_not_spread(rng):
    sample = rng.random((100, 2))
    good = (sample[:10], np.ones(2))
    with pytest.raises(AsqError, match="finite"):
        WeightedMaxEntIRL(n_iter=5).fit_many([good, (np.full((10, 2), np.nan), np.ones(2))], sample)
    with pytest.raises(AsqError, match="finite"):
        WeightedMaxEntIRL(n_iter=5).fit_many([good, (sample[:10], np.array([1.0, np.inf]))], sample)
    with pytest.raises(AsqError, match="finite"):
        WeightedMaxEntIRL(n_iter=5).fit_many([good], np.vstack([sample, [np.nan, 0.0]]))


# --- properties -------------------------------------------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), runs=st.integers(1, 6), k=st.integers(1, 4),
       scale=st.sampled_from([0.5, 5.0, 50.0]))
def test_fit_many_of_any_batch_equals_the_runs_one_at_a_time(seed, runs, k, scale):
    rng = np.random.default_rng(seed)
    sample = rng.random((150, k))
    levels = np.array([0.0, 1.0, scale])
    problems = []
    for _ in range(runs):
        n = int(rng.integers(2, 9))
        demos = sample[rng.choice(len(sample), n, replace=False)]
        problems.append((demos, levels[rng.integers(0, 3, size=(n, k))]))
    if runs > 1 and rng.random() < 0.5:
        problems.append(problems[0])  # a duplicate, solved once
    irl = WeightedMaxEntIRL(n_iter=40, lr=0.05)
    batch = irl.fit_many(problems, sample)
    for (demos, betas), theta in zip(problems, batch.theta):
        alone = WeightedMaxEntIRL(n_iter=40, lr=0.05).fit(demos, betas, sample).theta_
        assert np.allclose(theta, alone, rtol=1e-10, atol=1e-12)
