"""Which features matter for the task: static labels or a language model, turned into a prior.

The paper asks a language model, once per feature, whether a typical person would
consider the feature necessary for the task; features judged irrelevant are left
out of detection and the answers act as the prior P(φ_hyp). A user can instead
write the labels from domain knowledge in a task file.

The names below are imported on first use (PEP 562): an environment reads its
task file through :mod:`.task` without importing the prior's detector (scipy).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: Each public name and the submodule that defines it.
_SOURCES = {"DEFAULT_STRENGTH": "prior", "relevance_prior": "prior",
            "Relevance": "task", "RelevanceTask": "task", "load_task": "task", "static_relevance": "task"}

__all__ = ["DEFAULT_STRENGTH", "Relevance", "RelevanceTask", "load_task", "relevance_prior", "static_relevance"]

if TYPE_CHECKING:
    from .prior import DEFAULT_STRENGTH, relevance_prior
    from .task import Relevance, RelevanceTask, load_task, static_relevance


def __getattr__(name: str) -> Any:
    """Import a public name's submodule on first use and keep the name here."""
    if name not in _SOURCES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_SOURCES[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
