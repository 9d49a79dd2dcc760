"""Which features matter for the task: static labels or a language model, turned into a prior.

The paper asks a language model, once per feature, whether a typical person would
consider the feature necessary for the task; features judged irrelevant are left
out of detection and the answers act as the prior P(φ_hyp). A user can instead
write the labels from domain knowledge in a task file.
"""

from __future__ import annotations

from .prior import DEFAULT_STRENGTH, relevance_prior
from .task import Relevance, RelevanceTask, load_task, static_relevance

__all__ = ["DEFAULT_STRENGTH", "Relevance", "RelevanceTask", "load_task", "relevance_prior", "static_relevance"]
