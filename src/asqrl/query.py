"""Asking: turn the detected features into the robot's question.

The words follow the paper's template, "I am uncertain how to handle
{descriptions}. Show me how best to {task}, focusing on {descriptions}." An empty
set gives no question: the demonstrations look complete.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from .features import Feature

COMPLETE_MESSAGE = "Your demonstrations look complete: I am not uncertain about any feature."


def describe(descriptions: Sequence[str]) -> str:
    """Join descriptions as in a sentence: "a", "a and b", "a, b and c"."""
    items = list(descriptions)
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


@dataclass(frozen=True)
class Query:
    """A request for targeted demonstrations: which features, and the sentence that asks."""

    features: tuple[str, ...]
    text: str


def make_query(underspecified: Sequence[str], features: Sequence[Feature], task: str) -> Query | None:
    """Build the question for the features in ``underspecified``; ``None`` if it is empty.

    >>> from asqrl.features import Feature
    >>> make_query(["laptop"], [Feature("laptop", "distance to the laptop")], "carry the cup").text
    'I am uncertain how to handle distance to the laptop. Show me how best to carry the cup, focusing on distance to the laptop.'
    """
    chosen = [f for f in features if f.name in set(underspecified)]
    if not chosen:
        return None
    words = describe([f.description for f in chosen])
    text = f"I am uncertain how to handle {words}. Show me how best to {task}, focusing on {words}."
    return Query(tuple(f.name for f in chosen), text)


def explanation(query: Query | None) -> str:
    """What the robot says: the question, or that the demonstrations look complete."""
    return COMPLETE_MESSAGE if query is None else query.text
