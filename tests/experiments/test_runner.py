import csv
import multiprocessing
import os

import numpy as np
import pytest

from asqrl.episode import EpisodeConfig
from asqrl.errors import AsqError
from asqrl.experiments import runner
from asqrl.experiments.executors import LocalProcesses, Ray, Serial, WorkerTraceback, make_executor
from asqrl.experiments.figures import plot_results
from asqrl.experiments.results import COLUMNS, RowLabels, write_results
from asqrl.experiments.runner import environment_episodes, run_episode, run_sweep, sweep_store
from asqrl.experiments.store import EpisodeStore
from asqrl.experiments.tuning import rationality_grid, tune_rationality
from asqrl.methods import METHODS
from asqrl.weighting import Rationality

SMALL = EpisodeConfig(n_init=10, n_extra=2)
LABELS = RowLabels("grid", "test")
CONDITIONS = [("goal",), ("obstacle",)]


@pytest.fixture(scope="module")
def episodes(grid_env, grid_pool, grid_refs):
    return environment_episodes(grid_env, grid_pool, grid_refs, Rationality(1.0, 0.1), SMALL)


@pytest.fixture(scope="module")
def rows(episodes):
    return run_episode(episodes, ("obstacle",), 0, LABELS)


def test_rows_cover_every_method_and_count(rows):
    assert len(rows) == len(METHODS) * 3
    assert set(rows[0]) == set(COLUMNS)
    assert [(r["method"], r["n_extra"]) for r in rows] == [(m, n) for m in METHODS for n in range(3)]


def test_asked_and_detected_say_different_things(rows):
    by = {(r["method"], r["n_extra"]): r for r in rows}
    for n in range(3):
        assert by["ASQ", n]["normalized_reward"] == by["Oracle", n]["normalized_reward"]  # detection was right
        assert by["ASQ", n]["asked"] == by["ASQ", n]["detected"] == "obstacle"
        assert by["Oracle", n]["asked"] == "obstacle" and by["Oracle", n]["detected"] == ""
        assert by["Random-Demo", n]["detected"] == by["Random-Feat", n]["detected"] == ""
    assert by["Random-Demo", 0]["asked"] == "none"  # nothing asked yet
    assert by["ASQ-Unweighted", 2]["detected"] == "obstacle"


def test_each_method_alone_gives_its_rows_of_a_full_run(episodes, grid_env, grid_pool, grid_refs):
    """Every method draws from its own stream: running it alone, or after others, changes nothing."""
    from dataclasses import replace

    for condition in CONDITIONS:
        for seed in range(4):
            full = run_episode(episodes, condition, seed, LABELS)
            backwards = replace(episodes, config=replace(SMALL, methods=tuple(reversed(METHODS))))
            assert sorted(run_episode(backwards, condition, seed, LABELS), key=lambda r: r["method"]) == \
                sorted(full, key=lambda r: r["method"])
            for method in ("Random-Feat", "Random-Demo"):
                alone = replace(episodes, config=replace(SMALL, methods=(method,)))
                assert run_episode(alone, condition, seed, LABELS) == [r for r in full if r["method"] == method]


def test_episodes_are_reproducible(episodes, rows):
    assert run_episode(episodes, ("obstacle",), 0, LABELS) == rows


def test_episodes_learned_together_give_the_rows_of_each_alone(episodes):
    """A sweep learns a condition's seeds, and a tuning its candidates, in one batch: the rows are each episode's."""
    from dataclasses import replace

    from asqrl.experiments.runner import run_sweeps

    other = replace(episodes, levels=Rationality(5.0, 0.0))
    together = run_sweeps([episodes, other], CONDITIONS, (0, 1), LABELS)
    for family, rows in zip((episodes, other), together):
        assert rows == [r for c in CONDITIONS for seed in (0, 1) for r in run_episode(family, c, seed, LABELS)]
    assert sweep(episodes) == together[0]


def test_run_sweeps_cuts_tasks_by_size_alone(episodes, monkeypatch):
    from asqrl.experiments import runner as runner_module

    sizes = []
    real = runner_module.run_together
    monkeypatch.setattr(runner_module, "run_together", lambda eps: sizes.append(len(eps)) or real(eps))
    monkeypatch.setattr(runner_module, "BATCH_PROBLEMS", 2 * len(METHODS) * 3)  # two episodes per task
    sweep(episodes, seeds=(0, 1, 2))
    assert sizes == [2, 1, 2, 1]  # per condition: seeds 0 and 1 together, then seed 2


def test_tuning_scores_on_validation_never_on_test(episodes, grid_pool, monkeypatch):
    from asqrl import episode as episode_module

    seen = []
    real = episode_module.normalized_rewards

    def spy(thetas, phi, theta_star, top_k):
        seen.append(phi.shape[0])
        assert np.array_equal(phi, grid_pool.phi("val"))
        return real(thetas, phi, theta_star, top_k)

    monkeypatch.setattr(episode_module, "normalized_rewards", spy)
    grid = rationality_grid(highs=(1.0,), fractions=(0.0, 0.5))
    best, table = tune_rationality(episodes, [("goal",)], seeds=(1000,), grid=grid)
    assert seen and best in grid
    assert [row["beta_low"] for row in table] == [0.0, 0.5]
    assert max(r["validation_reward"] for r in table) == next(
        r["validation_reward"] for r in table if r["beta_low"] == best.low)


