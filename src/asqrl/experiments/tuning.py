"""Tuning β_high and β_low on the validation split, never on the test split.

For every pair of a documented grid, ASQ is run with the simulated human on
tuning seeds that the experiments do not use, and scored on the *validation*
split; the score is the mean normalised reward over conditions, seeds and
0…n_extra extra demonstrations. The best pair wins; ties go to the earlier pair
of the grid (smaller β_high, then smaller β_low).

The grid is β_high ∈ {1, 5, 20, 50} × β_low = f·β_high with f ∈ {0, 0.1, 0.25, 0.5}.
Only the ratio and the overall scale matter, because β multiplies θ inside the
likelihood and Adam's step is per coordinate.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..artefacts import artefact_key
from ..cache import cache_path
from ..episode import Episodes
from ..files import atomic_write
from ..weighting import Rationality
from .executors import Executor, Serial
from .results import RowLabels
from .runner import run_sweeps, sweep_store

BETA_HIGH_GRID = (1.0, 5.0, 20.0, 50.0)
BETA_LOW_FRACTIONS = (0.0, 0.1, 0.25, 0.5)
TUNING_SEEDS = (1000, 1001, 1002)
QUICK_SEEDS = (1000,)


def rationality_grid(
    highs: Sequence[float] = BETA_HIGH_GRID, fractions: Sequence[float] = BETA_LOW_FRACTIONS
) -> list[Rationality]:
    """The candidate (β_high, β_low) pairs, in tie-breaking order."""
    return [Rationality(h, f * h) for h in highs for f in fractions]


def tune_rationality(
    episodes: Episodes,
    conditions: Sequence[Sequence[str]],
    seeds: Sequence[int] = TUNING_SEEDS,
    grid: Sequence[Rationality] | None = None,
    on_step: Callable[[], None] | None = None,
    executor: Executor = Serial(),
    store_folder: str | Path | None = None,
    labels: RowLabels = RowLabels("", "tuning"),
) -> tuple[Rationality, list[dict]]:
    """Pick (β_high, β_low) by ASQ's mean validation reward; returns it and the score table.

    ``episodes`` gives everything but the levels (its own are replaced by each
    candidate) and the split (always validation). With ``store_folder`` finished
    episodes are kept on disk, so an interrupted tuning resumes. ``on_step`` is
    called after each finished episode, of any candidate.
    """
    grid = list(grid) if grid is not None else rationality_grid()
    validation = validation_episodes(episodes)
    candidates = [replace(validation, levels=levels) for levels in grid]
    stores = [sweep_store(store_folder, c, labels) if store_folder is not None else None for c in candidates]
    # every candidate's episode of a (condition, seed) in one batch: the demonstrations are the same, only the
    # β differ, and runs the β do not change (nothing detected, say) are learned once
    swept = run_sweeps(candidates, conditions, seeds, labels, executor, stores, on_episode=on_step)
    table = [{"beta_high": levels.high, "beta_low": levels.low,
              "validation_reward": float(np.mean([r["normalized_reward"] for r in rows]))}
             for levels, rows in zip(grid, swept)]
    best = max(range(len(grid)), key=lambda i: (table[i]["validation_reward"], -i))
    return grid[best], table


def validation_episodes(episodes: Episodes) -> Episodes:
    """The episodes tuning runs: ASQ alone, scored on the validation split."""
    return replace(episodes, config=replace(episodes.config, split="val", methods=("ASQ",)))


def save_tuning(path: str | Path, best: Rationality, table: list[dict], key: str) -> None:
    """Record the tuned pair and the whole score table as JSON."""
    data = {"key": key, "beta_high": best.high, "beta_low": best.low, "table": table}
    atomic_write(path, lambda f: json.dump(data, f, indent=1))


def load_tuning(path: str | Path, key: str) -> tuple[Rationality, list[dict]] | None:
    """The tuned pair recorded at ``path`` for ``key``, or ``None`` if absent or stale."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if data.get("key") != key:
            return None
        return Rationality(float(data["beta_high"]), float(data["beta_low"])), list(data["table"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def tuning_key(episodes: Episodes, conditions: Sequence[Sequence[str]], seeds: Sequence[int],
               grid: Sequence[Rationality], labels: RowLabels) -> str:
    """Content key of a tuning: every input of every episode it runs, and the grid."""
    template = replace(validation_episodes(episodes), levels=Rationality())
    return artefact_key("tuning", template.key(), [tuple(c) for c in conditions], tuple(seeds), tuple(grid), labels)


def tuned_rationality(
    episodes: Episodes,
    conditions: Sequence[Sequence[str]],
    path: str | Path | None = None,
    labels: RowLabels = RowLabels("", "tuning"),
    progress: bool = False,
    quick: bool = False,
    executor: Executor = Serial(),
) -> tuple[Rationality, list[dict]]:
    """Tune on ``conditions``, or reuse the tuning recorded at ``path`` if it was made from the same inputs.

    ``path`` defaults to a file in the cache folder named by the tuning's key;
    finished tuning episodes are kept in ``episodes/`` beside it, so an
    interrupted tuning resumes. ``quick`` tunes on one seed and scores only 0 and
    ``n_extra`` extra demonstrations (what ``asq demo`` does for the slower Jaco learner).
    """
    seeds = QUICK_SEEDS if quick else TUNING_SEEDS
    if quick:
        n_extra = episodes.config.n_extra
        episodes = replace(episodes, config=replace(episodes.config, eval_points=(0, n_extra)))
    grid = rationality_grid()
    key = tuning_key(episodes, conditions, seeds, grid, labels)
    path = Path(path) if path is not None else cache_path("tuning", key)
    recorded = load_tuning(path, key)
    if recorded is not None:
        return recorded
    with tqdm(total=len(grid) * len(conditions) * len(seeds), desc="tuning beta on validation", unit="episode",
              disable=not progress, leave=False) as bar:
        best, table = tune_rationality(episodes, conditions, seeds=seeds, grid=grid, on_step=bar.update,
                                       executor=executor, store_folder=path.parent / "episodes", labels=labels)
    save_tuning(path, best, table, key)
    return best, table


def environment_rationality(env, pool, n_init: int, progress: bool = False) -> Rationality:
    """β_high/β_low for ``env``'s ``pool`` and ``n_init`` initial demonstrations, tuned on validation as ``asq demo``
    tunes them (cached): the levels for learning from recorded demonstrations when none are given."""
    from ..episode import EpisodeConfig
    from ..reference import cached_references
    from .runner import environment_episodes

    references = cached_references(pool, env.beta_ref, n_init, progress=progress)
    template = environment_episodes(env, pool, references, Rationality(), EpisodeConfig(n_init=n_init))
    levels, _ = tuned_rationality(template, env.conditions(), None, RowLabels(env.name, "demo"), progress=progress,
                                  quick=env.quick_demo_tuning)
    return levels
