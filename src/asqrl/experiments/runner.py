"""Sweeps: every (condition, seed) episode of a setting, on any executor, resumable.

The episode itself is :mod:`asqrl.episode`; where it runs is
:mod:`asqrl.experiments.executors`; what a row holds is
:mod:`asqrl.experiments.results`. A sweep ties them together and keeps every
finished episode in an :class:`EpisodeStore`, so an interrupted sweep resumes.
Every episode draws its randomness from (seed, condition) alone, so the rows are
the same for any executor and any number of workers.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from ..artefacts import artefact_key
from ..detection import Prior
from ..envs.base import Environment
from ..episode import EpisodeConfig, Episodes, run_together
from ..features import join_names
from ..irl import learner
from ..pool import TrajectoryPool
from ..reference import ReferenceDistributions
from ..weighting import Rationality
from .executors import Executor, Serial
from .results import RowLabels, result_rows
from .store import EpisodeStore


def environment_episodes(
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    levels: Rationality,
    config: EpisodeConfig = EpisodeConfig(),
    prior: Prior | None = None,
    joint=None,
    precision: str = "float64",
    samples: int | None = None,
) -> Episodes:
    """The episodes of an environment: its simulated person (θ*, β_ref) and its learner settings; with
    ``joint`` (:class:`asqrl.joint.JointReferences`) they detect with the joint detector; ``precision``
    "float32" learns with :class:`asqrl.irl.WeightedMaxEntIRL32`; ``samples`` estimates log Z on that many of the
    training split (a fixed random subset) instead of all of it."""
    return Episodes(pool, references, env.theta_star, env.beta_ref, levels,
                    learner(env.n_iter, env.lr, precision, samples), config, prior, joint)


def run_episode(episodes: Episodes, condition: Sequence[str], seed: int, labels: RowLabels) -> list[dict]:
    """The result rows of one episode."""
    return result_rows(episodes.run(condition, seed), labels)


def _group_task(context: tuple[Sequence[Episodes], RowLabels],
                task: tuple[tuple[str, ...], list[tuple[int, int]]]) -> list[list[dict]]:
    families, labels = context
    condition, members = task
    results = run_together([(families[f], condition, seed) for f, seed in members])
    return [result_rows(r, labels) for r in results]


def episode_name(setting: str, condition: Sequence[str], seed: int) -> str:
    """The record name of one episode in a store."""
    return f"{setting}-{join_names(condition) or 'none'}-seed{seed}"


def sweep_store(folder: str | Path, episodes: Episodes, labels: RowLabels) -> EpisodeStore:
    """The store of a sweep's finished episodes, named by everything its rows depend on."""
    return EpisodeStore(folder, artefact_key("sweep", episodes.key(), labels))


#: IRL problems learned together in one task, at most (unless one episode has more): a sweep learns all
#: its seeds of a condition together, a tuning its candidates of a (condition, seed). On 2 cores a run
#: cost about 2x less in batches of 96 than of 6 (the per-step numpy calls are shared, and runs that
#: repeat are learned once); beyond about 200 runs a block of logits outgrows the cache.
BATCH_PROBLEMS = 160


def run_sweeps(
    families: Sequence[Episodes],
    conditions: Iterable[Sequence[str]],
    seeds: Iterable[int],
    labels: RowLabels,
    executor: Executor = Serial(),
    stores: Sequence[EpisodeStore | None] | None = None,
    on_episode: Callable[[], None] | None = None,
) -> list[list[dict]]:
    """:func:`run_sweep` for several families of episodes that share the pool and the learner (the tuning's
    candidates), over the same conditions and seeds; one list of rows per family.

    A task is one condition and as many seeds as keep it within :data:`BATCH_PROBLEMS` IRL problems, for
    every family; its runs are learned in one batch (:func:`asqrl.episode.run_together`). How the tasks
    are cut depends only on the sizes, never on the executor.
    """
    conditions = [tuple(c) for c in conditions]
    seeds = list(seeds)
    stores = list(stores) if stores is not None else [None] * len(families)
    done: dict[tuple[int, tuple[str, ...], int], list[dict]] = {}
    per_seed = sum(len(f.config.methods) * len(f.config.points()) for f in families)
    seeds_per_task = max(1, BATCH_PROBLEMS // max(per_seed, 1))
    tasks: list[tuple[tuple[str, ...], list[tuple[int, int]]]] = []
    for condition in conditions:
        for a in range(0, len(seeds), seeds_per_task):
            members = []
            for seed in seeds[a:a + seeds_per_task]:
                for f, store in enumerate(stores):
                    saved = store.load(episode_name(labels.setting, condition, seed)) if store is not None else None
                    if saved is not None:
                        done[f, condition, seed] = saved
                        if on_episode is not None:
                            on_episode()
                    else:
                        members.append((f, seed))
            if members:
                tasks.append((condition, members))
    for index, results in executor.map(_group_task, (list(families), labels), tasks):
        condition, members = tasks[index]
        for (f, seed), rows in zip(members, results):
            done[f, condition, seed] = rows
            if stores[f] is not None:
                stores[f].save(episode_name(labels.setting, condition, seed), rows)
            if on_episode is not None:
                on_episode()
    return [[row for condition in conditions for seed in seeds for row in done[f, condition, seed]]
            for f in range(len(families))]


def run_sweep(
    episodes: Episodes,
    conditions: Iterable[Sequence[str]],
    seeds: Iterable[int],
    labels: RowLabels,
    executor: Executor = Serial(),
    store: EpisodeStore | None = None,
    on_episode: Callable[[], None] | None = None,
) -> list[dict]:
    """Every (condition, seed) episode; rows in condition-then-seed order whatever the executor.

    With a ``store`` each finished episode is saved at once, by this process only,
    and episodes already saved are read back instead of run again.
    ``on_episode`` is called after each episode (progress bars). The seeds of a
    condition are learned together (:func:`run_sweeps`).
    """
    return run_sweeps([episodes], conditions, seeds, labels, executor, [store], on_episode)[0]
