"""Figures in the paper's style: a panel per condition, a line and standard-error band per method."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..files import atomic_path  # noqa: E402
from ..methods import METHODS  # noqa: E402

MIN_Y_SPAN = 0.25

COLORS = {
    "ASQ": "#d62728",
    "ASQ-Unweighted": "#ff9896",
    "Random-Demo": "#1f77b4",
    "Random-Feat": "#2ca02c",
    "Oracle": "#7f7f7f",
    "ASQ-AskFirst": "#9467bd",
}


def mean_and_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error (0 for a single value)."""
    v = np.asarray(values, dtype=float)
    se = v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
    return float(v.mean()), float(se)


def plot_results(rows: Sequence[dict], path: str | Path, title: str = "",
                 layout: Sequence[Sequence[str]] | None = None, row_titles: Sequence[str] | None = None) -> None:
    """Draw normalised reward against the number of extra demonstrations and save it (PNG).

    One panel per condition (``underspecified``); ``layout`` arranges conditions
    in rows, like the paper's (a) single-feature and (b) pair panels.
    """
    grouped: dict[str, dict[str, dict[int, list[float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in rows:
        grouped[r["underspecified"]][r["method"]][int(r["n_extra"])].append(float(r["normalized_reward"]))
    layout = [list(line) for line in layout] if layout else [list(grouped)]
    n_cols = max(len(line) for line in layout)
    fig, axes = plt.subplots(len(layout), n_cols, figsize=(3.3 * n_cols + 0.6, 3.2 * len(layout) + 0.3),
                             sharey=True, squeeze=False)
    values = [float(r["normalized_reward"]) for r in rows]
    top = min(1.0, max(values) + 0.02)
    bottom = max(0.0, min(min(values) - 0.02, top - MIN_Y_SPAN))  # a floor on the span: 0.005 is no gulf
    for line_no, line in enumerate(layout):
        for col in range(n_cols):
            ax = axes[line_no, col]
            if col >= len(line):
                ax.axis("off")
                continue
            condition = line[col]
            for method in [m for m in METHODS if m in grouped[condition]] + \
                    [m for m in grouped[condition] if m not in METHODS]:
                by_n = grouped[condition][method]
                xs = sorted(by_n)
                stats = np.array([mean_and_se(by_n[x]) for x in xs])
                color = COLORS.get(method)
                style = "--" if method == "Oracle" else "-"
                ax.plot(xs, stats[:, 0], style, color=color, label=method, lw=2 if method == "ASQ" else 1.5,
                        marker="o", ms=3)
                ax.fill_between(xs, stats[:, 0] - stats[:, 1], stats[:, 0] + stats[:, 1], color=color,
                                alpha=0.18, lw=0)
            ax.set_title(f"{condition.replace('+', ' + ')} underspecified", fontsize=10)
            ax.set_xlabel("extra demonstrations")
            ax.set_ylim(bottom, top)
            ax.grid(alpha=0.3)
            ax.set_xticks(sorted({x for m in grouped[condition].values() for x in m}))
        label = "normalised reward"
        if row_titles:
            label = f"({row_titles[line_no]})\n{label}"
        axes[line_no, 0].set_ylabel(label)
    axes[0, len(layout[0]) - 1].legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)
