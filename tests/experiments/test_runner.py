import csv

import numpy as np
import pytest

from asqrl.experiments import runner
from asqrl.experiments.figures import plot_results
from asqrl.experiments.runner import COLUMNS, EpisodeConfig, run_episode, write_results
from asqrl.experiments.tuning import rationality_grid, tune_rationality
from asqrl.weighting import Rationality

SMALL = EpisodeConfig(n_init=10, n_extra=2)


@pytest.fixture(scope="module")
def episode(grid_env, grid_pool, grid_refs):
    return run_episode(grid_env, grid_pool, grid_refs, ("obstacle",), seed=0, levels=Rationality(1.0, 0.1), config=SMALL)


def test_rows_cover_every_method_and_count(episode):
    rows, detection = episode
    assert len(rows) == 5 * 3
    assert set(rows[0]) == set(COLUMNS)
    assert {r["method"] for r in rows} == set(SMALL.methods)
    assert all(0.0 <= r["normalized_reward"] <= 1.0 for r in rows)
    assert detection.underspecified == ("obstacle",)


def test_asq_equals_oracle_when_detection_is_right(episode):
    rows, _ = episode
    by = {(r["method"], r["n_extra"]): r for r in rows}
    for n in range(3):
        assert by[("ASQ", n)]["normalized_reward"] == by[("Oracle", n)]["normalized_reward"]
        assert by[("ASQ", n)]["detected"] == "obstacle"


def test_episodes_are_reproducible(grid_env, grid_pool, grid_refs, episode):
    again, _ = run_episode(grid_env, grid_pool, grid_refs, ("obstacle",), 0, Rationality(1.0, 0.1), SMALL)
    assert again == episode[0]


def test_tuning_scores_on_validation_never_on_test(grid_env, grid_pool, grid_refs, monkeypatch):
    seen = []
    real = runner.normalized_reward

    def spy(theta, phi, theta_star, top_k):
        seen.append(phi.shape[0])
        assert np.array_equal(phi, grid_pool.phi("val"))
        return real(theta, phi, theta_star, top_k)

    monkeypatch.setattr(runner, "normalized_reward", spy)
    grid = rationality_grid(highs=(1.0,), fractions=(0.0, 0.5))
    best, table = tune_rationality(grid_env, grid_pool, grid_refs, [("goal",)], seeds=(1000,), grid=grid, config=SMALL)
    assert seen and best in grid
    assert [row["beta_low"] for row in table] == [0.0, 0.5]
    assert max(r["validation_reward"] for r in table) == next(
        r["validation_reward"] for r in table if r["beta_low"] == best.low)


def test_results_csv_and_figure(episode, tmp_path):
    rows, _ = episode
    write_results(tmp_path / "results.csv", rows)
    with open(tmp_path / "results.csv") as f:
        read = list(csv.DictReader(f))
    assert tuple(read[0]) == COLUMNS and len(read) == len(rows)
    assert float(read[0]["normalized_reward"]) == pytest.approx(rows[0]["normalized_reward"])
    plot_results(rows, tmp_path / "figure.png")
    assert (tmp_path / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


CONDITIONS = [("goal",), ("obstacle",)]


def test_parallel_and_resumed_sweeps_equal_a_plain_one(grid_env, grid_pool, grid_refs, tmp_path, monkeypatch):
    from asqrl.experiments.runner import run_sweep
    from asqrl.experiments.store import EpisodeStore

    levels = Rationality(1.0, 0.1)
    config = EpisodeConfig(n_init=10, n_extra=1)
    plain = run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config)
    assert run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config, jobs=2) == plain

    store = EpisodeStore(tmp_path, "sweep")
    calls = []

    def interrupt_after_two():
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config, store=store,
                  on_episode=interrupt_after_two)
    ran = []
    real = runner.run_episode
    monkeypatch.setattr(runner, "run_episode", lambda *a, **k: ran.append(a[3:5]) or real(*a, **k))
    resumed = run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config, store=store)
    assert resumed == plain
    assert len(ran) == 2  # the two episodes finished before the interruption were not run again
    assert run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config, store=store) == plain
    assert len(ran) == 2