def test_results_csv_and_figure(rows, tmp_path):
    write_results(tmp_path / "results.csv", rows)
    with open(tmp_path / "results.csv") as f:
        read = list(csv.DictReader(f))
    assert tuple(read[0]) == COLUMNS and len(read) == len(rows)
    assert float(read[0]["normalized_reward"]) == pytest.approx(rows[0]["normalized_reward"])
    plot_results(rows, tmp_path / "figure.png")
    assert (tmp_path / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def sweep(episodes, executor=Serial(), store=None, on_episode=None, seeds=(0, 1)):
    return run_sweep(episodes, CONDITIONS, seeds, LABELS, executor, store, on_episode)


def test_parallel_and_resumed_sweeps_equal_a_plain_one(episodes, tmp_path, monkeypatch):
    plain = sweep(episodes)
    assert sweep(episodes, LocalProcesses(2)) == plain

    store = EpisodeStore(tmp_path, "sweep")
    calls = []

    def interrupt_after_two():
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep(episodes, store=store, on_episode=interrupt_after_two)
    ran = []
    real = runner.run_together
    monkeypatch.setattr(runner, "run_together", lambda episodes: ran.extend(episodes) or real(episodes))
    assert sweep(episodes, store=store) == plain
    assert len(ran) == 2  # the two episodes finished before the interruption were not run again
    assert sweep(episodes, store=store) == plain
    assert len(ran) == 2


def test_ray_executor_gives_the_same_rows(episodes):
    ray = pytest.importorskip("ray")
    plain = sweep(episodes)
    try:
        on_ray = sweep(episodes, Ray(2))
    finally:
        ray.shutdown()
    assert on_ray == plain


def test_unknown_executor():
    with pytest.raises(AsqError, match="unknown executor 'dask'"):
        make_executor("dask")


def test_a_store_is_named_by_every_input(episodes, tmp_path):
    from dataclasses import replace

    base = sweep_store(tmp_path, episodes, LABELS).folder
    changed = [
        replace(episodes, levels=Rationality(1.0, 0.1 + 1e-12)),
        replace(episodes, theta_star=episodes.theta_star + [0, 1e-12]),
        replace(episodes, beta=episodes.beta + 1e-9),
        replace(episodes, config=replace(SMALL, n_extra=3)),
        replace(episodes, config=replace(SMALL, methods=("ASQ",))),
        replace(episodes, irl=replace(episodes.irl, lr=0.0100000001)),
    ]
    folders = {sweep_store(tmp_path, e, LABELS).folder for e in changed}
    folders |= {sweep_store(tmp_path, episodes, RowLabels("grid", "test", "static")).folder}
    assert base not in folders and len(folders) == len(changed) + 1


def test_an_error_in_a_worker_stops_the_sweep_and_leaves_no_worker(episodes, monkeypatch):
    real = runner.run_together

    def fails_on_seed_1(episodes):
        if any(seed == 1 for _, _, seed in episodes):
            raise AsqError("episode failed on purpose")
        return real(episodes)

    monkeypatch.setattr(runner, "run_together", fails_on_seed_1)  # forked workers inherit the patch
    with pytest.raises(AsqError, match="on purpose") as caught:
        sweep(episodes, LocalProcesses(2), seeds=(0, 1, 2))
    assert isinstance(caught.value.__cause__, WorkerTraceback)
    assert "fails_on_seed_1" in str(caught.value.__cause__)  # the worker's own traceback
    assert multiprocessing.active_children() == []


class _TwoArgumentError(Exception):
    def __init__(self, a, b):
        super().__init__(f"{a} and {b}")


@pytest.mark.parametrize("failure", ["unpicklable", "dies"])
def test_odd_worker_failures_are_reported_in_one_line(episodes, monkeypatch, failure):
    def broken(*args, **kwargs):
        if failure == "dies":
            os._exit(9)  # as if killed by the out-of-memory killer
        raise _TwoArgumentError("left", "right")  # cannot be rebuilt from pickle

    monkeypatch.setattr(runner, "run_together", broken)
    expected = (AsqError, "worker process died") if failure == "dies" else (RuntimeError, "left and right")
    with pytest.raises(expected[0], match=expected[1]):
        sweep(episodes, LocalProcesses(2))
    assert multiprocessing.active_children() == []


def test_an_episodes_batch_gives_the_references_rewards(episodes, grid_env, grid_pool):
    """The rows of an episode come from the batched engine; recompute three runs with the literal reference."""
    from asqrl.evaluation import normalized_reward
    from asqrl.irl import reference_fit

    rows = run_episode(episodes, ("goal",), 3, LABELS)
    planned = episodes.plan(("goal",), 3)
    sample, test = grid_pool.phi("train"), grid_pool.phi("test")
    for i in (0, 5, 10):  # ASQ with 0 extra, ASQ-Unweighted with 2, Random-Feat with 1
        theta = reference_fit(*planned.problems[i], sample, grid_env.n_iter, grid_env.lr)
        assert (rows[i]["method"], rows[i]["n_extra"]) == (planned.runs[i].method, planned.runs[i].n_extra)
        assert rows[i]["normalized_reward"] == normalized_reward(theta, test, grid_env.theta_star)
