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
from ..episode import EpisodeConfig, Episodes
from ..features import join_names
from ..irl import WeightedMaxEntIRL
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
) -> Episodes:
    """The episodes of an environment: its simulated person (θ*, β_ref) and its learner settings; with
    ``joint`` (:class:`asqrl.joint.JointReferences`) they detect with the joint detector."""
    return Episodes(pool, references, env.theta_star, env.beta_ref, levels,
                    WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr), config, prior, joint)


def run_episode(episodes: Episodes, condition: Sequence[str], seed: int, labels: RowLabels) -> list[dict]:
    """The result rows of one episode."""
    return result_rows(episodes.run(condition, seed), labels)


def _episode_task(context: tuple[Episodes, RowLabels], task: tuple[tuple[str, ...], int]) -> list[dict]:
    episodes, labels = context
    condition, seed = task
    return run_episode(episodes, condition, seed, labels)


def episode_name(setting: str, condition: Sequence[str], seed: int) -> str:
    """The record name of one episode in a store."""
    return f"{setting}-{join_names(condition) or 'none'}-seed{seed}"


def sweep_store(folder: str | Path, episodes: Episodes, labels: RowLabels) -> EpisodeStore:
    """The store of a sweep's finished episodes, named by everything its rows depend on."""
    return EpisodeStore(folder, artefact_key("sweep", episodes.key(), labels))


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
    ``on_episode`` is called after each episode (progress bars).
    """
    conditions = [tuple(c) for c in conditions]
    seeds = list(seeds)
    done: dict[tuple[tuple[str, ...], int], list[dict]] = {}
    todo = []
    for condition in conditions:
        for seed in seeds:
            saved = store.load(episode_name(labels.setting, condition, seed)) if store is not None else None
            if saved is not None:
                done[condition, seed] = saved
                if on_episode is not None:
                    on_episode()
            else:
                todo.append((condition, seed))
    for index, rows in executor.map(_episode_task, (episodes, labels), todo):
        condition, seed = todo[index]
        done[condition, seed] = rows
        if store is not None:
            store.save(episode_name(labels.setting, condition, seed), rows)
        if on_episode is not None:
            on_episode()
    return [row for condition in conditions for seed in seeds for row in done[condition, seed]]