def test_ray_executor_gives_the_same_rows(grid_env, grid_pool, grid_refs):
    ray = pytest.importorskip("ray")
    from asqrl.experiments.runner import run_sweep

    levels = Rationality(1.0, 0.1)
    config = EpisodeConfig(n_init=10, n_extra=1)
    plain = run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config)
    try:
        on_ray = run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], levels, config, jobs=2,
                           executor="ray")
    finally:
        ray.shutdown()
    assert on_ray == plain


def test_unknown_executor(grid_env, grid_pool, grid_refs):
    from asqrl.errors import AsqError
    from asqrl.experiments.runner import run_sweep

    with pytest.raises(AsqError, match="unknown executor 'dask'"):
        run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0], Rationality(), EpisodeConfig(n_extra=0),
                  executor="dask")


def test_an_error_in_a_worker_stops_the_sweep_and_leaves_no_worker(grid_env, grid_pool, grid_refs, monkeypatch):
    import multiprocessing

    from asqrl.errors import AsqError
    from asqrl.experiments.runner import run_sweep

    real = runner.run_episode

    def fails_on_seed_1(*args, **kwargs):
        if args[4] == 1:
            raise AsqError("episode failed on purpose")
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "run_episode", fails_on_seed_1)  # forked workers inherit the patch
    with pytest.raises(AsqError, match="on purpose") as caught:
        run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1, 2], Rationality(1.0, 0.1),
                  EpisodeConfig(n_init=10, n_extra=1), jobs=2)
    assert isinstance(caught.value.__cause__, runner.WorkerTraceback)
    assert "fails_on_seed_1" in str(caught.value.__cause__)  # the worker's own traceback
    assert multiprocessing.active_children() == []


class _TwoArgumentError(Exception):
    def __init__(self, a, b):
        super().__init__(f"{a} and {b}")


@pytest.mark.parametrize("failure", ["unpicklable", "dies"])
def test_odd_worker_failures_are_reported_in_one_line(grid_env, grid_pool, grid_refs, monkeypatch, failure):
    import multiprocessing
    import os

    from asqrl.errors import AsqError
    from asqrl.experiments.runner import run_sweep

    def broken(*args, **kwargs):
        if failure == "dies":
            os._exit(9)  # as if killed by the out-of-memory killer
        raise _TwoArgumentError("left", "right")  # cannot be rebuilt from pickle

    monkeypatch.setattr(runner, "run_episode", broken)
    expected = (AsqError, "worker process died") if failure == "dies" else (RuntimeError, "left and right")
    with pytest.raises(expected[0], match=expected[1]):
        run_sweep(grid_env, grid_pool, grid_refs, CONDITIONS, [0, 1], Rationality(1.0, 0.1),
                  EpisodeConfig(n_init=10, n_extra=1), jobs=2)
    assert multiprocessing.active_children() == []


def test_an_episodes_batch_gives_the_references_rewards(grid_env, grid_pool, grid_refs):
    """The rows of an episode come from the batched engine; recompute three runs with the literal reference."""
    from asqrl.evaluation import normalized_reward
    from asqrl.irl import reference_fit
    from asqrl.experiments.runner import episode_runs

    levels = Rationality(1.0, 0.1)
    rows, _ = run_episode(grid_env, grid_pool, grid_refs, ("goal",), 3, levels, SMALL)
    runs = episode_runs(grid_env, grid_pool, grid_refs, ("goal",), 3, levels, SMALL)
    sample, test = grid_pool.phi("train"), grid_pool.phi("test")
    for i in (0, 5, 10):  # ASQ with 0 extra, ASQ-Unweighted with 2, Random-Feat with 1
        theta = reference_fit(*runs.problems[i], sample, grid_env.n_iter, grid_env.lr)
        assert rows[i]["method"] == runs.labels[i][0] and rows[i]["n_extra"] == runs.labels[i][1]
        assert rows[i]["normalized_reward"] == normalized_reward(theta, test, grid_env.theta_star)
