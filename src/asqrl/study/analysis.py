"""The study's analysis as the paper ran it (section "Analysis", appendix "Statistical Methodology").

From ``asq study export``'s files, over one set of tasks for every outcome (the experimental tasks; the
practice task too with ``include_practice``):

* **reward improvement** per participant × condition × task: weighted MaxEnt IRL on
  the task's initial demonstrations plus the participant's, the normalised true
  reward of the top-20 test trajectories under the learned reward, minus that of the
  baseline (:func:`reward_improvement`). The baseline is by default the reward the
  server held (``served``: learned from the initial demonstrations the server drew,
  the one Rollout showed, recorded in ``served.json``), or (``resampled``) a reward
  learned in each repeat from freshly drawn initial demonstrations
  (:mod:`asqrl.study.baseline`). The paper's rule weights (ASQ's β rule, the task's
  feature named) only under a condition that names the feature (a prompt with
  ``{feature}``); the two ablations weight every condition, or none. Learning is
  repeated and the median taken; each repeat draws a fresh random subset of the
  training split as MaxEnt's sample set. An ask-first task answered "no" (``answers.csv``)
  has no demonstrations: its reward is the initial demonstrations' with the feature's
  rationality 0 on every one of them (β_f = 0, so its weight stays 0), scored like any
  other cell, so every participant × condition × task has a value;
* the LMM ``outcome ~ condition + position + (1 | participant)`` with as many levels of
  condition as the study file has (REML, Satterthwaite
  by lmerTest's rules, emmeans, Tukey; :func:`asqrl.stats.fit_lmm` or R), position a
  number (the default, as the paper states it), a factor, or left out, on the reward
  improvement (averaged over the tasks), the raw TLX and its subscales, and the
  demonstrations' durations;
* weighted against unweighted within the naming condition: the paper's paired t-test
  over participant × task, and the same with each participant's tasks averaged
  (df = N − 1); the preferences' counts, χ² and exact multinomial p; the emphasis
  counts; per-participant feature means and standard deviations and the ratios of
  standard deviations between conditions;
* figures laid out like the paper's, the paper's numbers beside this study's, ``report.md``
  and ``analysis.json``.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import AsqError
from ..files import atomic_write, write_rows
from ..irl import PRECISIONS
from .protocol import TLX_SCALES, Protocol, parse_protocol
from .report import beside_paper, figures, report
from .tables import MODELS, check_position, lmm, mean_over_tasks

VARIANTS = {"rule": "rule", "all_weighted": "weighted", "all_unweighted": "unweighted"}  # name: column
SAMPLE_SET = 2000  # trajectories of the training split per repeat (MaxEnt's sample set for log Z)


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        raise AsqError(f"{path} does not exist; is this a folder written by `asq study export`?")
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            return list(csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise AsqError(f"cannot read {path}: {exc}") from None


@dataclass
class StudyData:
    """An export, read back: the study file and the four tables."""

    folder: Path
    protocol: Protocol
    participants: list[dict]
    demonstrations: list[dict]
    tlx: list[dict]
    emphasis: list[dict]
    served: dict | None = None  # served.json: the robot's rewards as the server held them (None: not recorded)
    answers: list[dict] = field(default_factory=list)  # answers.csv: the ask-first answers (none in older exports)

    @classmethod
    def load(cls, folder: str | os.PathLike[str]) -> "StudyData":
        folder = Path(folder)
        if not folder.is_dir():
            raise AsqError(f"{str(folder)!r} is not a folder (give the --out of `asq study export`)")
        study = folder / "study.toml"
        if not study.is_file():
            raise AsqError(f"{study} does not exist; export the study again with this asqrl")
        try:
            protocol = parse_protocol(tomllib.loads(study.read_text(encoding="utf-8")), f"study file {str(study)!r}")
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise AsqError(f"cannot read {study}: {exc}") from None
        # who took part: those who consented (an export from before recruitment has no consent column)
        people = [p for p in _read(folder / "participants.csv") if p.get("consent") in (None, "agreed")]
        served = None
        if (folder / "served.json").is_file():
            try:
                served = json.loads((folder / "served.json").read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise AsqError(f"cannot read {folder / 'served.json'}: {exc}") from None
        answers = _read(folder / "answers.csv") if (folder / "answers.csv").is_file() else []
        data = cls(folder, protocol, people, _read(folder / "demonstrations.csv"), _read(folder / "tlx.csv"),
                   _read(folder / "emphasis.csv"), served, answers)
        if not data.demonstrations:
            raise AsqError(f"{folder}/demonstrations.csv has no demonstrations to analyse")
        return data

    @property
    def naming(self) -> tuple[str, ...]:
        """Conditions whose request names the feature (the paper's Explanation): their demonstrations are
        weighted under the paper's rule."""
        return self.protocol.naming_conditions

    def irrelevant(self) -> dict[tuple, str]:
        """The ask-first answers "no" of those who took part: ``(participant, condition, position, task) →``
        the feature they made irrelevant (position from the participant's order)."""
        orders = {int(p["participant"]): p.get("order", "").split("+") for p in self.participants}
        out = {}
        for a in self.answers:
            who = int(a["participant"])
            if a["matters"] == "no" and who in orders and a["condition"] in orders[who]:
                out[(who, a["condition"], orders[who].index(a["condition"]) + 1, a["task"])] = a["feature"]
        return out

    def tasks(self, include_practice: bool = False) -> tuple:
        """The tasks every outcome is analysed over: the experimental ones, and the practice task too if asked."""
        return self.protocol.tasks if include_practice else self.protocol.experimental_tasks

    def served_rewards(self, pool) -> dict:
        """The served rewards by task (:mod:`asqrl.study.baseline`), checked against ``pool``."""
        from .baseline import from_record

        if self.served is None:
            raise AsqError(f"{self.folder} has no served.json (the robot's rewards as the server held them): export "
                           "the study again with this asqrl, or give --baseline resampled")
        return from_record(self.served, pool, str(self.folder / "served.json"))


def improvements(env, pool, cells: dict, initial: dict, weightings: tuple[str, ...], samples,
                 baseline: dict | None = None, precision: str = "float64") -> dict:
    """One repeat of learning, in one batch: for every cell ``key → (own φ (n, k), initial key, feature)`` and
    ``initial[initial key]`` (pool rows of the initial demonstrations), the change in normalised reward that the
    cell's own demonstrations bring, under each weighting (``asq``: the feature named; ``uniform``).

    A cell ``(own φ, initial key, feature, True)`` is a feature answered irrelevant (an ask-first "no"): no own
    demonstrations, and the initial ones learned with rationality 0 on the feature and 1 elsewhere, under
    every weighting, so the feature's weight stays 0 (its gradient is 0) and the rest is learned as before.

    The baseline is the same for every weighting: the normalised reward of the robot's current reward. Given
    ``baseline[initial key]`` it is that (the served reward's, which Rollout showed); otherwise the reward is
    learned here from the initial demonstrations alone, unweighted, on ``samples``. ``precision``: the engine's
    floating type (:func:`asqrl.irl.learner`)."""
    from ..evaluation import normalized_rewards
    from ..irl import learner
    from ..weighting import Rationality, demonstration_rationalities

    names, levels = tuple(pool.names), Rationality()
    problems, index = [], []
    for init_key, rows in (initial.items() if baseline is None else ()):  # the baseline, learned here
        index.append(("baseline", init_key))
        problems.append((pool.phi_all[rows], demonstration_rationalities(names, len(rows), 0, (), levels,
                                                                          "uniform")))
    for key, (own, init_key, feature, *irrelevant) in cells.items():
        init = pool.phi_all[initial[init_key]]
        for weights in weightings:
            index.append((key, weights))
            if irrelevant and irrelevant[0]:
                beta = np.tile(levels.uniform(len(names)), (len(init), 1))
                beta[:, names.index(feature)] = 0.0
                problems.append((init, beta))
            else:
                problems.append((np.vstack([init, own]), demonstration_rationalities(names, len(init), len(own),
                                                                                     (feature,), levels, weights)))
    thetas = learner(env.n_iter, env.lr, precision).fit_many(problems, samples).theta
    test = pool.phi("test")
    score = dict(zip(index, normalized_rewards(thetas, test, env.theta_star).tolist()))
    if baseline is not None:
        score.update({("baseline", k): v for k, v in baseline.items()})
    return {(key, weights): score[(key, weights)] - score[("baseline", init_key)]
            for key, (_, init_key, *_) in cells.items() for weights in weightings}


@dataclass(frozen=True)
class Learner:
    """What the analysis needs of an environment, as plain data (it travels to worker processes and Ray)."""

    name: str
    theta_star: np.ndarray
    beta_ref: float
    n_iter: int
    lr: float

    @classmethod
    def of(cls, env) -> "Learner":
        return cls(env.name, np.asarray(env.theta_star, dtype=float), float(env.beta_ref), int(env.n_iter),
                   float(env.lr))


BASELINES = ("served", "resampled")


REPEATS_PER_TASK = 4  # repeats of the analysis learned by one task of the executor


def _learn_repeats(context: tuple, draws: list) -> list[dict]:
    """One task of :func:`reward_improvement`: the improvements of a few repeats, each on its own draws."""
    learner, pool, cells, fixed, precision = context
    return [improvements(learner, pool, cells, initial, ("asq", "uniform"), pool.phi_all[samples], fixed, precision)
            for samples, initial in draws]


def reward_improvement(data: StudyData, env, pool, repeats: int = 100, seed: int = 0,
                       sample_set: int = SAMPLE_SET, progress: bool = False, baseline: str = "served",
                       include_practice: bool = False, precision: str = "float64",
                       executor=None) -> list[dict]:
    """One row per participant × condition × task (the experimental tasks, and the practice task if
    ``include_practice``) with the median over ``repeats`` of the change in normalised reward under each
    weighting (``weighted``, ``unweighted``) and ``rule``.

    ``baseline``: ``served`` measures the change from the reward the server held (what Rollout showed),
    learned from the initial demonstrations the server drew; each repeat draws a fresh sample set.
    ``resampled`` also draws fresh initial demonstrations for every repeat and learns the baseline from them.
    ``precision``: the learning engine's floating type, float64 (exact) or float32 (faster). ``executor``
    (:mod:`asqrl.experiments.executors`) learns the repeats in parallel: every repeat's draws are made here
    first, in order, so the result does not depend on it.
    """
    from tqdm.auto import tqdm

    from ..experiments.executors import Serial
    from .baseline import initial_demonstrations

    if repeats < 1:
        raise AsqError("repeats must be at least 1")
    if baseline not in BASELINES:
        raise AsqError(f"the baseline must be {' or '.join(BASELINES)}, not {baseline!r}")
    if precision not in PRECISIONS:
        raise AsqError(f"the precision must be {' or '.join(PRECISIONS)}, not {precision!r}")
    p = data.protocol
    tasks = data.tasks(include_practice)
    if not tasks:
        raise AsqError("no experimental task (every task is marked practice): give --include-practice")
    names = tuple(pool.names)
    missing = [f for f in names if f not in data.demonstrations[0]]
    if missing:
        raise AsqError(f"demonstrations.csv has no column for {', '.join(missing)} (features of {env.name})")
    served = data.served_rewards(pool) if baseline == "served" else None
    raw: dict[tuple, list[np.ndarray]] = {}
    for d in data.demonstrations:
        if d["task"] in {t.name for t in tasks}:
            key = (int(d["participant"]), d["condition"], int(d["position"]), d["task"])
            raw.setdefault(key, []).append(np.array([float(d[f]) for f in names]))
    under = {t.name: t.underspecified for t in tasks}
    none = {key: feature for key, feature in data.irrelevant().items() if key[3] in under}  # ask-first "no"s
    strange = sorted({f for f in none.values() if f not in names})
    if strange:
        raise AsqError(f"answers.csv names the feature {strange[0]!r}, not one of {', '.join(names)}")
    if not raw and not none:
        raise AsqError("no demonstrations of the analysed tasks")
    cells = {key: (pool.normalize(np.array(v)), key[3], under[key[3]]) for key, v in raw.items()}
    cells.update({key: (np.zeros((0, len(names))), key[3], feature, True) for key, feature in none.items()
                  if key not in cells})
    cells = dict(sorted(cells.items()))
    train = pool.indices("train")
    rng = np.random.default_rng([seed, p.seed])
    draws = []  # each repeat's sample set (pool rows) and initial demonstrations, drawn in order
    for r in range(repeats):
        samples = train[rng.choice(len(train), size=min(sample_set, len(train)), replace=False)]
        if served is not None:
            initial = {t.name: served[t.name].rows for t in tasks}
        else:
            initial = {t.name: initial_demonstrations(p, env, pool, t, np.random.default_rng(
                [p.seed, seed, p.tasks.index(t), r])) for t in tasks}
        draws.append((samples, initial))
    fixed = None if served is None else {t.name: served[t.name].normalised for t in tasks}
    chunks = [draws[a:a + REPEATS_PER_TASK] for a in range(0, repeats, REPEATS_PER_TASK)]
    context = (Learner.of(env), pool, cells, fixed, precision)
    learned: list = [None] * len(chunks)
    with tqdm(total=repeats, desc="learning", unit="repeat", disable=not progress) as bar:
        for index, chunk in (executor or Serial()).map(_learn_repeats, context, chunks):
            learned[index] = chunk
            bar.update(len(chunk))
    out: dict[tuple, list[float]] = {}
    for chunk in learned:
        for improvement in chunk:
            for k, v in improvement.items():
                out.setdefault(k, []).append(v)
    rows = []
    for key in cells:
        participant, condition, position, task = key
        weighted, unweighted = float(np.median(out[key, "asq"])), float(np.median(out[key, "uniform"]))
        rows.append({"participant": participant, "condition": condition, "position": position, "task": task,
                     "weighted": weighted, "unweighted": unweighted,
                     "rule": weighted if condition in data.naming else unweighted})
    return rows


def paired_tests(improvement: list[dict], conditions: tuple[str, ...]) -> dict:
    """Weighted against unweighted within each condition that names the feature, two ways:

    * ``pairs``, the paper's: a paired t-test over participant × task pairs (t(23) for 12 people and two tasks).
      A participant's tasks are not independent, so its df overstates the evidence;
    * ``participants``: each participant's tasks averaged first, then paired over participants (df = N − 1).
    """
    from scipy import stats as sps

    out = {}
    for condition in conditions:
        rows = [r for r in improvement if r["condition"] == condition]
        w, u = np.array([r["weighted"] for r in rows]), np.array([r["unweighted"] for r in rows])
        people = sorted({r["participant"] for r in rows})
        pw = np.array([np.mean([r["weighted"] for r in rows if r["participant"] == p]) for p in people])
        pu = np.array([np.mean([r["unweighted"] for r in rows if r["participant"] == p]) for p in people])
        tests = {}
        for name, (a, b) in (("pairs", (w, u)), ("participants", (pw, pu))):
            if len(a) >= 2 and np.ptp(a - b) > 0:
                test = sps.ttest_rel(a, b)
                tests[name] = {"n": int(len(a)), "t": float(test.statistic), "df": int(len(a) - 1),
                               "p": float(test.pvalue), "mean_weighted": float(a.mean()),
                               "se_weighted": float(a.std(ddof=1) / np.sqrt(len(a))),
                               "mean_unweighted": float(b.mean()),
                               "se_unweighted": float(b.std(ddof=1) / np.sqrt(len(b))),
                               "mean_difference": float((a - b).mean())}
        if tests:
            out[condition] = tests
    return out


def demonstration_stats(data: StudyData, names: tuple[str, ...], tasks: tuple[str, ...] | None = None) -> dict:
    """Per participant × condition × task (of ``tasks``; None: all): each feature's mean and standard deviation
    over the demonstrations; and, per feature and pair of conditions, the median ratio of standard deviations
    (first over second)."""
    cells: dict[tuple, list[np.ndarray]] = {}
    for d in data.demonstrations:
        if tasks is not None and d["task"] not in tasks:
            continue
        cells.setdefault((int(d["participant"]), d["condition"], d["task"]), []).append(
            np.array([float(d[f]) for f in names]))
    per_cell = []
    for (participant, condition, task), values in sorted(cells.items()):
        v = np.array(values)
        sd = v.std(axis=0, ddof=1) if len(v) > 1 else np.full(len(names), np.nan)
        per_cell.append({"participant": participant, "condition": condition, "task": task, "n": len(v),
                         "mean": dict(zip(names, v.mean(axis=0).tolist())), "sd": dict(zip(names, sd.tolist()))})
    conditions = data.protocol.condition_names
    ratios = {}
    lookup = {(c["participant"], c["condition"], c["task"]): c for c in per_cell}
    for i, a in enumerate(conditions):
        for b in conditions[i + 1:]:
            for f in names:
                values = [lookup[(pp, a, t)]["sd"][f] / lookup[(pp, b, t)]["sd"][f]
                          for (pp, c, t) in lookup if c == a and (pp, b, t) in lookup
                          and lookup[(pp, b, t)]["sd"][f] > 0 and np.isfinite(lookup[(pp, a, t)]["sd"][f])]
                ratios[f"{a}/{b}:{f}"] = float(np.median(values)) if values else None
    return {"cells": per_cell, "sd_ratios": ratios}


def analyze(data: StudyData, env, pool, out: str | os.PathLike[str], repeats: int = 100, engine: str = "python",
            seed: int = 0, sample_set: int = SAMPLE_SET, progress: bool = False, position: str = "numeric",
            baseline: str = "served", include_practice: bool = False, precision: str = "float64",
            executor=None) -> dict:
    """The whole analysis; writes ``analysis.json``, ``report.md``, the tables and the figures to ``out``.

    Every outcome is analysed over the same tasks (:meth:`StudyData.tasks`), every model with position as
    ``position`` says, every reward improvement against ``baseline``."""
    from ..stats.exact import multinomial_test
    from .baseline import pool_identity

    check_position(position)
    p = data.protocol
    levels = p.condition_names
    names = tuple(pool.names)
    tasks = tuple(t.name for t in data.tasks(include_practice))
    improvement = reward_improvement(data, env, pool, repeats, seed, sample_set, progress, baseline,
                                     include_practice, precision, executor)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    used = min(sample_set, len(pool.indices("train")))  # the sample set's size: at most the training split
    result: dict = {"participants": len(data.participants), "repeats": repeats, "sample_set": used,
                    "sample_set_whole_split": used < sample_set or used == len(pool.indices("train")),
                    "engine": engine, "precision": precision, "conditions": list(levels),
                    "naming_conditions": list(data.naming),
                    "position": position, "model": MODELS[position], "baseline": baseline, "tasks": list(tasks),
                    "practice_included": include_practice, "environment": env.name, "pool": pool_identity(pool),
                    "seed": seed, "study_seed": p.seed, "reward": {}}
    if baseline == "served":
        result["served"] = {t: {"theta": dict(zip(names, s.theta.tolist())), "normalised_reward": s.normalised}
                            for t, s in data.served_rewards(pool).items() if t in tasks}
    for variant, column in VARIANTS.items():
        result["reward"][variant] = lmm(mean_over_tasks(improvement, column), column, levels, engine, position)
    result["weighted_vs_unweighted"] = paired_tests(improvement, data.naming)
    tlx_table = {"participant": [r["participant"] for r in data.tlx], "condition": [r["condition"] for r in data.tlx],
                 "position": [int(r["position"]) for r in data.tlx]}
    result["workload"] = {}
    for scale in ("raw_tlx", *TLX_SCALES):
        table = {**tlx_table, scale: [float(r[scale]) for r in data.tlx]}
        result["workload"][scale] = lmm(table, scale, levels, engine, position)
    demos = [d for d in data.demonstrations if d["task"] in tasks]
    result["duration"] = lmm(mean_over_tasks(
        [{**d, "participant": int(d["participant"]), "position": int(d["position"])} for d in demos],
        "duration_s"), "duration_s", levels, engine, position)
    result["duration_means"] = {c: float(np.mean([float(d["duration_s"]) for d in demos if d["condition"] == c]))
                                for c in levels if any(d["condition"] == c for d in demos)}
    chosen = [r["preference"] for r in data.participants if r.get("preference")]
    counts = [chosen.count(c) for c in levels]
    result["preference"] = {"counts": dict(zip(levels, counts)), "test": multinomial_test(counts) if chosen else None}
    emphasis = {c: {k: 0 for k in ("underspecified", "other", "both", "none")} for c in levels}
    for e in data.emphasis:
        if e["task"] in tasks and e["condition"] in emphasis and e["category"] in emphasis[e["condition"]]:
            emphasis[e["condition"]][e["category"]] += 1
    result["emphasis"] = emphasis
    result["demonstrations"] = demonstration_stats(data, names, tasks)
    if data.answers:  # the ask-first questions: how many were answered, how many "no" (cells with no demonstrations)
        analysed = [a for a in data.answers if a["task"] in tasks]
        result["ask_first"] = {"answers": len(analysed), "no": sum(a["matters"] == "no" for a in analysed),
                               "answers_all_tasks": len(data.answers),
                               "no_all_tasks": sum(a["matters"] == "no" for a in data.answers)}
    write_rows(out / "reward_improvement.csv", improvement)
    result["paper"] = beside_paper(result)
    result["figures"] = figures(data, improvement, result, env, out)
    atomic_write(out / "report.md", lambda h: h.write(report(data, result)))
    atomic_write(out / "analysis.json", lambda h: json.dump(result, h, indent=1))
    result["reward_improvement"] = improvement
    return result
