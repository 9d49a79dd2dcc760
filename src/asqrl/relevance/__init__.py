"""Which features matter for the task: static labels or a language model, turned into a prior.

The paper asks a language model, once per feature, whether a typical person would
consider the feature necessary for the task; features judged irrelevant are left
out of detection and the answers act as the prior P(φ_hyp). A user can instead
write the labels from domain knowledge in a task file.

The names below are imported on first use (PEP 562): an environment reads its
task file through :mod:`.task` without importing the prior's detector (scipy).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names

#: Each public name and the submodule that defines it.
_SOURCES = {"DEFAULT_STRENGTH": "prior", "relevance_prior": "prior",
            "Relevance": "task", "RelevanceTask": "task", "load_task": "task", "static_relevance": "task"}

__all__ = ["DEFAULT_STRENGTH", "Relevance", "RelevanceTask", "load_task", "relevance_prior", "static_relevance"]

if TYPE_CHECKING:
    from .prior import DEFAULT_STRENGTH, relevance_prior
    from .task import Relevance, RelevanceTask, load_task, static_relevance


__getattr__, __dir__ = lazy_names(__name__, _SOURCES, globals(), __all__)
