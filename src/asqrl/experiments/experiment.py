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

Opt-in: ``methods`` adds ASQ-AskFirst (:mod:`asqrl.methods`; ``answer_error`` is its
simulated person's error rate, and ``summary.md`` then also gives the mean numbers
of extra demonstrations and questions), and ``relevance="none"`` turns off the
relevance filtering of a setting with distractors, so the detector analyses every
feature and may name a distractor.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..detection import DETECTORS, FactorisedPrior
from ..envs.base import Environment, get_environment
from ..episode import EpisodeConfig
from ..files import atomic_write
from ..methods import ALL_METHODS, ASK_FIRST, METHODS
from ..pool import TrajectoryPool
from ..errors import AsqError
from ..joint import JointReferences, cached_joint_references
from ..reference import ReferenceDistributions, build_or_load, cached_references
from ..relevance import relevance_prior
from ..relevance.sources import resolve_relevance
from ..weighting import Rationality
from .executors import Executor, Serial, make_executor
from .figures import mean_and_se, plot_results
from .results import RowLabels, write_results
from .runner import environment_episodes, run_sweep, sweep_store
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


def cost_table(rows: list[dict]) -> dict[str, dict[int, tuple[float, float]]]:
    """Mean extra demonstrations actually given and mean questions asked, per method and n_extra (rows that
    have the ASQ-AskFirst columns)."""
    grouped: dict[str, dict[int, list[tuple[int, int]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        grouped[r["method"]][int(r["n_extra"])].append((int(r["demonstrations"]), int(r["questions"])))
    return {m: {n: tuple(np.mean(v, axis=0).tolist()) for n, v in sorted(by_n.items())} for m, by_n in grouped.items()}


def summary_markdown(rows: list[dict], levels: Rationality, title: str) -> str:
    table = summary_table(rows)
    ns = sorted({int(r["n_extra"]) for r in rows})
    lines = [f"# {title}", "",
             f"Tuned on the validation split: beta_high = {levels.high:g}, beta_low = {levels.low:g}.", "",
             "Mean normalised reward ± standard error over conditions and seeds (test split).", "",
             "| method | " + " | ".join(f"{n} extra" for n in ns) + " |",
             "|---|" + "---|" * len(ns)]
    for m in [m for m in ALL_METHODS if m in table]:
        lines.append(f"| {m} | " + " | ".join(f"{table[m][n][0]:.3f} ± {table[m][n][1]:.3f}" for n in ns) + " |")
    if rows and "questions" in rows[0]:
        cost = cost_table(rows)
        lines += ["", "Mean extra demonstrations actually given + yes/no questions asked (ASQ-AskFirst asks one "
                  "question per detected feature before any demonstration, and requests none when every answer "
                  "is no).", "",
                  "| method | " + " | ".join(f"{n} extra" for n in ns) + " |", "|---|" + "---|" * len(ns)]
        for m in [m for m in ALL_METHODS if m in cost]:
            lines.append(f"| {m} | " + " | ".join(f"{cost[m][n][0]:.2f} + {cost[m][n][1]:.2f}" for n in ns) + " |")
    return "\n".join(lines) + "\n"


@dataclass
class Setting:
    """One environment setting ready to run: pool, references (of the analysed features), prior."""

    env: Environment
    pool: TrajectoryPool
    references: ReferenceDistributions
    prior: FactorisedPrior | None
    relevance_source: str | None
    joint: JointReferences | None = None  # the joint detector's references, when it is the one chosen


#: ``relevance`` of :func:`prepare_setting`: the experiments' rule (language model, else static labels), or none.
RELEVANCE_MODES = ("auto", "none")


def prepare_setting(env: Environment, out: Path | None, n_init: int = 10, progress: bool = False,
                    detector: str = "independent", relevance: str = "auto") -> Setting:
    """Make the pool and the references; filter by relevance where the setting has distractors (θ* = 0).

    ``relevance="none"`` skips the filtering: the detector analyses every feature (uniform prior), so it
    can name a distractor, and the rows record the relevance source ``none``.
    The references are kept in ``out/references.json`` (the joint detector's in
    ``out/joint_references.json``), or in the cache folder when ``out`` is ``None``.
    """
    if detector not in DETECTORS:
        raise AsqError(f"unknown detector {detector!r}; choose {' or '.join(DETECTORS)}")
    if relevance not in RELEVANCE_MODES:
        raise AsqError(f"unknown relevance mode {relevance!r}; choose {' or '.join(RELEVANCE_MODES)}")
    pool = env.make_pool()
    prior, source, analysed = None, None, pool
    if np.any(env.theta_star == 0) and relevance == "none":
        source = "none"
    elif np.any(env.theta_star == 0):
        relevance = resolve_relevance(env.relevance_task())
        kept, prior = relevance_prior(relevance, pool.names)
        analysed, source = pool.select(kept), relevance.source
    if out is None:
        references = cached_references(analysed, env.beta_ref, n_init, progress=progress)
    else:
        references = build_or_load(analysed, env.beta_ref, n_init, out / "references.json", progress=progress)
    joint = None
    if detector == "joint":
        joint = cached_joint_references(analysed, env.beta_ref, n_init, progress=progress)
        if out is not None:
            joint.save(out / "joint_references.json")
    return Setting(env, pool, references, prior, source, joint)


def sweep_setting(
    setting: Setting,
    conditions: list[tuple[str, ...]],
    seeds: Sequence[int],
    config: EpisodeConfig,
    out: Path,
    executor: Executor = Serial(),
    progress: bool = False,
    quick_tuning: bool = False,
    label: str = "",
    answer_error: float = 0.0,
    precision: str = "float64",
    samples: int | None = None,
) -> tuple[list[dict], Rationality, list[dict]]:
    """Tune β on the single-feature conditions (validation split), then run every episode (test split).

    The tuning (ASQ alone, whatever ``config.methods``) is recorded in ``out/tuning.json`` and finished
    episodes under ``out/episodes``; both are reused on a rerun with the same inputs. ``answer_error``
    is the simulated person's error rate on ASQ-AskFirst's yes/no questions; ``precision`` and ``samples`` pick
    the learner (:func:`asqrl.irl.learner`).
    """
    s = setting
    labels = RowLabels(s.env.name, label or f"{s.pool.k}-feature", s.relevance_source)
    template = replace(environment_episodes(s.env, s.pool, s.references, Rationality(), config, s.prior, s.joint,
                                            precision, samples), answer_error=answer_error)
    levels, table = tuned_rationality(template, s.env.conditions(), out / "tuning.json", labels, progress=progress,
                                      quick=quick_tuning, executor=executor)
    episodes = replace(template, levels=levels)
    store = sweep_store(out / "episodes", episodes, labels)
    per_episode = len(config.methods) * len(config.points())  # IRL runs learned together in one episode
    with tqdm(total=len(conditions) * len(seeds) * per_episode, desc=f"{label or s.env.name} IRL runs",
              unit="run", disable=not progress) as bar:
        rows = run_sweep(episodes, conditions, seeds, labels, executor, store,
                         on_episode=lambda: bar.update(per_episode))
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
    detector: str = "independent",
    ray_address: str | None = None,
    methods: Sequence[str] = METHODS,
    answer_error: float = 0.0,
    relevance: str = "auto",
    precision: str = "float64",
    samples: int | None = None,
) -> ExperimentResult:
    """Run the single-feature experiment for ``env_name`` and write its outputs to ``out``.

    In a setting with distractor features (θ* = 0, e.g. Jaco with 8 features) the
    features are first filtered by relevance: the language model when one is
    configured (``OPENAI_BASE_URL`` or ``ASQ_LLM_MODEL``), else the environment's
    static labels; the source is recorded in ``results.csv`` and ``summary.md``.
    ``relevance="none"`` analyses every feature instead. ``methods`` (default the
    five) may add ASQ-AskFirst, whose person answers wrongly with probability ``answer_error``.
    ``precision`` "float32" learns with the float32 engine (an option; float64 is the default); ``samples``
    estimates log Z on that many of the training split instead of all of it (faster; it moves the results).
    """
    out = Path(out)
    env = get_environment(env_name, **(options or {}))
    setting = prepare_setting(env, out, n_init, progress, detector, relevance)
    config = EpisodeConfig(n_init=n_init, n_extra=n_extra, methods=tuple(methods))
    rows, levels, table = sweep_setting(setting, env.conditions(), range(seeds), config, out,
                                        make_executor(executor, jobs, ray_address), progress,
                                        answer_error=answer_error, precision=precision, samples=samples)
    write_results(out / "results.csv", rows)
    title = f"{env.name} ({setting.pool.k} features): one feature underspecified"
    plot_results(rows, out / "figure.png", title=title)
    text = summary_markdown(rows, levels, title)
    text += f"\nDetector: {detector}.\n"
    if ASK_FIRST in config.methods:
        text += f"\n{ASK_FIRST}: the simulated person answers each yes/no question wrongly with probability " \
                f"{answer_error:g}.\n"
    if setting.relevance_source == "none":
        text += (f"\nRelevance filtering: none; features analysed by the detector: "
                 f"{', '.join(setting.references.names)}.\n")
    elif setting.relevance_source:
        text += (f"\nRelevance source: {setting.relevance_source}; features analysed by the detector: "
                 f"{', '.join(setting.references.names)}.\n")
    atomic_write(out / "summary.md", lambda f: f.write(text))
    return ExperimentResult(rows, levels, table, out)
