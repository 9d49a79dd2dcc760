"""How many participants does a replication need? Simulated whole studies, analysed as the paper did.

For each number of participants N, ``simulations`` studies are simulated in process (no server):
participant i gets the protocol's i-th balanced order, their own parameters drawn once
(:meth:`~asqrl.study.simulate.Model.participant`; the spreads are 0 unless the study file says) and
behaves as :mod:`asqrl.study.simulate`'s model says (attention by condition, uniform targets, Boltzmann
demonstrations among the pool's training trajectories, never one twice); each demonstration is its pool
trajectory's features, which is what the server records for a simulated participant.

Each study is analysed as ``asq study analyze`` does, over the experimental tasks: reward improvement under
the paper's weighting rule, the median over ``repeats`` learning repeats, each repeat on a fresh sample set
of ``sample_set`` training trajectories (the whole training split when it has no more), averaged over the
tasks, then the LMM's F-test for condition. The baseline mirrors the analysis's ``--baseline``:

* ``served`` (the default): what a replication run with this study file would get. Its server draws each
  task's initial demonstrations with the study file's ``seed`` and learns the robot's reward from them on
  the whole training split (:func:`asqrl.study.baseline.served_reward`); a seed fixes them, so every
  simulated study of the file starts from the same served rewards, learned once. Only the participants'
  rewards are learned in each repeat. The power is that of this study file, given its seed.
* ``resampled``: fresh initial demonstrations for every study and repeat, the baseline learned from them on
  the repeat's sample set; the power averages over which initial demonstrations the robot got.

Every simulated study has its own random streams (the participants, the sample sets, the initial
demonstrations), from ``(seed, N, study)`` alone, so no two studies share a sample set and the result
does not depend on how studies are batched or on the executor. Learning is batched where studies do share
a sample set: the whole training split (then, with ``served``, the repeats are the same problems, and
:meth:`~asqrl.irl.WeightedMaxEntIRL.fit_many` solves each once). The power is the fraction of studies with
p < α, with its Monte Carlo standard error √(p(1−p)/S), the studies being independent.

:func:`calibrate` runs the same over a grid of one ``[simulation]`` parameter and reports each value's
median F, beside the paper's F(2, 22) = 14.94 at N = 12.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import AsqError
from ..irl import PRECISIONS
from .analysis import BASELINES, SAMPLE_SET, Learner, improvements
from .baseline import initial_demonstrations, served_reward
from .protocol import Protocol
from .simulate import DEFAULTS, Model, answers_matters, attention, choose_demonstration, training_mask
from .tables import lmm, mean_over_tasks

PAPER_F = 14.94  # the paper's F(2, 22) for condition on reward improvement, 12 participants


def read_study(path: str | None = None) -> tuple[Protocol, Model]:
    """A study file's protocol and its simulated participants' model ([simulation]); None: the paper's protocol."""
    import tomllib
    from pathlib import Path

    from .protocol import default_protocol, parse_protocol

    if path is not None:
        if not Path(path).is_file():
            raise AsqError(f"study file {path!r} does not exist")
        text = Path(path).read_text(encoding="utf-8")
    else:
        text = default_protocol()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AsqError(f"cannot read study file {path!r}: {exc}") from None
    protocol = parse_protocol(data, f"study file {path!r}" if path is not None else "the paper's protocol")
    return protocol, Model.from_study(data)


def simulate_cells(protocol, model: Model, env, pool, n: int, rng) -> dict:
    """The cells of one simulated study of ``n`` participants, over the experimental tasks:
    ``(participant, condition, position, task) → (own φ, task, feature)``; under an ask-first condition a "no"
    (:func:`asqrl.study.simulate.answers_matters`) makes the cell ``(no φ, task, feature, True)``: no
    demonstrations, the feature irrelevant (:func:`asqrl.study.analysis.improvements`)."""
    names = list(pool.names)
    targets = np.asarray(pool.info["target"])
    train = training_mask(pool)
    experimental = {t.name for t in protocol.experimental_tasks}
    cells = {}
    for i in range(n):
        person = model.participant(rng)
        given: list[int] = []
        for position, condition in enumerate(protocol.order_for(i), start=1):
            asks = bool(protocol.condition(condition).ask)
            for task in protocol.tasks:
                if asks and not answers_matters(env.theta_star, names, task.underspecified, person, rng):
                    if task.name in experimental:
                        cells[(i + 1, condition, position, task.name)] = (np.zeros((0, pool.k)), task.name,
                                                                          task.underspecified, True)
                    continue
                focus = attention(protocol, condition, task.name, person, names, rng)
                target = str(rng.choice(protocol.targets))
                rows = []
                for _ in range(protocol.demonstrations_per_task):
                    rows.append(choose_demonstration(env, pool, names, targets, train, given, focus, target, person,
                                                     rng))
                    given.append(rows[-1])
                if task.name in experimental:
                    cells[(i + 1, condition, position, task.name)] = (pool.phi_all[rows], task.name,
                                                                      task.underspecified)
    return cells


