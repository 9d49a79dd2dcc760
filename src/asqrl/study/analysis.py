"""The study's analysis as the paper ran it (section "Analysis", appendix "Statistical Methodology").

From ``asq study export``'s files:

* **reward improvement** per participant × condition × task: weighted MaxEnt IRL on
  the task's initial demonstrations plus the participant's, the normalised true
  reward of the top-20 test trajectories under the learned reward, minus the same
  for the initial demonstrations alone, unweighted: the robot's current reward
  (:func:`reward_improvement`). The paper's
  rule weights (ASQ's β rule, the task's feature named) only under the condition
  that named the feature (a condition whose prompt has ``{feature}``); the two
  ablations weight every condition, or none. Learning is repeated and the median
  taken; each repeat draws fresh initial demonstrations (the simulated person of
  the study file, neglecting the task's feature) and a fresh random subset of the
  training split as MaxEnt's sample set, which is what varies between repeats;
* the LMM ``outcome ~ condition + position + (1 | participant)`` (REML, Satterthwaite,
  emmeans, Tukey; :func:`asqrl.stats.fit_lmm` or R) on the reward improvement
  (averaged over the experimental tasks), the raw TLX and its subscales, and the
  demonstrations' durations;
* a paired t-test of weighted against unweighted within the naming condition,
  over participant × task; the preferences' counts, χ² and exact multinomial p;
  the emphasis counts; per-participant feature means and standard deviations and
  the ratios of standard deviations between conditions;
* figures laid out like the paper's, ``report.md`` and ``analysis.json``.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import AsqError
from ..files import atomic_write, write_rows
from .protocol import TLX_SCALES, Protocol, parse_protocol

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

    @classmethod
    def load(cls, folder: str | os.PathLike[str]) -> "StudyData":
        folder = Path(folder)
        if not folder.is_dir():
            raise AsqError(f"{str(folder)!r} is not a folder (give the --out of `asq study export`)")
        study = folder / "study.toml"
        if not study.is_file():
            raise AsqError(f"{study} does not exist; export the study again with this asqrl")
        try:
            protocol = parse_protocol(tomllib.loads(study.read_text()), f"study file {str(study)!r}")
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise AsqError(f"cannot read {study}: {exc}") from None
        # who took part: those who consented (an export from before recruitment has no consent column)
        people = [p for p in _read(folder / "participants.csv") if p.get("consent") in (None, "agreed")]
        data = cls(folder, protocol, people, _read(folder / "demonstrations.csv"), _read(folder / "tlx.csv"),
                   _read(folder / "emphasis.csv"))
        if not data.demonstrations:
            raise AsqError(f"{folder}/demonstrations.csv has no demonstrations to analyse")
        return data

    @property
    def naming(self) -> tuple[str, ...]:
        """Conditions whose request names the feature (the paper's Explanation): their demonstrations are
        weighted under the paper's rule."""
        return tuple(c.name for c in self.protocol.conditions if "{feature}" in c.prompt)


def improvements(env, pool, cells: dict, initial: dict, weightings: tuple[str, ...], samples) -> dict:
    """One repeat of learning, in one batch: for every cell ``key → (own φ (n, k), initial key, feature)`` and
    ``initial[initial key]`` (pool rows of the initial demonstrations), the change in normalised reward that the
    cell's own demonstrations bring, under each weighting (``asq``: the feature named; ``uniform``).

    The baseline is the same for every weighting: the reward learned from the initial demonstrations alone,
    unweighted (the robot's current reward, the one Rollout shows)."""
    from ..evaluation import normalized_reward
    from ..irl import WeightedMaxEntIRL
    from ..weighting import Rationality, demonstration_rationalities

    names, levels = tuple(pool.names), Rationality()
    problems, index = [], []
    for init_key, rows in initial.items():
        index.append(("baseline", init_key))
        problems.append((pool.phi_all[rows], demonstration_rationalities(names, len(rows), 0, (), levels,
                                                                          "uniform")))
    for key, (own, init_key, feature) in cells.items():
        init = pool.phi_all[initial[init_key]]
        for weights in weightings:
            index.append((key, weights))
            problems.append((np.vstack([init, own]), demonstration_rationalities(names, len(init), len(own),
                                                                                 (feature,), levels, weights)))
    thetas = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit_many(problems, samples).theta
    test = pool.phi("test")
    score = {i: normalized_reward(theta, test, env.theta_star) for i, theta in zip(index, thetas)}
    return {(key, weights): score[(key, weights)] - score[("baseline", init_key)]
            for key, (_, init_key, _) in cells.items() for weights in weightings}


def initial_demonstrations(protocol: Protocol, env, pool, task_index: int, rng) -> np.ndarray:
    """A fresh draw of a task's initial demonstrations: the study file's simulated person, neglecting its feature."""
    from ..demonstrators import SimulatedHuman

    task = [t for t in protocol.tasks if not t.practice][task_index]
    human = SimulatedHuman(pool, env.theta_star, neglected=(task.underspecified,), beta=env.beta_ref)
    return human.demonstrate(protocol.initial_demonstrations, rng=rng)


def reward_improvement(data: StudyData, env, pool, repeats: int = 100, seed: int = 0,
                       sample_set: int = SAMPLE_SET, progress: bool = False) -> list[dict]:
    """One row per participant × condition × task (experimental tasks) with the median over ``repeats`` of the
    change in normalised reward under each weighting (``weighted``, ``unweighted``) and ``rule``."""
    if repeats < 1:
        raise AsqError("repeats must be at least 1")
    p = data.protocol
    tasks = [t for t in p.tasks if not t.practice]
    names = tuple(pool.names)
    missing = [f for f in names if f not in data.demonstrations[0]]
    if missing:
        raise AsqError(f"demonstrations.csv has no column for {', '.join(missing)} (features of {env.name})")
    raw: dict[tuple, list[np.ndarray]] = {}
    for d in data.demonstrations:
        if d["task"] in {t.name for t in tasks}:
            key = (int(d["participant"]), d["condition"], int(d["position"]), d["task"])
            raw.setdefault(key, []).append(np.array([float(d[f]) for f in names]))
    if not raw:
        raise AsqError("no demonstrations of an experimental task (every task is marked practice)")
    under = {t.name: t.underspecified for t in tasks}
    cells = {key: (pool.normalize(np.array(v)), key[3], under[key[3]]) for key, v in sorted(raw.items())}
    train = pool.phi("train")
    rng = np.random.default_rng([seed, p.seed])
    out: dict[tuple, list[float]] = {}
    repeat_iter = range(repeats)
    if progress:
        from tqdm import tqdm

        repeat_iter = tqdm(repeat_iter, desc="learning", unit="repeat")
    for r in repeat_iter:
        samples = train[rng.choice(len(train), size=min(sample_set, len(train)), replace=False)]
        initial = {t.name: initial_demonstrations(p, env, pool, i, np.random.default_rng([p.seed, seed, i, r]))
                   for i, t in enumerate(tasks)}
        for k, v in improvements(env, pool, cells, initial, ("asq", "uniform"), samples).items():
            out.setdefault(k, []).append(v)
    rows = []
    for key in cells:
        participant, condition, position, task = key
        weighted, unweighted = float(np.median(out[key, "asq"])), float(np.median(out[key, "uniform"]))
        rows.append({"participant": participant, "condition": condition, "position": position, "task": task,
                     "weighted": weighted, "unweighted": unweighted,
                     "rule": weighted if condition in data.naming else unweighted})
    return rows


def _mean_over_tasks(rows: list[dict], value: str) -> dict[str, list]:
    """participant × condition means of ``value`` over tasks, as a tidy table for the LMM."""
    cells: dict[tuple, list[float]] = {}
    for r in rows:
        cells.setdefault((r["participant"], r["condition"], r["position"]), []).append(float(r[value]))
    keys = sorted(cells)
    return {"participant": [str(k[0]) for k in keys], "condition": [k[1] for k in keys],
            "position": [k[2] for k in keys], value: [float(np.mean(cells[k])) for k in keys]}


def _lmm(table: dict[str, list], outcome: str, levels: tuple[str, ...], engine: str) -> dict:
    """The model on one outcome; a table it cannot fit (a constant outcome, one participant) is reported as
    ``{"error": why}`` so the rest of the analysis goes on."""
    from ..stats.mixed import fit_lmm

    present = tuple(level for level in levels if level in table["condition"])
    try:
        if engine == "r":
            from ..stats.r_engine import fit_lmm_r

            return fit_lmm_r(table, outcome, "participant", "condition", ("position",), present)
        return fit_lmm(table, outcome, "participant", "condition", ("position",), present)
    except AsqError as exc:
        if engine == "r" and "needs R" in str(exc):
            raise
        return {"outcome": outcome, "error": str(exc)}


def p_text(p: float) -> str:
    """A p-value as a paper writes it: ``p < .001`` or ``p = .034``."""
    if p < 0.001:
        return "p < .001"
    return f"p = {p:.3f}".replace("0.", ".", 1)


def f_text(anova: dict | None) -> str:
    if anova is None:
        return "not fitted"
    den = f"{anova['den_df']:.2f}".rstrip("0").rstrip(".")
    return f"F({anova['num_df']:.0f}, {den}) = {anova['F']:.2f}, {p_text(anova['p'])}"


def demonstration_stats(data: StudyData, names: tuple[str, ...]) -> dict:
    """Per participant × condition × task: each feature's mean and standard deviation over the demonstrations;
    and, per feature and pair of conditions, the median ratio of standard deviations (first over second)."""
    cells: dict[tuple, list[np.ndarray]] = {}
    for d in data.demonstrations:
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
            seed: int = 0, sample_set: int = SAMPLE_SET, progress: bool = False) -> dict:
    """The whole analysis; writes ``analysis.json``, ``report.md``, the tables and the figures to ``out``."""
    from scipy import stats as sps

    from ..stats.exact import multinomial_test

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    p = data.protocol
    levels = p.condition_names
    names = tuple(pool.names)
    improvement = reward_improvement(data, env, pool, repeats, seed, sample_set, progress)
    result: dict = {"participants": len(data.participants), "repeats": repeats, "sample_set": sample_set,
                    "engine": engine, "conditions": list(levels), "naming_conditions": list(data.naming),
                    "model": "outcome ~ condition + position + (1 | participant), REML", "reward": {}}
    for variant, column in VARIANTS.items():
        result["reward"][variant] = _lmm(_mean_over_tasks(improvement, column), column, levels, engine)
    paired = {}
    for condition in data.naming:
        w = np.array([r["weighted"] for r in improvement if r["condition"] == condition])
        u = np.array([r["unweighted"] for r in improvement if r["condition"] == condition])
        if len(w) >= 2:
            test = sps.ttest_rel(w, u)
            paired[condition] = {"n": int(len(w)), "t": float(test.statistic), "df": int(len(w) - 1),
                                 "p": float(test.pvalue), "mean_weighted": float(w.mean()),
                                 "mean_unweighted": float(u.mean()), "mean_difference": float((w - u).mean())}
    result["weighted_vs_unweighted"] = paired
    tlx_table = {"participant": [r["participant"] for r in data.tlx], "condition": [r["condition"] for r in data.tlx],
                 "position": [int(r["position"]) for r in data.tlx]}
    result["workload"] = {}
    for scale in ("raw_tlx", *TLX_SCALES):
        table = {**tlx_table, scale: [float(r[scale]) for r in data.tlx]}
        result["workload"][scale] = _lmm(table, scale, levels, engine)
    result["duration"] = _lmm(_mean_over_tasks(
        [{**d, "participant": int(d["participant"]), "position": int(d["position"])} for d in data.demonstrations],
        "duration_s"), "duration_s", levels, engine)
    chosen = [r["preference"] for r in data.participants if r.get("preference")]
    counts = [chosen.count(c) for c in levels]
    result["preference"] = {"counts": dict(zip(levels, counts)), "test": multinomial_test(counts) if chosen else None}
    emphasis = {c: {k: 0 for k in ("underspecified", "other", "both", "none")} for c in levels}
    for e in data.emphasis:
        if e["condition"] in emphasis and e["category"] in emphasis[e["condition"]]:
            emphasis[e["condition"]][e["category"]] += 1
    result["emphasis"] = emphasis
    result["demonstrations"] = demonstration_stats(data, names)
    write_rows(out / "reward_improvement.csv", improvement)
    from .report import figures, report

    result["figures"] = figures(data, improvement, result, env, out)
    atomic_write(out / "report.md", lambda h: h.write(report(data, result)))
    atomic_write(out / "analysis.json", lambda h: json.dump(result, h, indent=1))
    result["reward_improvement"] = improvement
    return result
