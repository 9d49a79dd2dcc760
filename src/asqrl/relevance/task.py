"""Task files: the instruction, the features (name and description) and, optionally, labels.

A task file is TOML or JSON::

    instruction = "A 7-DoF Jaco robot arm is carrying a coffee cup ..."

    [features.laptop]
    description = "distance from end-effector to laptop"
    label = 1          # optional: 1 = relevant, 0 = irrelevant (the static source)

Features keep the file's order.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import AsqError
from ..files import read_mapping


@dataclass(frozen=True)
class RelevanceTask:
    """What the relevance question is about."""

    instruction: str
    names: tuple[str, ...]
    descriptions: tuple[str, ...]
    labels: dict[str, int] | None = None
    source: str = ""

    def description(self, name: str) -> str:
        return self.descriptions[self.names.index(name)]


@dataclass
class Relevance:
    """Each feature's label (1 relevant, 0 not) and, where known, its probability of being relevant.

    ``errors`` names the features for which no label could be obtained, with the reason.
    """

    labels: dict[str, int]
    probabilities: dict[str, float]
    source: str
    model: str | None = None
    errors: dict[str, str] = field(default_factory=dict)

    def relevant(self) -> tuple[str, ...]:
        return tuple(n for n, v in self.labels.items() if v == 1)

    def to_dict(self) -> dict:
        out = {"labels": self.labels, "probabilities": self.probabilities, "source": self.source,
               "model": self.model}
        if self.errors:
            out["errors"] = self.errors
        return out


def parse_task(data: object, label: str) -> RelevanceTask:
    """Validate a task given as a mapping."""
    if not isinstance(data, dict):
        raise AsqError(f"{label} must be a mapping with 'instruction' and 'features'")
    instruction = data.get("instruction")
    if not isinstance(instruction, str) or not instruction.strip():
        raise AsqError(f"{label} needs a non-empty 'instruction'")
    features = data.get("features")
    if not isinstance(features, dict) or not features:
        raise AsqError(f"{label} needs a 'features' table with one entry per feature")
    names, descriptions, labels = [], [], {}
    for name, spec in features.items():
        if not isinstance(spec, dict) or not isinstance(spec.get("description"), str) or not spec["description"]:
            raise AsqError(f"{label}: feature {name!r} needs a 'description'")
        names.append(str(name))
        descriptions.append(spec["description"])
        if "label" in spec:
            value = spec["label"]
            if isinstance(value, bool) or value not in (0, 1):
                raise AsqError(f"{label}: feature {name!r} has label {value!r}; use 0 or 1")
            labels[str(name)] = int(value)
    if labels and len(labels) != len(names):
        missing = [n for n in names if n not in labels]
        raise AsqError(f"{label}: labels are missing for {', '.join(missing)}")
    return RelevanceTask(instruction.strip(), tuple(names), tuple(descriptions), labels or None, label)


def load_task(path: str | os.PathLike[str]) -> RelevanceTask:
    """Read a task file (TOML or JSON)."""
    path = Path(path)
    label = f"task file {str(path)!r}"
    return parse_task(read_mapping(path, label), label)


def static_relevance(task: RelevanceTask) -> Relevance:
    """The labels written in the task file (domain knowledge)."""
    if task.labels is None:
        raise AsqError(f"{task.source or 'the task'} has no labels; add `label = 0` or `1` to each feature")
    return Relevance(dict(task.labels), {n: float(v) for n, v in task.labels.items()}, "static")
