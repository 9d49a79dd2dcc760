import numpy as np
from scipy import stats

from asqrl.envs import get_environment
from asqrl.envs.grid import CELLS, COMPLETIONS, SIZE, make_pool, sample_paths, trajectory_features


def test_pool_has_the_papers_shape(grid_pool):
    assert len(grid_pool) == 30_000
    assert grid_pool.states.shape == (30_000, 9, 2)
    assert grid_pool.names == ("goal", "obstacle")
    assert np.bincount(grid_pool.split).tolist() == [18_000, 6_000, 6_000]


def test_paths_are_legal_and_end_at_the_goal(grid_pool):
    s = grid_pool.states
    info = grid_pool.info
    steps = np.abs(np.diff(s, axis=1)).sum(axis=-1)
    assert np.all(steps <= 1)  # N/S/E/W or stay
    assert np.all((s >= 0) & (s < SIZE))
    assert np.array_equal(s[:, 0], info["start"]) and np.array_equal(s[:, -1], info["goal"])


def test_configurations_use_three_distinct_cells(grid_pool):
    info = grid_pool.info
    assert not np.any(np.all(info["start"] == info["goal"], axis=1))
    assert not np.any(np.all(info["obstacle"] == info["goal"], axis=1))
    assert not np.any(np.all(info["obstacle"] == info["start"], axis=1))
    assert len(np.unique(info["config"])) == 3_000


def test_features_are_oriented_larger_is_better(grid_pool):
    info = grid_pool.info
    raw = trajectory_features(grid_pool.states, info["goal"].astype(float), info["obstacle"].astype(float))
    assert np.allclose(raw, grid_pool.raw)
    assert np.all(grid_pool.raw[:, 0] < 0) and np.all(grid_pool.raw[:, 1] > 0)


def test_paths_are_uniform_over_all_completions():
    rng = np.random.default_rng(0)
    for start, goal in [(0, 24), (0, 23), (9, 0)]:  # exact, one spare move, detours
        total = int(COMPLETIONS[goal, 8, start])
        n = 300 * total
        cells = sample_paths(np.full(n, start), np.full(n, goal), rng)
        _, counts = np.unique(cells, axis=0, return_counts=True)
        assert len(counts) == total  # every legal path occurs
        assert stats.chisquare(counts).pvalue > 1e-3  # and equally often


def test_generation_is_seeded():
    a, b = make_pool(50, 4, seed=5), make_pool(50, 4, seed=5)
    assert np.array_equal(a.states, b.states) and not np.array_equal(a.states, make_pool(50, 4, seed=6).states)


def test_registered_with_the_papers_settings():
    env = get_environment("grid")
    assert (env.beta_ref, env.n_iter, env.lr) == (50.0, 200, 0.01)
    assert env.theta_star.tolist() == [1.0, 1.0]
    assert CELLS.shape == (25, 2)
