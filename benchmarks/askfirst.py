"""ASQ-AskFirst on jaco8: reward against demonstrations, and against demonstrations + questions.

Runs (resumably, through :func:`asqrl.experiments.experiment.run_experiment`) the
single-feature jaco8 experiment twice, with the relevance filter (``--relevance
auto``: the static labels offline) and without (``--relevance none``: the detector
also names distractors), for ASQ and for ASQ-AskFirst at each answer error rate.
ASQ's rows do not depend on which other methods run, so ASQ runs once per setting.
Each setting keeps one output folder, so its references and its β tuning (ASQ
alone, on the validation split) are computed once and reused by every run in it.

Prints one Markdown table (mean normalised reward ± standard error, mean extra
demonstrations given and questions asked, per n_extra) and draws
reward against demonstrations and against demonstrations + questions::

    python benchmarks/askfirst.py --runs runs/askfirst --seeds 5 --errors 0,0.1,0.2 --figure docs/askfirst_jaco8.png
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from asqrl.experiments.experiment import run_experiment
from asqrl.experiments.figures import mean_and_se
from asqrl.files import atomic_path
from asqrl.methods import ASK_FIRST

SETTINGS = {"filtered": "auto", "unfiltered": "none"}


def run(runs: Path, seeds: int, errors: list[float], jobs: int, pairs: int | None) -> dict[str, list[dict]]:
    """Every curve's rows, by its label."""
    options = {"pairs": pairs} if pairs else {}
    curves: dict[str, list[dict]] = {}
    for name, relevance in SETTINGS.items():
        for i, error in enumerate(errors):
            t0 = time.perf_counter()
            methods = ("ASQ", ASK_FIRST) if i == 0 else (ASK_FIRST,)
            result = run_experiment("jaco8", runs / name, seeds=seeds, progress=False, options=options, jobs=jobs,
                                    methods=methods, answer_error=error, relevance=relevance)
            print(f"{name}, error {error:g}: {time.perf_counter() - t0:.0f} s, beta_high {result.levels.high:g}, "
                  f"beta_low {result.levels.low:g}", flush=True)
            for method in methods:
                label = f"ASQ, {name}" if method == "ASQ" else f"{ASK_FIRST}, {name}, error {error:g}"
                curves[label] = [r for r in result.rows if r["method"] == method]
    return curves


def summarise(rows: list[dict]) -> list[dict]:
    """Per n_extra: mean and standard error of the reward, mean demonstrations and questions, episodes."""
    by_n: dict[int, list[dict]] = defaultdict(list)
    last: dict[tuple[str, str], dict] = {}  # each episode's row at its largest n_extra
    for r in rows:
        by_n[int(r["n_extra"])].append(r)
        key = (r["underspecified"], r["seed"])
        if key not in last or int(r["n_extra"]) > int(last[key]["n_extra"]):
            last[key] = r
    stopped = float(np.mean([int(r["demonstrations"]) == 0 < int(r["n_extra"]) for r in last.values()]))
    out = []
    for n, items in sorted(by_n.items()):
        mean, se = mean_and_se([float(r["normalized_reward"]) for r in items])
        out.append({"n": n, "mean": mean, "se": se, "episodes": len(items),
                    "demonstrations": float(np.mean([int(r["demonstrations"]) for r in items])),
                    "questions": float(np.mean([int(r["questions"]) for r in items])),
                    "stopped": stopped})
    return out


def table(curves: dict[str, list[dict]]) -> str:
    lines = ["| curve | n_extra | reward | extra demonstrations | questions | episodes that asked for no demonstration |",
             "|---|---|---|---|---|---|"]
    for label, rows in curves.items():
        for s in summarise(rows):
            lines.append(f"| {label} | {s['n']} | {s['mean']:.3f} ± {s['se']:.3f} | {s['demonstrations']:.2f} | "
                         f"{s['questions']:.2f} | {s['stopped']:.0%} |")
    return "\n".join(lines)


def figure(curves: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12.0, 4.0), sharey=True)
    errors = sorted({float(k.split()[-1]) for k in curves if k.startswith(ASK_FIRST)})
    depth = np.linspace(0.95, 0.45, max(len(errors), 2))  # ASQ-AskFirst: darker for fewer wrong answers
    shades = {"unfiltered": plt.cm.Purples(depth), "filtered": plt.cm.Greens(depth)}
    for label, rows in curves.items():
        stats = summarise(rows)
        setting = label.split(", ")[1]
        if label.startswith("ASQ,"):
            color, style = {"filtered": "#d62728", "unfiltered": "#ff7f0e"}[setting], "-"
        else:
            color = shades[setting][errors.index(float(label.split()[-1]))]
            style = "-" if setting == "unfiltered" else "--"
        y = np.array([s["mean"] for s in stats])
        se = np.array([s["se"] for s in stats])
        for ax, x in zip(axes, ([s["demonstrations"] for s in stats],
                                [s["demonstrations"] + s["questions"] for s in stats])):
            ax.plot(x, y, style, color=color, marker="o", ms=3, lw=1.6, label=label)
            ax.fill_between(x, y - se, y + se, color=color, alpha=0.15, lw=0)
    axes[0].set_xlabel("extra demonstrations given (mean)")
    axes[1].set_xlabel("extra demonstrations + yes/no questions (mean)")
    axes[0].set_ylabel("normalised reward (test)")
    for ax in axes:
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="center right")
    fig.suptitle("jaco8, one feature underspecified: ASQ with and without the relevance filter, and ASQ-AskFirst",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0, 0.81, 1))
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="runs/askfirst", help="output folders go here (reused on a rerun)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--errors", default="0,0.1,0.2", help="answer error rates, comma-separated")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--pairs", type=int, help="a smaller Jaco pool (default: the full 5000 pairs)")
    parser.add_argument("--figure", help="also draw the curves into this PNG")
    args = parser.parse_args()
    errors = [float(e) for e in args.errors.split(",")]
    curves = run(Path(args.runs), args.seeds, errors, args.jobs, args.pairs)
    print(table(curves))
    if args.figure:
        figure(curves, Path(args.figure))


if __name__ == "__main__":
    main()
