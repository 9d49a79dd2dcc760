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

from ..detection import Prior
from ..envs.base import Environment
from ..files import atomic_write
from ..pool import TrajectoryPool
from ..reference import ReferenceDistributions
from ..weighting import Rationality
from .runner import EpisodeConfig, run_sweep
from .store import EpisodeStore, sweep_key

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
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    conditions: Sequence[Sequence[str]],
    seeds: Sequence[int] = TUNING_SEEDS,
    grid: Sequence[Rationality] | None = None,
    config: EpisodeConfig = EpisodeConfig(),
    prior: Prior | None = None,
    on_step: Callable[[], None] | None = None,
    jobs: int = 1,
    store_folder: str | Path | None = None,
    executor: str = "local",
) -> tuple[Rationality, list[dict]]:
    """Pick (β_high, β_low) by ASQ's mean validation reward; returns it and the score table.

    ``jobs`` runs episodes in parallel; with ``store_folder`` finished episodes are
    kept on disk, so an interrupted tuning resumes.
    """
    grid = list(grid) if grid is not None else rationality_grid()
    val_config = replace(config, split="val", methods=("ASQ",))
    table = []
    for levels in grid:
        store = None
        if store_folder is not None:
            store = EpisodeStore(store_folder, sweep_key("tuning", pool.fingerprint(), references.to_dict(), levels,
                                                         val_config, seeds, None if prior is None else prior.p))
        rows = run_sweep(env, pool, references, conditions, seeds, levels, val_config, prior, jobs=jobs,
                         store=store, executor=executor)
        table.append({"beta_high": levels.high, "beta_low": levels.low,
                      "validation_reward": float(np.mean([r["normalized_reward"] for r in rows]))})
        if on_step is not None:
            on_step()
    best = max(range(len(grid)), key=lambda i: (table[i]["validation_reward"], -i))
    return grid[best], table


def save_tuning(path: str | Path, best: Rationality, table: list[dict], key: str) -> None:
    """Record the tuned pair and the whole score table as JSON."""
    data = {"key": key, "beta_high": best.high, "beta_low": best.low, "table": table}
    atomic_write(path, lambda f: json.dump(data, f, indent=1))


def load_tuning(path: str | Path, key: str) -> tuple[Rationality, list[dict]] | None:
    """The tuned pair recorded at ``path`` for ``key``, or ``None`` if absent or stale."""
    try:
        data = json.loads(Path(path).read_text())
        if data.get("key") != key:
            return None
        return Rationality(float(data["beta_high"]), float(data["beta_low"])), list(data["table"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def tuned_rationality(
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    path: str | Path,
    config: EpisodeConfig = EpisodeConfig(),
    prior: Prior | None = None,
    progress: bool = False,
    quick: bool = False,
    jobs: int = 1,
    executor: str = "local",
) -> tuple[Rationality, list[dict]]:
    """Tune on the single-feature conditions, or reuse the result recorded at ``path``.

    ``quick`` tunes on one seed and scores only 0 and ``n_extra`` extra
    demonstrations (what ``asq demo`` does for the slower Jaco learner).
    """
    seeds = QUICK_SEEDS if quick else TUNING_SEEDS
    if quick:
        config = replace(config, eval_points=(0, config.n_extra))
    key = (f"{env.name}-{pool.fingerprint()}-n{config.n_init}-x{config.n_extra}-points{config.points()}"
           f"-seeds{','.join(map(str, seeds))}")
    recorded = load_tuning(path, key)
    if recorded is not None:
        return recorded
    grid = rationality_grid()
    conditions = env.conditions()
    with tqdm(total=len(grid), desc="tuning beta on validation", unit="pair", disable=not progress,
              leave=False) as bar:
        best, table = tune_rationality(env, pool, references, conditions, seeds=seeds, grid=grid, config=config,
                                       prior=prior, on_step=bar.update, jobs=jobs,
                                       store_folder=Path(path).parent / "episodes", executor=executor)
    save_tuning(path, best, table, key)
    return best, table
