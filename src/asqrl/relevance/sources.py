"""Choosing a relevance source for an environment."""

from __future__ import annotations

from collections.abc import Callable

from ..envs.base import Environment
from ..errors import AsqError
from .cache import ResponseCache
from .llm import LLMRelevance, config_from_environment, llm_configured
from .task import Relevance, RelevanceTask, load_task, static_relevance


def environment_task(env: Environment) -> RelevanceTask:
    """The environment's task, restricted to the features of its setting."""
    if env.task_file is None:
        raise AsqError(f"environment {env.name!r} has no task description; give --task FILE")
    task = load_task(env.task_file)
    missing = [n for n in env.names if n not in task.names]
    if missing:
        raise AsqError(f"{task.source} does not describe {', '.join(missing)}")
    keep = [task.names.index(n) for n in env.names]
    labels = {n: task.labels[n] for n in env.names} if task.labels else None
    return RelevanceTask(task.instruction, env.names, tuple(task.descriptions[i] for i in keep), labels, task.source)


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
