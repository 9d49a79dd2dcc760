"""The tidy results table: one row per IRL run of an episode, and ``results.csv``.

Columns (:data:`COLUMNS`): ``env``, ``setting``, ``underspecified`` (the condition),
``method``, ``n_extra``, ``seed``, ``normalized_reward``, ``asked`` (the features the
method treats as underspecified at that point: the detector's answer for ASQ, the
truth for Oracle, the draws so far for the random baselines) and ``detected`` (the
detector's MAP set, for the methods that act on it; empty for the others), plus
``relevance_source`` when relevance filtering was used. Feature sets are names
joined with ``+``; the empty set is ``none``.

When ASQ-AskFirst is among the methods (it is opt-in), every row also has
:data:`ASK_FIRST_COLUMNS`: ``questions`` (yes/no questions asked before any
demonstration: one per detected feature for ASQ-AskFirst, 0 for the others),
``demonstrations`` (extra demonstrations actually given: ``n_extra``, or fewer
where ASQ-AskFirst asked for fewer) and ``irrelevant`` (the features answered
"no", whose weight was fixed at 0; empty for the other methods). The default
table has none of them, so it stays what it was.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass

from ..episode import EpisodeResult
from ..features import join_names
from ..files import atomic_write
from ..methods import ASK_FIRST

COLUMNS = ("env", "setting", "underspecified", "method", "n_extra", "seed", "normalized_reward", "asked",
           "detected")
ASK_FIRST_COLUMNS = ("questions", "demonstrations", "irrelevant")
EMPTY_SET = "none"


def format_set(names: Sequence[str] | None) -> str:
    """A feature set as a cell: ``"goal+obstacle"``, ``"none"`` for the empty set, ``""`` for not applicable."""
    if names is None:
        return ""
    return join_names(names) or EMPTY_SET


@dataclass(frozen=True)
class RowLabels:
    """What the rows of a sweep say about where they come from."""

    env: str
    setting: str
    relevance_source: str | None = None


def result_rows(result: EpisodeResult, labels: RowLabels) -> list[dict]:
    """The rows of one learned episode, in run order."""
    episode = result.episode
    asks = ASK_FIRST in episode.plans

    def counts(run) -> dict:
        plan = episode.plans[run.method]
        return {"questions": len(plan.questions), "demonstrations": plan.used(run.n_extra),
                "irrelevant": format_set(plan.irrelevant) if run.method == ASK_FIRST else ""}

    return [{
        "env": labels.env,
        "setting": labels.setting,
        "underspecified": join_names(episode.condition),
        "method": run.method,
        "n_extra": run.n_extra,
        "seed": episode.seed,
        "normalized_reward": float(reward),
        "asked": format_set(run.asked),
        "detected": format_set(result.detected(run.method)),
        **({"relevance_source": labels.relevance_source} if labels.relevance_source else {}),
        **(counts(run) if asks else {}),
    } for run, reward in zip(episode.runs, result.reward)]


def write_results(path: str | os.PathLike[str], rows: Sequence[dict]) -> None:
    """Write result rows as the tidy ``results.csv`` (atomically); ``relevance_source`` and the ASQ-AskFirst
    columns are added when present."""
    extra = [c for c in ("relevance_source", *ASK_FIRST_COLUMNS) if any(c in r for r in rows)]

    def write(handle) -> None:
        writer = csv.DictWriter(handle, fieldnames=[*COLUMNS, *extra], extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for r in rows:
            writer.writerow({**r, "normalized_reward": f"{r['normalized_reward']:.10g}"})

    atomic_write(path, write)
