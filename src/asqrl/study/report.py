"""The study analysis's figures (laid out like the paper's) and ``report.md``, from :func:`analyze`'s results."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .tables import f_text, mean_over_tasks, p_text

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
    from matplotlib.collections import LineCollection

    levels = list(data.protocol.condition_names)
    written = []
    # 1. change in normalised reward by condition; the ablations hashed
    fig, ax = plt.subplots(figsize=(max(6.4, 1.6 * len(levels)), 3.8))
    width = 0.38
    for i, condition in enumerate(levels):
        named = condition in data.naming
        used, ablation = ("weighted", "unweighted") if named else ("unweighted", "weighted")
        for j, (variant, hatch) in enumerate(((used, None), (ablation, "///"))):
            means = mean_over_tasks([r for r in improvement if r["condition"] == condition], variant)[variant]
            ax.bar(i + (j - 0.5) * width, np.mean(means), width, yerr=_se(means), capsize=3,
                   color=COLOURS[0] if j == 0 else "white", edgecolor=COLOURS[0], hatch=hatch)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(range(len(levels)), levels)
    ax.set_ylabel("change in normalised reward")
    ax.set_title(f"Reward improvement by condition (median of {result['repeats']} repeats)")
    from matplotlib.patches import Patch

    ax.legend([Patch(facecolor=COLOURS[0], edgecolor=COLOURS[0]),
               Patch(facecolor="white", edgecolor=COLOURS[0], hatch="///")],
              ["as the paper weights", "ablation: the other weighting"],
              frameon=False, fontsize=8, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    fig.tight_layout()
    fig.savefig(out / "reward_improvement.png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    written.append("reward_improvement.png")
    # 2. emphasis as stacked bars
    fig, ax = plt.subplots(figsize=(max(6.0, 1.5 * len(levels)), 3.6))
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
    fig, axes = plt.subplots(1, len(names), figsize=(max(3.0, 0.75 * len(levels)) * len(names), 3.4), squeeze=False)
    rows = [{**d, "participant": int(d["participant"]), "position": int(d["position"])}
            for d in data.demonstrations if d["task"] in result["tasks"]]
    for ax, feature in zip(axes[0], names):
        table = mean_over_tasks(rows, feature)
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
    # 4. every demonstration's end-effector path, a panel per participant × condition × task (top view). One
    # axes holds every panel (each a cell of the grid, the panels sharing their scale): a grid of a hundred
    # matplotlib axes took seconds to draw.
    arm = env.arm
    participants = sorted({int(d["participant"]) for d in data.demonstrations})
    tasks = [t.name for t in data.protocol.tasks]
    columns = [(c, t) for c in levels for t in tasks]
    paths, cells = [], []
    for d in data.demonstrations:
        with open(data.folder / d["trajectory"], newline="", encoding="utf-8") as handle:
            q = np.array([row[1:] for row in list(csv.reader(handle))[1:]], dtype=float)
        paths.append(arm.tool_frames(q)[2][:, [1, 0]])  # (y, x): the table seen from above
        cells.append((participants.index(int(d["participant"])), columns.index((d["condition"], d["task"]))))
    objects = np.array([np.asarray(obj.position, dtype=float)[[1, 0]]
                        for obj in arm.scene.objects.values()]).reshape(-1, 2)
    seen = np.vstack([*paths, objects]) if paths else objects
    low, high = seen.min(axis=0), seen.max(axis=0)
    span = np.where(high > low, high - low, 1.0)

    def place(points, row, column):  # into the cell's square, 8% margins, the first row at the top
        unit = 0.08 + 0.84 * (points - low) / span
        return np.column_stack([column + unit[:, 0], -row - 1 + unit[:, 1]])

    rows_, cols_ = len(participants), len(columns)
    fig, ax = plt.subplots(figsize=(1.6 * cols_ + 0.6, 1.6 * rows_ + 0.6))
    drawn: dict = {}
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    segments, segment_colours = [], []
    for path, (row, column) in zip(paths, cells):
        k = drawn.get((row, column), 0)
        drawn[(row, column)] = k + 1
        segments.append(place(path, row, column))
        segment_colours.append(colours[k % len(colours)])  # each panel's demonstrations in the colour cycle
    ax.add_collection(LineCollection(segments, colors=segment_colours, linewidths=0.8))
    if len(objects):
        marks = np.vstack([place(objects, r, c) for r in range(rows_) for c in range(cols_)])
        ax.plot(marks[:, 0], marks[:, 1], "s", color="grey", ms=3, ls="none")
    ax.hlines(-np.arange(rows_ + 1), 0, cols_, color="black", lw=0.6)
    ax.vlines(np.arange(cols_ + 1), -rows_, 0, color="black", lw=0.6)
    for j, (c, t) in enumerate(columns):
        ax.text(j + 0.5, 0.05, f"{c}\n{t}", ha="center", va="bottom", fontsize=7)
    for i, p in enumerate(participants):
        ax.text(-0.05, -i - 0.5, f"P{p}", ha="right", va="center", fontsize=7, rotation=90)
    ax.set_xlim(-0.3, cols_ + 0.02)
    ax.set_ylim(-rows_ - 0.02, 0.45)
    ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(out / "paths.png", dpi=110)
    plt.close(fig)
    written.append("paths.png")
    return written


#: the paper's study results (section "Results", H1–H3), set beside a study's own in report.md
PAPER_CONDITIONS = ("Unguided", "Rollout", "Explanation")
PAPER = {
    "reward": "F(2, 22) = 14.94, p < .001",
    "reward_means": {"Unguided": "M = -0.018, SE = 0.005", "Rollout": "M = -0.016, SE = 0.005",
                     "Explanation": "M = 0.021, SE = 0.005"},
    "reward_contrasts": {"Unguided - Explanation": "t = -6.31, p < .001", "Rollout - Explanation": "t = -6.06, "
                         "p < .001", "Unguided - Rollout": "p = .966"},
    "paired": "t(23) = 4.56, p < .001, mean difference = 0.038",
    "paired_means": "weighted M = 0.021, SE = 0.007; unweighted M = -0.017, SE = 0.003",
    "all_weighted": "no condition difference significant (all p ≥ .183)",
    "tlx": "F(2, 22) = 0.76, p = .480",
    "tlx_means": "Unguided M = 28.1, Rollout M = 28.3, Explanation M = 25.6 (SE = 3.7)",
    "tlx_contrasts": "all p ≥ .530",
    "tlx_subscales": "no effect on any subscale (all p > .19)",
    "duration": "F(2, 22) = 1.25, p = .307",
    "duration_means": "Unguided 17.3 s, Rollout 14.6 s, Explanation 16.6 s",
    "preference": "Unguided 2, Rollout 5, Explanation 5; χ² = 1.50, p = .616",
}


def _all_p(fits: list[dict]) -> str:
    """The smallest p of the F tests and Tukey contrasts of some fits, as "all p ≥ .xxx"."""

    ps = [f["anova"]["p"] for f in fits if "anova" in f] + [c["p"] for f in fits for c in f.get("contrasts", [])]
    if not ps:
        return "not fitted"
    return "all " + p_text(min(ps)).replace("p = ", "p ≥ ").replace("p < ", "some p < ")


def beside_paper(result: dict) -> list[dict]:
    """The paper's study numbers beside this study's, from the same analysis: one row per claim, ``paper`` and
    ``ours`` as a paper writes them ("–" where this study has no such number)."""

    def fitted(fit: dict) -> bool:
        return "anova" in fit

    def f_of(fit: dict) -> str:
        """The F test as a paper writes it, and, at a singular fit, why its df is the residual df."""
        if not fitted(fit):
            return "not fitted: " + fit["error"]
        singular = fit["variance"]["group"] <= 1e-12 * max(fit["variance"]["residual"], 1e-300)
        return f_text(fit["anova"]) + (" (a singular fit: participant variance 0, so df = n − p)" if singular else "")

    rule, weighted = result["reward"]["rule"], result["reward"]["all_weighted"]
    conditions = tuple(result.get("conditions", PAPER_CONDITIONS))
    # another set of conditions: the F tests have another numerator df, the Tukey p adjust over other pairs
    k = len(conditions)
    other = "" if conditions == PAPER_CONDITIONS else f" (this study: {k} conditions)"
    rows = [{"claim": "Conditions", "paper": ", ".join(PAPER_CONDITIONS), "ours": ", ".join(conditions)}] \
        if other else []
    rows.append({"claim": f"H1: condition on reward improvement (the paper's rule){other}", "paper": PAPER["reward"],
                 "ours": f_of(rule)})
    means = {e["level"]: e for e in rule.get("emmeans", [])}
    for c in PAPER_CONDITIONS:
        e = means.get(c)
        rows.append({"claim": f"H1: {c}, estimated marginal mean", "paper": PAPER["reward_means"][c],
                     "ours": f"M = {e['emmean']:.3f}, SE = {e['se']:.3f}" if e else "–"})
    contrasts = {c["contrast"]: c for c in rule.get("contrasts", [])}
    for name, text in PAPER["reward_contrasts"].items():
        c = contrasts.get(name)
        rows.append({"claim": f"H1: {name} (Tukey{f' over {k} conditions' if other else ''})", "paper": text,
                     "ours": f"t({c['df']:.1f}) = {c['t']:.2f}, {p_text(c['p'])}" if c else "–"})
    paired = result["weighted_vs_unweighted"].get("Explanation", {})
    for name, label in (("pairs", "the paper's test, over participant × task pairs"),
                        ("participants", "tasks averaged per participant, df = N − 1")):
        t = paired.get(name)
        rows.append({"claim": f"Explanation, weighted against unweighted ({label})",
                     "paper": PAPER["paired"] if name == "pairs" else "not reported",
                     "ours": f"t({t['df']}) = {t['t']:.2f}, {p_text(t['p'])}, mean difference = "
                             f"{t['mean_difference']:.3f}" if t else "–"})
    t = paired.get("pairs")
    rows.append({"claim": "Explanation, weighted and unweighted means (participant × task)",
                 "paper": PAPER["paired_means"],
                 "ours": f"weighted M = {t['mean_weighted']:.3f}, SE = {t['se_weighted']:.3f}; unweighted M = "
                         f"{t['mean_unweighted']:.3f}, SE = {t['se_unweighted']:.3f}" if t else "–"})
    rows.append({"claim": "Every condition weighted: smallest p of the F test and the Tukey contrasts",
                 "paper": PAPER["all_weighted"],
                 "ours": _all_p([weighted]) if fitted(weighted) else "not fitted"})
    tlx = result["workload"]["raw_tlx"]
    rows.append({"claim": f"H2: condition on raw TLX{other}", "paper": PAPER["tlx"],
                 "ours": f_of(tlx)})
    rows.append({"claim": "H2: raw TLX, estimated marginal means", "paper": PAPER["tlx_means"],
                 "ours": ", ".join(f"{e['level']} M = {e['emmean']:.1f}" for e in tlx.get("emmeans", [])) +
                 (f" (SE = {tlx['emmeans'][0]['se']:.1f})" if tlx.get("emmeans") else "–")})
    rows.append({"claim": "H2: raw TLX, pairwise (Tukey)", "paper": PAPER["tlx_contrasts"],
                 "ours": _all_p([{"contrasts": tlx.get("contrasts", [])}])})
    subscales = [f for k, f in result["workload"].items() if k != "raw_tlx" and fitted(f)]
    rows.append({"claim": "H2: TLX subscales", "paper": PAPER["tlx_subscales"],
                 "ours": _all_p([{"anova": f["anova"]} for f in subscales])})
    duration = result["duration"]
    rows.append({"claim": f"Duration of demonstrations{other}", "paper": PAPER["duration"],
                 "ours": f_of(duration)})
    rows.append({"claim": "Duration, means", "paper": PAPER["duration_means"],
                 "ours": ", ".join(f"{c} {m:.1f} s" for c, m in result.get("duration_means", {}).items()) or "–"})
    pref = result["preference"]
    test = pref["test"]
    rows.append({"claim": "H3: preference (exact p over outcomes ordered by χ², as the paper's .616 is)",
                 "paper": PAPER["preference"],
                 "ours": ", ".join(f"{c} {n}" for c, n in pref["counts"].items()) +
                 (f"; χ² = {test['chi2']:.2f}, {p_text(test['p_chi2'])} (ordered by probability: "
                  f"{p_text(test['p'])})" if test else "; none given")})
    return rows


def _model_lines(fit: dict) -> list[str]:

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
    """``report.md``: every test as a paper writes it, the paper's numbers beside ours, the figures and the
    model formulas."""

    names = {"rule": "as the paper weights (ASQ's rule where the feature was named, unweighted elsewhere)",
             "all_weighted": "ablation: every condition weighted", "all_unweighted": "ablation: no condition weighted"}
    means = {"numeric": "estimated marginal means at position's mean",
             "factor": "estimated marginal means averaged over position's levels",
             "none": "estimated marginal means (no position term)"}[result["position"]]
    tasks = ", ".join(result["tasks"])
    practice = ("the practice task included (--include-practice)" if result["practice_included"]
                else "the practice task excluded")
    baseline = {"served": "the reward the robot held in the study (learned by the server from the initial "
                          "demonstrations it drew, the one Rollout showed; `served.json`)",
                "resampled": "a reward learned afresh in every repeat from freshly drawn initial demonstrations"
                }[result["baseline"]]
    samples = (f"the whole training split ({result['sample_set']} trajectories) as the sample set"
               if result["sample_set_whole_split"] else
               f"a fresh sample set of {result['sample_set']} training trajectories")
    repeats = (f"each with {samples}" + (", so with the served baseline the repeats do not differ"
                                         if result["sample_set_whole_split"] else "")
               if result["baseline"] == "served" else f"each with fresh initial demonstrations and {samples}")
    out = [f"# {data.protocol.title}: analysis", "",
           f"Environment {result['environment']}, its pool of {result['pool']['trajectories']} trajectories "
           f"({result['pool']['pairs']} start-goal pairs, fingerprint {result['pool']['fingerprint'][:12]}); the "
           f"study file's seed {result['study_seed']}; baseline `{result['baseline']}`; {result['repeats']} "
           f"learning repeat{'s' if result['repeats'] != 1 else ''} (seed {result['seed']}), sample sets of "
           f"{result['sample_set']}; engine {result['engine']}.", "",
           f"{result['participants']} participants; conditions {', '.join(result['conditions'])}. Every model is "
           f"`{result['model']}`, with the F-test for condition "
           "(type III, Satterthwaite's denominator degrees of freedom by lmerTest's rules), "
           f"{means}, and Tukey-adjusted pairwise contrasts at each contrast's Satterthwaite df. Every outcome "
           f"is analysed over the same tasks: {tasks} ({practice}).", "",
           "## The paper beside this study", "",
           "Each of the paper's study results (section Results, H1–H3) beside the same number from these data.", "",
           "| result | paper | this study |", "|---|---|---|"]
    out += [f"| {r['claim']} | {r['paper']} | {r['ours']} |" for r in result["paper"]]
    out += ["", "## Reward improvement", "",
            f"Per participant × condition × task: weighted MaxEnt IRL on the task's initial demonstrations plus the "
            f"participant's, the normalised true reward of the top 20 test trajectories, minus the same for the "
            f"baseline: {baseline}. The median over {result['repeats']} repeats ({repeats}), averaged over the "
            "tasks.", "", "![reward improvement](reward_improvement.png)", ""]
    if "ask_first" in result:
        asked = result["ask_first"]
        out += [f"Ask-first: {asked['no']} of the {asked['answers']} questions on the analysed tasks were answered "
                f"\"no\" ({asked['no_all_tasks']} of {asked['answers_all_tasks']} on all tasks); each such cell has "
                "no demonstrations, its reward is the baseline's initial demonstrations learned with that feature's "
                "weight fixed at 0 (`answers.csv`).", ""]
    for variant, fit in result["reward"].items():
        out += [f"**{names[variant]}.** " + " ".join(_model_lines(fit)), ""]
    for condition, tests in result["weighted_vs_unweighted"].items():
        for name, label in (("pairs", "paired over participant × task, as the paper tests it; a participant's "
                                      "tasks are not independent, so this df overstates the evidence"),
                            ("participants", "each participant's tasks averaged, paired over participants")):
            t = tests.get(name)
            if t:
                out += [f"Within {condition}, weighted rewards (M = {t['mean_weighted']:.3f}) against unweighted "
                        f"(M = {t['mean_unweighted']:.3f}): t({t['df']}) = {t['t']:.2f}, {p_text(t['p'])}, mean "
                        f"difference = {t['mean_difference']:.3f} ({label}).", ""]
    out += ["## Workload (NASA-TLX)", ""]
    for scale, fit in result["workload"].items():
        out += [f"**{'raw TLX' if scale == 'raw_tlx' else scale}.** " + " ".join(_model_lines(fit)), ""]
    out += ["## Duration of demonstrations", "", " ".join(_model_lines(result["duration"])), ""]
    pref, test = result["preference"], result["preference"]["test"]
    if test:
        out += ["## Preference", "", ", ".join(f"{c}: {n}" for c, n in pref["counts"].items()) +
                f". χ²({test['df']}, N = {test['n']}) = {test['chi2']:.2f} against a uniform choice; exact "
                f"multinomial test {p_text(test['p'])} (outcomes ordered by probability), {p_text(test['p_chi2'])} "
                f"(ordered by χ², as the paper's p = .616 for 5, 5, 2 is).", ""]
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
