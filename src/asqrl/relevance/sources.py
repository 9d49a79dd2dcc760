"""Choosing a relevance source: the language model when one is configured, else static labels."""

from __future__ import annotations

from collections.abc import Callable

from ..errors import AsqError
from .cache import ResponseCache
from .llm import LLMRelevance, config_from_environment, llm_configured
from .task import Relevance, RelevanceTask, static_relevance


def ask_llm(task: RelevanceTask, use_cache: bool = True, progress: Callable[[], None] | None = None,
            **config) -> Relevance:
    """Labels from the language model configured by ``config`` and the environment."""
    cfg = config_from_environment(**config)
    cache = ResponseCache() if use_cache else None
    try:
        return LLMRelevance(cfg, cache).label(task, progress)
    finally:
        if cache is not None:
            cache.close()


def resolve_relevance(task: RelevanceTask) -> Relevance:
    """The experiments' rule: the language model when one is configured, else the static labels."""
    if llm_configured():
        relevance = ask_llm(task)
        if relevance.errors:
            failed = "; ".join(f"{n}: {e}" for n, e in relevance.errors.items())
            raise AsqError(f"the language model gave no label for {failed}")
        return relevance
    return static_relevance(task)
