"""The study analysis's figures (laid out like the paper's) and ``report.md``, from :func:`analyze`'s results."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

CATEGORIES = ("underspecified", "both", "other", "none")
COLOURS = ("#2f6fd6", "#7aa6e8", "#e39b3b", "#c9ced6")


def _se(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0


def figures(data, improvement: list[dict], result: dict, env, out: Path) -> list[str]:
    """Write the four figures; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .analysis import _mean_over_tasks

    levels = list(data.protocol.condition_names)
    written = []
    # 1. change in normalised reward by condition; the ablations hashed
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    width = 0.38
    for i, condition in enumerate(levels):
        named = condition in data.naming
        used, ablation = ("weighted", "unweighted") if named else ("unweighted", "weighted")
        for j, (variant, hatch) in enumerate(((used, None), (ablation, "///"))):
            means = _mean_over_tasks([r for r in improvement if r["condition"] == condition], variant)[variant]
            ax.bar(i + (j - 0.5) * width, np.mean(means), width, yerr=_se(means), capsize=3,
                   color=COLOURS[0] if j == 0 else "white", edgecolor=COLOURS[0], hatch=hatch,
                   label=None if i else ("as the paper weights" if j == 0 else "ablation (hashed)"))
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(range(len(levels)), levels)
    ax.set_ylabel("change in normalised reward")
    ax.set_title(f"Reward improvement by condition (median of {result['repeats']} repeats)")
    ax.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "reward_improvement.png", dpi=130)
    plt.close(fig)
    written.append("reward_improvement.png")
    # 2. emphasis as stacked bars
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    bottom = np.zeros(len(levels))
    for category, colour in zip(CATEGORIES, COLOURS):
        counts = np.array([result["emphasis"][c][category] for c in levels])
        ax.bar(levels, counts, bottom=bottom, color=colour, label=category)
        bottom += counts
    ax.set_ylabel("tasks")
    ax.set_title("Which features participants said they emphasised")
    ax.legend(frameon=False, fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    fig.savefig(out / "emphasis.png", dpi=130)
    plt.close(fig)
    written.append("emphasis.png")
    # 3. per-feature box plots, each participant's conditions joined by a line
    names = list(env.names)
    fig, axes = plt.subplots(1, len(names), figsize=(3.0 * len(names), 3.4), squeeze=False)
    rows = [{**d, "participant": int(d["participant"]), "position": int(d["position"])}
            for d in data.demonstrations]
    for ax, feature in zip(axes[0], names):
        table = _mean_over_tasks(rows, feature)
        by = {c: [v for v, cc in zip(table[feature], table["condition"]) if cc == c] for c in levels}
        ax.boxplot([by[c] for c in levels], widths=0.5, showfliers=False)
        people = sorted(set(table["participant"]))
        for person in people:
            ys = [next((v for v, pp, cc in zip(table[feature], table["participant"], table["condition"])
                        if pp == person and cc == c), np.nan) for c in levels]
            ax.plot(range(1, len(levels) + 1), ys, color="grey", alpha=0.35, lw=0.8, marker="o", ms=2)
        ax.set_xticks(range(1, len(levels) + 1), levels, rotation=20)
        ax.set_title(feature)
    axes[0][0].set_ylabel("feature sum, participant mean")
    fig.tight_layout()
    fig.savefig(out / "features.png", dpi=130)
    plt.close(fig)
    written.append("features.png")
    # 4. every demonstration's end-effector path, a panel per participant × condition × task (top view)
    arm = env.arm
    participants = sorted({int(d["participant"]) for d in data.demonstrations})
    tasks = [t.name for t in data.protocol.tasks]
    columns = [(c, t) for c in levels for t in tasks]
    fig, axes = plt.subplots(len(participants), len(columns), figsize=(1.6 * len(columns), 1.6 * len(participants)),
                             squeeze=False, sharex=True, sharey=True)
    index = {p: i for i, p in enumerate(participants)}
    for d in data.demonstrations:
        ax = axes[index[int(d["participant"])]][columns.index((d["condition"], d["task"]))]
        with open(data.folder / d["trajectory"], newline="") as handle:
            q = np.array([row[1:] for row in list(csv.reader(handle))[1:]], dtype=float)
        tool = arm.tool_frames(q)[2]
        ax.plot(tool[:, 1], tool[:, 0], lw=0.8)
    for ax in axes.ravel():
        for name, obj in arm.scene.objects.items():
            ax.plot(obj.position[1], obj.position[0], "s", color="grey", ms=3)
        ax.set_xticks([])
        ax.set_yticks([])
    for j, (c, t) in enumerate(columns):
        axes[0][j].set_title(f"{c}\n{t}", fontsize=7)
    for i, p in enumerate(participants):
        axes[i][0].set_ylabel(f"P{p}", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "paths.png", dpi=110)
    plt.close(fig)
    written.append("paths.png")
    return written


def _model_lines(fit: dict) -> list[str]:
    from .analysis import f_text, p_text

    if "error" in fit:
        return [f"Not fitted: {fit['error']}."]
    lines = [f"{f_text(fit['anova'])}."]
    if fit["variance"]["group"] <= 1e-12 * max(fit["variance"]["residual"], 1e-300):
        lines.append("(The participant variance is estimated at 0: a singular fit, as lme4 would say.)")
    lines.append("Estimated marginal means: " + "; ".join(
        f"{e['level']} M = {e['emmean']:.3f}, SE = {e['se']:.3f}" for e in fit["emmeans"]) + ".")
    lines.append("Tukey-adjusted contrasts: " + "; ".join(
        f"{c['contrast']}: t({c['df']:.1f}) = {c['t']:.2f}, {p_text(c['p'])}" for c in fit["contrasts"]) + ".")
    return lines


def report(data, result: dict) -> str:
    """``report.md``: every test as a paper writes it, the figures and the model formulas."""
    from .analysis import p_text

    names = {"rule": "as the paper weights (ASQ's rule where the feature was named, unweighted elsewhere)",
             "all_weighted": "ablation: every condition weighted", "all_unweighted": "ablation: no condition weighted"}
    out = [f"# {data.protocol.title}: analysis", "",
           f"{result['participants']} participants; conditions {', '.join(result['conditions'])}. Every model is "
           "`outcome ~ condition + position + (1 | participant)`, fitted by REML, with the F-test for condition "
           "(type III, Satterthwaite's denominator degrees of freedom), estimated marginal means over position at "
           "its mean, and Tukey-adjusted pairwise contrasts at each contrast's Satterthwaite df "
           f"(engine: {result['engine']}).", "",
           "## Reward improvement", "",
           f"Per participant × condition × task: weighted MaxEnt IRL on the task's initial demonstrations plus the "
           f"participant's, the normalised true reward of the top 20 test trajectories, minus the same for the "
           f"reward learned from the initial demonstrations alone, unweighted (the robot's current reward); "
           f"the median over {result['repeats']} repeats (each with fresh initial "
           f"demonstrations and a fresh sample set of {result['sample_set']} training trajectories), averaged over "
           "the experimental tasks.", "", "![reward improvement](reward_improvement.png)", ""]
    for variant, fit in result["reward"].items():
        out += [f"**{names[variant]}.** " + " ".join(_model_lines(fit)), ""]
    for condition, t in result["weighted_vs_unweighted"].items():
        out += [f"Within {condition}, weighted rewards (M = {t['mean_weighted']:.3f}) against unweighted "
                f"(M = {t['mean_unweighted']:.3f}): t({t['df']}) = {t['t']:.2f}, {p_text(t['p'])}, mean difference "
                f"= {t['mean_difference']:.3f} (paired, over participant × task).", ""]
    out += ["## Workload (NASA-TLX)", ""]
    for scale, fit in result["workload"].items():
        out += [f"**{'raw TLX' if scale == 'raw_tlx' else scale}.** " + " ".join(_model_lines(fit)), ""]
    out += ["## Duration of demonstrations", "", " ".join(_model_lines(result["duration"])), ""]
    pref, test = result["preference"], result["preference"]["test"]
    if test:
        out += ["## Preference", "", ", ".join(f"{c}: {n}" for c, n in pref["counts"].items()) +
                f". χ²({test['df']}, N = {test['n']}) = {test['chi2']:.2f} against a uniform choice; exact "
                f"multinomial test {p_text(test['p'])}.", ""]
    out += ["## Emphasis", "", "![emphasis](emphasis.png)", "", "| condition | " + " | ".join(CATEGORIES) + " |",
            "|---|" + "---|" * len(CATEGORIES)]
    for c, counts in result["emphasis"].items():
        out.append(f"| {c} | " + " | ".join(str(counts[k]) for k in CATEGORIES) + " |")
    out += ["", "## Demonstrations", "", "![features](features.png)", "",
            "Median ratio of a participant's standard deviations of each feature between conditions "
            "(over participant × task):", "", "| ratio | value |", "|---|---|"]
    for key, value in result["demonstrations"]["sd_ratios"].items():
        out.append(f"| {key} | {'–' if value is None else f'{value:.2f}'} |")
    out += ["", "Every demonstration's end-effector path, seen from above (rows: participants; columns: condition "
            "and task):", "", "![paths](paths.png)", ""]
    return "\n".join(out)
