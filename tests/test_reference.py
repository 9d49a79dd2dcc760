import json

import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.features import Feature
from asqrl.pool import TrajectoryPool
from asqrl.reference import LOGLIK_FLOOR, ReferenceDistributions, build_or_load, reference_pool_size, subsets


def test_subsets_enumerate_every_combination():
    s = subsets(3)
    assert s.shape == (8, 3)
    assert len({tuple(r) for r in s}) == 8


def test_many_features_sample_subsets():
    s = subsets(30, max_subsets=256, seed=0)
    assert s.shape == (256, 30)
    assert s.any(axis=0).all() and (~s).any(axis=0).all()


def test_pool_size_rule():
    assert reference_pool_size(10) == 20
    assert reference_pool_size(15) == 30


def test_optimised_variances_are_smaller(grid_refs):
    for optimised_out, optimised_in in grid_refs.samples:
        assert len(optimised_out) == len(optimised_in) == 2 * 500
        assert np.median(optimised_in) < 0.2 * np.median(optimised_out)
    mean = grid_refs.df * grid_refs.scale  # mean of a scaled chi-squared
    assert np.all(mean[:, 1] < mean[:, 0])


def test_log_likelihood_is_finite_everywhere(grid_refs):
    for v in [0.0, 1e-300, 1e-3, 0.05, 10.0, 1e6]:
        ll = grid_refs.log_likelihood(np.full(2, v))
        assert ll.shape == (2, 2)
        assert np.all(np.isfinite(ll)) and np.all(ll >= LOGLIK_FLOOR)


def test_save_and_load_round_trip(grid_refs, tmp_path):
    path = tmp_path / "refs.json"
    grid_refs.save(path)
    loaded = ReferenceDistributions.load(path)
    assert loaded == grid_refs
    v = np.array([0.001, 0.04])
    assert np.allclose(loaded.log_likelihood(v), grid_refs.log_likelihood(v))


def test_build_or_load_reuses_and_rebuilds(grid_pool, tmp_path):
    path = tmp_path / "refs.json"
    first = build_or_load(grid_pool, 50.0, 10, path)
    stamp = path.stat().st_mtime_ns
    second = build_or_load(grid_pool, 50.0, 10, path)
    assert path.stat().st_mtime_ns == stamp and second == first
    third = build_or_load(grid_pool, 50.0, 8, path)  # a different n is not a cache hit
    assert third.n_demos == 8 and ReferenceDistributions.load(path).n_demos == 8
    path.write_text("{not json")
    assert build_or_load(grid_pool, 50.0, 10, path) == first


@pytest.mark.parametrize("change", [{"n_draws": 499}, {"seed": 1}, {"max_subsets": 4}, {"beta": 50.0 + 1e-9}])
def test_build_or_load_rebuilds_when_any_input_differs(grid_pool, tmp_path, change):
    path = tmp_path / "refs.json"
    inputs = {"beta": 50.0, "n_draws": 500, "seed": 0, "max_subsets": 1024}
    first = build_or_load(grid_pool, inputs["beta"], 10, path, seed=inputs["seed"], n_draws=inputs["n_draws"],
                          max_subsets=inputs["max_subsets"])
    assert first.matches(grid_pool, inputs["beta"], 10, inputs["n_draws"], inputs["seed"], inputs["max_subsets"])
    inputs.update(change)
    assert not first.matches(grid_pool, inputs["beta"], 10, inputs["n_draws"], inputs["seed"], inputs["max_subsets"])
    second = build_or_load(grid_pool, inputs["beta"], 10, path, seed=inputs["seed"], n_draws=inputs["n_draws"],
                           max_subsets=inputs["max_subsets"])
    assert second.matches(grid_pool, inputs["beta"], 10, inputs["n_draws"], inputs["seed"], inputs["max_subsets"])
    assert ReferenceDistributions.load(path) == second and second.key() != first.key()


def test_cached_references_are_named_by_their_inputs(grid_pool, tmp_path, monkeypatch):
    from asqrl.reference import cached_references

    monkeypatch.setenv("ASQ_CACHE_DIR", str(tmp_path))
    a = cached_references(grid_pool, 50.0, 10)
    b = cached_references(grid_pool, 50.0, 10, n_draws=400)
    assert a.n_draws == 500 and b.n_draws == 400
    assert len(list((tmp_path / "references").iterdir())) == 2
    assert cached_references(grid_pool, 50.0, 10) == a  # read back, not rebuilt


def test_load_rejects_garbage(tmp_path):
    path = tmp_path / "refs.json"
    path.write_text(json.dumps({"format": 99}))
    with pytest.raises(AsqError, match="unknown format"):
        ReferenceDistributions.load(path)


def test_pool_too_small():
    pool = TrajectoryPool(np.random.default_rng(0).random((20, 2)), [Feature("a"), Feature("b")])
    with pytest.raises(AsqError, match="too small"):
        ReferenceDistributions.build(pool, 50.0, 10)


def test_discrete_ties_do_not_break_the_fit():
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 3, size=(300, 2)).astype(float)  # many exact ties: zero variances
    pool = TrajectoryPool(raw, [Feature("a"), Feature("b")])
    refs = ReferenceDistributions.build(pool, 50.0, 10)
    assert np.all(np.isfinite(refs.df)) and np.all(refs.scale > 0)
