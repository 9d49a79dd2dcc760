"""The paper's whole simulated evaluation behind one call (``asq reproduce``).

Settings, each tuned on its own (β_high/β_low on the validation split, single-feature
conditions), then run on the test split:

* ``grid``: GridRobot, each feature underspecified (paper figure ``fig:grid_base``);
* ``jaco-4``: JacoRobot, 4 task features, each single feature and each pair (``fig:jaco_base``);
* ``jaco-8``: JacoRobot with 4 distractors, relevance filtering first, singles and pairs
  (``fig:jaco_extra``);
* ``jaco-plain``: JacoRobot's 4 task features with plain (uncapped) distances,
  singles and pairs: not in the paper; the setting where its detector's
  independence assumption fails (``--detector joint`` is the one made for it).

Outputs in the folder: ``results.csv`` (the runner's columns plus ``relevance_source``),
``summary.csv``/``summary.md`` (mean ± standard error per setting × condition × method ×
n_extra), ``detection.csv``/``detection.md`` (how often ASQ's MAP set was the true
one, per condition), one PNG per paper figure, and ``report.md``. Each setting keeps
its references, tuning and finished episodes in a subfolder, so an interrupted run
resumes. ``quick`` is a reduced version for CI: 2 seeds, a 300-pair Jaco pool and
β tuned on one seed.

``methods`` may add the opt-in ASQ-AskFirst (``+ASQ-AskFirst`` on the command line),
whose simulated person answers its yes/no questions wrongly with probability
``answer_error``; ``results.csv`` then has the columns ``questions``,
``demonstrations`` and ``irrelevant`` (:mod:`asqrl.experiments.results`).
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from ..envs.base import get_environment
from ..errors import AsqError
from ..irl import learner
from ..files import atomic_write, write_rows
from ..methods import ALL_METHODS, ASK_FIRST, METHODS
from ..episode import EpisodeConfig
from .executors import make_executor
from .experiment import prepare_setting, summary_table, sweep_setting
from .figures import mean_and_se, plot_results
from .results import write_results


@dataclass(frozen=True)
class SettingSpec:
    name: str
    env: str
    options: dict
    sizes: tuple[int, ...]
    figure: str
    caption: str


def settings(quick: bool) -> list[SettingSpec]:
    pairs = {"pairs": 300} if quick else {}
    return [
        SettingSpec("grid", "grid", {}, (1,), "grid_base", "GridRobot, one feature underspecified"),
        SettingSpec("jaco-4", "jaco", {"features": 4, **pairs}, (1, 2), "jaco_base",
                    "JacoRobot, (a) one and (b) two features underspecified"),
        SettingSpec("jaco-8", "jaco", {"features": 8, **pairs}, (1, 2), "jaco_extra",
                    "JacoRobot with 4 distractors, (a) one and (b) two features underspecified"),
        SettingSpec("jaco-plain", "jaco-plain", {**pairs}, (1, 2), "jaco_plain",
                    "JacoRobot with plain distances (not in the paper), (a) one and (b) two features underspecified"),
    ]


def _summary_rows(rows: list[dict]) -> list[dict]:
    grouped: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        grouped[r["setting"], r["underspecified"], r["method"], int(r["n_extra"])].append(r["normalized_reward"])
    out = []
    for (setting, condition, method, n), values in grouped.items():
        mean, se = mean_and_se(values)
        out.append({"setting": setting, "underspecified": condition, "method": method, "n_extra": n,
                    "mean": f"{mean:.6f}", "se": f"{se:.6f}", "runs": len(values)})
    return out


def _detection_rows(rows: list[dict]) -> list[dict]:
    episodes: dict[tuple, list[bool]] = defaultdict(list)
    for r in rows:
        if r["method"] == "ASQ" and int(r["n_extra"]) == 0:
            episodes[r["setting"], r["underspecified"]].append(r["detected"] == r["underspecified"])
    return [{"setting": s, "underspecified": c, "episodes": len(v), "correct": sum(v),
             "accuracy": f"{sum(v) / len(v):.3f}"} for (s, c), v in episodes.items()]


def _markdown_summary(summary: list[dict]) -> str:
    lines = ["# Normalised reward, mean ± standard error over seeds (test split)", ""]
    by_setting: dict[str, list[dict]] = defaultdict(list)
    for r in summary:
        by_setting[r["setting"]].append(r)
    for setting, items in by_setting.items():
        ns = sorted({r["n_extra"] for r in items})
        lines += [f"## {setting}", "", "| underspecified | method | " + " | ".join(f"{n} extra" for n in ns) + " |",
                  "|---|---|" + "---|" * len(ns)]
        cell = {(r["underspecified"], r["method"], r["n_extra"]): f"{float(r['mean']):.3f} ± {float(r['se']):.3f}"
                for r in items}
        for condition in dict.fromkeys(r["underspecified"] for r in items):
            for method in ALL_METHODS:
                if (condition, method, ns[0]) in cell:
                    lines.append(f"| {condition} | {method} | " +
                                 " | ".join(cell[condition, method, n] for n in ns) + " |")
        lines.append("")
    return "\n".join(lines)


def reproduce(out: str | Path = "runs/reproduce", quick: bool = False, jobs: int = 1,
              progress: bool = True, executor: str = "local", detector: str = "independent",
              seeds: int | None = None, ray_address: str | None = None, methods: tuple[str, ...] = METHODS,
              answer_error: float = 0.0, precision: str = "float64", samples: int | None = None) -> dict:
    """Run every setting and write all outputs to ``out``; returns what ``report.md`` describes.

    ``seeds`` defaults to the paper's 5 (2 when ``quick``); the summaries' standard
    errors and the figures use however many were run. ``methods`` defaults to the
    five; ``answer_error`` is ASQ-AskFirst's person's error rate on its questions.
    ``precision`` "float32" learns with the float32 engine (:class:`asqrl.irl.WeightedMaxEntIRL32`); the default
    float64 is the paper's reproduction. ``samples`` estimates log Z on at most that many training trajectories
    (a fixed random subset) instead of all of them: faster, and it moves the results (docs/reproduce.md#speed).
    """
    out = Path(out)
    if seeds is not None and seeds < 1:
        raise AsqError(f"seeds must be at least 1, got {seeds}")
    seeds = seeds if seeds is not None else (2 if quick else 5)
    learner(1, 0.1, precision, samples)  # an unknown precision or a bad sample count fails here, before any work
    config = EpisodeConfig(n_init=10, n_extra=5, methods=tuple(methods))
    all_rows: list[dict] = []
    info = {}
    started = time.perf_counter()
    for spec in settings(quick):
        t0 = time.perf_counter()
        env = get_environment(spec.env, **({**spec.options, "progress": progress} if spec.env.startswith("jaco")
                                           else {}))
        folder = out / spec.name
        setting = prepare_setting(env, folder, config.n_init, progress, detector)
        conditions = [c for size in spec.sizes for c in env.conditions(size)]
        rows, levels, _ = sweep_setting(setting, conditions, range(seeds), config, folder, make_executor(executor, jobs, ray_address),
                                        progress, quick_tuning=quick, label=spec.name, answer_error=answer_error,
                                        precision=precision, samples=samples)
        for r in rows:
            r.setdefault("relevance_source", "none")
        all_rows += rows
        layout = [["+".join(c) for c in env.conditions(size)] for size in spec.sizes]
        plot_results(rows, out / f"{spec.figure}.png", title=spec.caption, layout=layout,
                     row_titles=["a", "b"][: len(layout)] if len(layout) > 1 else None)
        info[spec.name] = {"levels": levels, "seconds": time.perf_counter() - t0, "figure": f"{spec.figure}.png",
                           "caption": spec.caption, "relevance": setting.relevance_source or "none",
                           "analysed": setting.references.names, "pool": len(setting.pool),
                           "table": summary_table(rows)}
    write_results(out / "results.csv", all_rows)
    summary = _summary_rows(all_rows)
    write_rows(out / "summary.csv", summary)
    atomic_write(out / "summary.md", lambda f: f.write(_markdown_summary(summary)))
    detection = _detection_rows(all_rows)
    write_rows(out / "detection.csv", detection)
    det_md = ["| setting | underspecified | correct / episodes |", "|---|---|---|"] + [
        f"| {d['setting']} | {d['underspecified']} | {d['correct']} / {d['episodes']} |" for d in detection]
    atomic_write(out / "detection.md", lambda f: f.write("\n".join(det_md) + "\n"))
    total = time.perf_counter() - started
    atomic_write(out / "report.md", lambda f: f.write(_report(info, det_md, total, quick, seeds, detector,
                                                              tuple(methods), answer_error, precision, samples)))
    return {"settings": info, "seconds": total, "detector": detector}


def _report(info: dict, det_md: list[str], total: float, quick: bool, seeds: int,
            detector: str = "independent", methods: tuple[str, ...] = METHODS, answer_error: float = 0.0,
            precision: str = "float64", samples: int | None = None) -> str:
    which = ("the paper's (independent per-feature likelihoods)" if detector == "independent"
             else "the joint one (a Gaussian of the log-variance vector per hypothesis), not the paper's")
    named = "five methods" if methods == METHODS else f"methods {', '.join(methods)}"
    if ASK_FIRST in methods:
        named += f" ({ASK_FIRST}'s simulated person answers wrongly with probability {answer_error:g})"
    lines = ["# ASQ: the paper's simulated experiments", "",
             f"{'Quick (reduced) run' if quick else 'Full-scale run'}: {seeds} seeds, 10 initial and 0-5 extra "
             f"demonstrations, {named}. Detector: {which}. Learning engine: {precision}, log Z on "
             f"{'all of the training split' if samples is None else f'at most {samples} training trajectories'}. "
             f"Total time {total:.0f} s.",
             "",
             "| setting | trajectories | relevance | analysed features | beta_high | beta_low | time (s) |",
             "|---|---|---|---|---|---|---|"]
    for name, s in info.items():
        lines.append(f"| {name} | {s['pool']} | {s['relevance']} | {', '.join(s['analysed'])} | "
                     f"{s['levels'].high:g} | {s['levels'].low:g} | {s['seconds']:.0f} |")
    lines += ["", "β_high and β_low were tuned per setting on the validation split; the test split was used only "
              "for the numbers below.", ""]
    for name, s in info.items():
        ns = sorted(next(iter(s["table"].values())))
        lines += [f"## {name}: {s['caption']}", "", f"![{name}]({s['figure']})", "",
                  "Mean ± standard error over conditions and seeds:", "",
                  "| method | " + " | ".join(f"{n} extra" for n in ns) + " |", "|---|" + "---|" * len(ns)]
        for m in ALL_METHODS:
            if m in s["table"]:
                lines.append(f"| {m} | " + " | ".join(f"{s['table'][m][n][0]:.3f} ± {s['table'][m][n][1]:.3f}"
                                                    for n in ns) + " |")
        lines.append("")
    lines += ["## Detection accuracy (ASQ's MAP set equals the truly underspecified set)", "", *det_md, "",
              "Per-condition tables: `summary.md` and `summary.csv`; every run: `results.csv`.", ""]
    return "\n".join(lines)
