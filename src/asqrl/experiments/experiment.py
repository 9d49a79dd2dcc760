"""The paper's single-feature experiment on one environment, from pool to figure.

Each feature is underspecified in turn; 10 initial demonstrations, 0–5 extra;
the five methods; several seeds. β_high/β_low are tuned on the validation split
first. Writes, into the output folder:

* ``results.csv``: one row per (condition, method, n_extra, seed), see :data:`COLUMNS`;
* ``figure.png``: a panel per condition, mean and standard-error band per method;
* ``summary.md``: mean ± standard error per method and n_extra, averaged over conditions;
* ``references.json`` and ``tuning.json``: the fitted references and the tuning table,
  reused when the command is run again on the same pool;
* ``episodes/``: every finished episode, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..detection import FactorisedPrior
from ..envs.base import Environment, get_environment
from ..files import atomic_write
from ..methods import METHODS
from ..pool import TrajectoryPool
from ..reference import ReferenceDistributions, build_or_load
from ..relevance import relevance_prior
from ..relevance.sources import environment_task, resolve_relevance
from ..weighting import Rationality
from .figures import mean_and_se, plot_results
from .runner import EpisodeConfig, run_sweep, write_results
from .store import EpisodeStore, sweep_key
from .tuning import tuned_rationality


@dataclass
class ExperimentResult:
    rows: list[dict]
    levels: Rationality
    tuning: list[dict]
    out: Path


def summary_table(rows: list[dict]) -> dict[str, dict[int, tuple[float, float]]]:
    """Mean and standard error of the normalised reward per method and n_extra, over conditions and seeds."""
    grouped: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        grouped[r["method"]][int(r["n_extra"])].append(float(r["normalized_reward"]))
    return {m: {n: mean_and_se(v) for n, v in sorted(by_n.items())} for m, by_n in grouped.items()}


def summary_markdown(rows: list[dict], levels: Rationality, title: str) -> str:
    table = summary_table(rows)
    ns = sorted({int(r["n_extra"]) for r in rows})
    lines = [f"# {title}", "",
             f"Tuned on the validation split: beta_high = {levels.high:g}, beta_low = {levels.low:g}.", "",
             "Mean normalised reward ± standard error over conditions and seeds (test split).", "",
             "| method | " + " | ".join(f"{n} extra" for n in ns) + " |",
             "|---|" + "---|" * len(ns)]
    for m in [m for m in METHODS if m in table]:
        lines.append(f"| {m} | " + " | ".join(f"{table[m][n][0]:.3f} ± {table[m][n][1]:.3f}" for n in ns) + " |")
    return "\n".join(lines) + "\n"


@dataclass
class Setting:
    """One environment setting ready to run: pool, references (of the analysed features), prior."""

    env: Environment
    pool: TrajectoryPool
    references: ReferenceDistributions
    prior: FactorisedPrior | None
    relevance_source: str | None


def prepare_setting(env: Environment, out: Path, n_init: int = 10, progress: bool = False) -> Setting:
    """Make the pool and the references; filter by relevance where the setting has distractors (θ* = 0)."""
    pool = env.make_pool()
    prior, source, analysed = None, None, pool
    if np.any(env.theta_star == 0):
        relevance = resolve_relevance(environment_task(env))
        kept, prior = relevance_prior(relevance, pool.names)
        analysed, source = pool.select(kept), relevance.source
    references = build_or_load(analysed, env.beta_ref, n_init, out / "references.json", progress=progress)
    return Setting(env, pool, references, prior, source)


def sweep_setting(
    setting: Setting,
    conditions: list[tuple[str, ...]],
    seeds: int,
    config: EpisodeConfig,
    out: Path,
    jobs: int = 1,
    progress: bool = False,
    quick_tuning: bool = False,
    label: str = "",
    executor: str = "local",
) -> tuple[list[dict], Rationality, list[dict]]:
    """Tune β on the single-feature conditions (validation split), then run every episode (test split).

    Finished episodes are recorded under ``out/episodes`` and reused on a rerun.
    """
    s = setting
    levels, table = tuned_rationality(s.env, s.pool, s.references, out / "tuning.json", config, prior=s.prior,
                                      progress=progress, quick=quick_tuning, jobs=jobs, executor=executor)
    store = EpisodeStore(out / "episodes", sweep_key("test", s.pool.fingerprint(), s.references.to_dict(), levels,
                                                     config, s.relevance_source,
                                                     None if s.prior is None else s.prior.p))
    per_episode = len(config.methods) * len(config.points())  # IRL runs learned together in one episode
    with tqdm(total=len(conditions) * seeds * per_episode, desc=f"{label or s.env.name} IRL runs", unit="run",
              disable=not progress) as bar:
        rows = run_sweep(s.env, s.pool, s.references, conditions, range(seeds), levels, config, prior=s.prior,
                         setting=label, on_episode=lambda: bar.update(per_episode),
                         relevance_source=s.relevance_source, jobs=jobs, store=store, executor=executor)
    return rows, levels, table


def run_experiment(
    env_name: str = "grid",
    out: str | Path = "runs/grid",
    seeds: int = 5,
    n_init: int = 10,
    n_extra: int = 5,
    progress: bool = True,
    options: dict | None = None,
    jobs: int = 1,
    executor: str = "local",
) -> ExperimentResult:
    """Run the single-feature experiment for ``env_name`` and write its outputs to ``out``.

    In a setting with distractor features (θ* = 0, e.g. Jaco with 8 features) the
    features are first filtered by relevance: the language model when one is
    configured (``OPENAI_BASE_URL`` or ``ASQ_LLM_MODEL``), else the environment's
    static labels; the source is recorded in ``results.csv`` and ``summary.md``.
    """
    out = Path(out)
    env = get_environment(env_name, **(options or {}))
    setting = prepare_setting(env, out, n_init, progress)
    config = EpisodeConfig(n_init=n_init, n_extra=n_extra)
    rows, levels, table = sweep_setting(setting, env.conditions(), seeds, config, out, jobs, progress,
                                        executor=executor)
    write_results(out / "results.csv", rows)
    title = f"{env.name} ({setting.pool.k} features): one feature underspecified"
    plot_results(rows, out / "figure.png", title=title)
    text = summary_markdown(rows, levels, title)
    if setting.relevance_source:
        text += (f"\nRelevance source: {setting.relevance_source}; features analysed by the detector: "
                 f"{', '.join(setting.references.names)}.\n")
    atomic_write(out / "summary.md", lambda f: f.write(text))
    return ExperimentResult(rows, levels, table, out)
