import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.features import Feature
from asqrl.pool import TrajectoryPool, random_split

FEATS = [Feature("a"), Feature("b")]


def test_split_is_60_20_20_and_seeded():
    labels = random_split(1000, seed=3)
    assert np.bincount(labels).tolist() == [600, 200, 200]
    assert np.array_equal(labels, random_split(1000, seed=3))
    assert not np.array_equal(labels, random_split(1000, seed=4))


def test_normalisation_uses_training_statistics_only():
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(200, 2)) * [3.0, 0.1] + [10.0, -5.0]
    pool = TrajectoryPool(raw, FEATS, split_seed=1)
    train = pool.phi("train")
    assert np.allclose(train.min(axis=0), 0) and np.allclose(train.max(axis=0), 1)
    # other splits use the same affine map, so they may leave [0, 1]
    lo, hi = raw[pool.split == 0].min(axis=0), raw[pool.split == 0].max(axis=0)
    assert np.allclose(pool.phi("test"), (raw[pool.split == 2] - lo) / (hi - lo))
    assert np.allclose(pool.normalize(raw), pool.phi_all)


def test_splits_partition_the_pool():
    pool = TrajectoryPool(np.random.default_rng(0).random((50, 2)), FEATS)
    parts = np.concatenate([pool.indices(s) for s in ("train", "val", "test")])
    assert sorted(parts.tolist()) == list(range(50))
    with pytest.raises(AsqError, match="unknown split"):
        pool.indices("dev")


def test_constant_feature_is_an_error():
    raw = np.column_stack([np.arange(10.0), np.ones(10)])
    with pytest.raises(AsqError, match="'b' is constant"):
        TrajectoryPool(raw, FEATS)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_values_are_an_error(bad):
    raw = np.random.default_rng(0).random((10, 2))
    raw[4, 1] = bad
    with pytest.raises(AsqError, match="trajectory 4"):
        TrajectoryPool(raw, FEATS)


def test_shape_must_match_features():
    with pytest.raises(AsqError, match=r"\(N, 2\)"):
        TrajectoryPool(np.zeros((5, 3)), FEATS)


def test_fingerprint_tracks_content():
    raw = np.random.default_rng(0).random((30, 2))
    a = TrajectoryPool(raw, FEATS).fingerprint()
    assert a == TrajectoryPool(raw.copy(), FEATS).fingerprint()
    raw2 = raw.copy()
    raw2[0, 0] += 1e-3
    assert a != TrajectoryPool(raw2, FEATS).fingerprint()


# --- properties -------------------------------------------------------------------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(10, 80), shift=st.floats(-1e3, 1e3), stretch=st.floats(0.1, 1e3))
def test_normalisation_is_fitted_on_the_training_split_only(seed, n, shift, stretch):
    """Whatever the validation and test rows hold, the training rows' normalisation does not move."""
    rng = np.random.default_rng(seed)
    raw = rng.normal(size=(n, 2))
    split = np.random.default_rng(seed + 1).permutation(np.arange(n) % 3).astype(np.int8)
    split[:2] = 0  # at least two distinct training rows
    raw[:2] = [[0.0, 0.0], [1.0, 1.0]]
    pool = TrajectoryPool(raw, FEATS, split=split)
    held_out = split != 0
    moved = raw.copy()
    moved[held_out] = moved[held_out] * stretch + shift
    other = TrajectoryPool(moved, FEATS, split=split)
    assert np.array_equal(pool.low, other.low) and np.array_equal(pool.span, other.span)
    assert np.array_equal(pool.phi("train"), other.phi("train"))
    assert np.allclose(other.phi_all[held_out], (moved[held_out] - pool.low) / pool.span)