@dataclass(frozen=True)
class Plan:
    """How each simulated study is analysed."""

    repeats: int
    sample_set: int
    baseline: str  # one of analysis.BASELINES
    served: dict | None  # task → baseline.Served, with ``served``
    precision: str = "float64"  # the learning engine's floating type (asqrl.irl.learner)


STUDIES_PER_TASK = 10  # simulated studies per task of the executor (each still with its own streams)


def study_streams(seed: int, n: int, study: int) -> tuple[np.random.Generator, ...]:
    """One simulated study's random streams, (participants, sample sets, initial demonstrations), from its
    ``(seed, N, study)`` alone."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence([seed, n, study]).spawn(3))


def sample_sets(pool, plan: Plan, rng) -> list[np.ndarray | None]:
    """One study's sample set for each repeat: pool rows of the training split, fresh for each repeat; None
    for the whole split (when it has no more than ``plan.sample_set`` trajectories)."""
    train = pool.indices("train")
    if plan.sample_set >= len(train):
        return [None] * plan.repeats
    return [np.sort(rng.choice(train, size=plan.sample_set, replace=False)) for _ in range(plan.repeats)]


def study_improvements(protocol, model: Model, learner, pool, plan: Plan, n: int, studies: range,
                       seed: int) -> dict[tuple, float]:
    """Simulate ``studies`` (their numbers) of ``n`` participants and learn them: ``(study, participant,
    condition, position, task) →`` the median over the repeats of the reward improvement under the paper's
    rule."""
    naming = set(protocol.naming_conditions)
    experimental = protocol.experimental_tasks
    groups: dict = {}  # sample set (None: the whole training split, else (study, repeat)) → (rows, cells, initial)
    for s in studies:
        people, sampling, initials = study_streams(seed, n, s)
        cells = simulate_cells(protocol, model, learner, pool, n, people)
        for r, rows in enumerate(sample_sets(pool, plan, sampling)):
            _, group, initial = groups.setdefault(None if rows is None else (s, r), (rows, {}, {}))
            if plan.served is not None:
                initial.update({t.name: plan.served[t.name].rows for t in experimental})
            else:
                initial.update({(s, r, t.name): initial_demonstrations(protocol, learner, pool, t, initials)
                                for t in experimental})
            for (i, condition, position, name), (own, _, *rest) in cells.items():
                group[(s, r, i, condition, position, name)] = (own, name if plan.served else (s, r, name), *rest)
    fixed = None if plan.served is None else {t: v.normalised for t, v in plan.served.items()}
    values: dict[tuple, list[float]] = {}
    for rows, cells, initial in groups.values():
        samples = pool.phi("train") if rows is None else pool.phi_all[rows]
        for weights in ("asq", "uniform"):  # the paper's rule: weighted where the feature was named
            part = {k: v for k, v in cells.items() if (k[3] in naming) == (weights == "asq")}
            if part:
                inits = {v[1]: initial[v[1]] for v in part.values()}
                learned = improvements(learner, pool, part, inits, (weights,), samples, fixed, plan.precision)
                for (k, _), v in learned.items():
                    values.setdefault((k[0], *k[2:]), []).append(v)
    return {k: float(np.median(v)) for k, v in values.items()}


def _studies(context: tuple, task: tuple[int, int, int, int]) -> list[tuple[float, float] | None]:
    """One task: simulate ``count`` studies of ``n`` participants and analyse each; their (p, F) (None: not
    fitted)."""
    protocol, model, learner, pool, plan = context
    n, first, count, seed = task
    studies = range(first, first + count)
    rule = study_improvements(protocol, model, learner, pool, plan, n, studies, seed)
    out: list[tuple[float, float] | None] = []
    for study in studies:
        rows = [{"participant": k[1], "condition": k[2], "position": k[3], "rule": v}
                for k, v in rule.items() if k[0] == study]
        fit = lmm(mean_over_tasks(rows, "rule"), "rule", protocol.condition_names, "python")
        out.append(None if "error" in fit else (float(fit["anova"]["p"]), float(fit["anova"]["F"])))
    return out


def served_rewards(protocol, env, pool) -> dict:
    """Each experimental task's reward as this study file's server would hold it (the ``served`` baseline)."""
    return {t.name: served_reward(protocol, env, pool, t) for t in protocol.experimental_tasks}


def power(protocol, model: Model, env, pool, participants: list[int], simulations: int = 200, alpha: float = 0.05,
          seed: int = 0, sample_set: int = SAMPLE_SET, progress: bool = False, executor=None, repeats: int = 1,
          baseline: str = "served", served: dict | None = None, precision: str = "float64") -> list[dict]:
    """Per N: the share of simulated studies whose condition effect on reward improvement has p < ``alpha``,
    its Monte Carlo standard error, and the median p and F (see the module). ``served``: the served rewards
    by task, if already learned (:func:`served_rewards`). ``precision``: the engine's floating type for the
    simulated studies' learning (the served rewards are the server's, float64)."""
    from ..experiments.executors import Serial

    if simulations < 2 or not participants or min(participants) < 2:
        raise AsqError("power needs at least 2 simulations and at least 2 participants per study")
    if repeats < 1:
        raise AsqError("--repeats must be at least 1")
    if baseline not in BASELINES:
        raise AsqError(f"--baseline must be {' or '.join(BASELINES)}, not {baseline!r}")
    if not protocol.experimental_tasks:
        raise AsqError("the study has no experimental task (every task is marked practice)")
    if precision not in PRECISIONS:
        raise AsqError(f"--precision must be {' or '.join(PRECISIONS)}, not {precision!r}")
    if baseline != "served":
        served = None
    elif served is None:
        served = served_rewards(protocol, env, pool)
    context = (protocol, model, Learner.of(env), pool, Plan(repeats, sample_set, baseline, served, precision))
    tasks = [(n, first, min(STUDIES_PER_TASK, simulations - first), seed)
             for n in participants for first in range(0, simulations, STUDIES_PER_TASK)]
    results: dict[int, list] = {n: [] for n in participants}
    from tqdm.auto import tqdm

    with tqdm(total=len(tasks), desc="simulated studies", unit="batch", disable=not progress) as bar:
        for index, fits in (executor or Serial()).map(_studies, context, tasks):
            results[tasks[index][0]].extend(fits)
            bar.update(1)
    out = []
    for n in participants:
        fits = [f for f in results[n] if f is not None]
        fitted = len(fits)
        share = sum(p < alpha for p, _ in fits) / fitted if fitted else float("nan")
        out.append({"participants": n, "simulations": simulations, "repeats": repeats, "baseline": baseline,
                    "precision": precision, "fitted": fitted, "failed": simulations - fitted, "power": share,
                    "mc_se": float(np.sqrt(share * (1 - share) / fitted)) if fitted else float("nan"),
                    "median_p": float(np.median([p for p, _ in fits])) if fits else float("nan"),
                    "median_F": float(np.median([f for _, f in fits])) if fits else float("nan")})
    return out


def parse_grid(text: str) -> tuple[str, list[float]]:
    """``NAME=V1,V2,...`` (a ``[simulation]`` parameter and its values) as (name, values); bad text is an
    AsqError in one line."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or name not in DEFAULTS:
        raise AsqError(f"--calibrate must be NAME=V1,V2,... with NAME one of {', '.join(DEFAULTS)}, got {text!r}")
    try:
        grid = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        raise AsqError(f"--calibrate {name}: the values must be numbers separated by commas, got {values!r}") from None
    if not grid:
        raise AsqError(f"--calibrate {name}: give at least one value")
    return name, grid


def calibrate(protocol, model: Model, env, pool, name: str, values: list[float], participants: list[int],
              **options) -> list[dict]:
    """:func:`power` for each value of the ``[simulation]`` parameter ``name`` (the rest of ``model`` kept);
    one row per value × N, with how far its median F is from the paper's :data:`PAPER_F` (``closest``: the
    value nearest it at that N)."""
    rows = []
    if options.get("baseline", "served") == "served":
        options = {"served": served_rewards(protocol, env, pool), **options}  # the same for every value: once
    for value in values:
        trial = replace(model, **{name: float(value)})
        rows += [{"parameter": name, "value": float(value), **r}
                 for r in power(protocol, trial, env, pool, participants, **options)]
    for n in participants:
        at = [r for r in rows if r["participants"] == n]
        best = min(at, key=lambda r: abs(r["median_F"] - PAPER_F) if np.isfinite(r["median_F"]) else np.inf)
        for r in at:
            r["closest"] = r is best
    return rows


def plot_power(rows: list[dict], path, alpha: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    n = [r["participants"] for r in rows]
    ax.errorbar(n, [r["power"] for r in rows], yerr=[1.96 * r["mc_se"] for r in rows], marker="o", capsize=3)
    ax.axhline(0.8, color="grey", ls="--", lw=0.8)
    ax.set_ylim(0, 1.02)
    ax.set_xticks(n)
    ax.set_xlabel("participants")
    ax.set_ylabel(f"power (p < {alpha:g})")
    ax.set_title("Detecting the condition effect on reward improvement")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
