"""The ``llm`` relevance source: any OpenAI-compatible chat-completions endpoint.

One request per feature (and per sample) with the paper's prompt; the answer must
be exactly the JSON ``{"label": 0}`` or ``{"label": 1}``. Transport errors, time-outs,
HTTP 408/409/429 and 5xx are retried by the official ``openai`` client with
exponential backoff (``max_retries``); a malformed answer is asked again, up to
``attempts`` times. A feature that still has no answer is reported by name in
:attr:`Relevance.errors`, never given a default label.

Configuration comes from arguments or the environment: ``OPENAI_BASE_URL``,
``OPENAI_API_KEY`` and ``ASQ_LLM_MODEL``. A local server (Ollama, vLLM,
llama.cpp) needs no real key.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass

from ..errors import AsqError
from .cache import ResponseCache, answer_key
from .prompt import feature_prompt
from .task import Relevance, RelevanceTask

DEFAULT_BASE_URL = "https://api.openai.com/v1"


@dataclass(frozen=True)
class LLMConfig:
    """How to reach the model and how hard to try."""

    model: str
    base_url: str = DEFAULT_BASE_URL
    api_key: str | None = None
    samples: int = 1
    timeout: float = 120.0
    max_retries: int = 4
    attempts: int = 3
    json_mode: bool = True
    reasoning_effort: str | None = None
    temperature: float | None = None

    def options(self) -> dict:
        """The request options that change an answer (part of the cache key)."""
        return {"json_mode": self.json_mode, "reasoning_effort": self.reasoning_effort,
                "temperature": self.temperature}


def llm_configured() -> bool:
    """True when the environment names an endpoint or a model (``OPENAI_BASE_URL`` or ``ASQ_LLM_MODEL``)."""
    return bool(os.environ.get("OPENAI_BASE_URL") or os.environ.get("ASQ_LLM_MODEL"))


def config_from_environment(base_url: str | None = None, model: str | None = None, api_key: str | None = None,
                            **options) -> LLMConfig:
    """Arguments first, then ``OPENAI_BASE_URL``, ``ASQ_LLM_MODEL`` and ``OPENAI_API_KEY``."""
    model = model or os.environ.get("ASQ_LLM_MODEL")
    if not model:
        raise AsqError("no language model named: pass --model or set ASQ_LLM_MODEL")
    base_url = base_url or os.environ.get("OPENAI_BASE_URL") or DEFAULT_BASE_URL
    api_key = api_key or os.environ.get("OPENAI_API_KEY")
    samples = options.get("samples", 1)
    if samples < 1:
        raise AsqError(f"--samples must be at least 1, got {samples}")
    return LLMConfig(model=model, base_url=base_url.rstrip("/"), api_key=api_key, **options)


def parse_label(text: str | None) -> int:
    """Strictly parse ``{"label": 0}`` or ``{"label": 1}``; anything else raises ``ValueError``."""
    if text is None:
        raise ValueError("empty answer")
    data = json.loads(text.strip())
    if not isinstance(data, dict) or set(data) != {"label"}:
        raise ValueError("the answer must be an object with the single key 'label'")
    value = data["label"]
    if isinstance(value, bool) or not isinstance(value, int) or value not in (0, 1):
        raise ValueError("label must be the integer 0 or 1")
    return value


class LLMRelevance:
    """Ask a language model about every feature of a task.

    ``cache`` (a :class:`ResponseCache`) answers repeated questions without a
    request; pass ``None`` to always ask. ``client`` may be given for testing;
    by default an ``openai.OpenAI`` client is built from ``config``.
    """

    def __init__(self, config: LLMConfig, cache: ResponseCache | None = None, client=None,
                 on_request: Callable[[str, int], None] | None = None) -> None:
        self.config = config
        self.cache = cache
        self.client = client or self._make_client()
        self.on_request = on_request
        self.requests = 0

    def _make_client(self):
        try:
            import openai
        except ImportError:
            raise AsqError("the llm source needs the openai package: pip install 'asqrl[llm]'") from None
        return openai.OpenAI(base_url=self.config.base_url, api_key=self.config.api_key or "not-needed",
                             timeout=self.config.timeout, max_retries=self.config.max_retries)

    def _ask(self, prompt: str) -> str | None:
        import openai

        kwargs: dict = {}
        if self.config.json_mode:
            kwargs["response_format"] = {"type": "json_object"}
        if self.config.reasoning_effort:
            kwargs["reasoning_effort"] = self.config.reasoning_effort
        if self.config.temperature is not None:
            kwargs["temperature"] = self.config.temperature
        self.requests += 1
        try:
            reply = self.client.chat.completions.create(
                model=self.config.model, messages=[{"role": "user", "content": prompt}], **kwargs)
        except openai.APITimeoutError:
            raise _Failed(f"timed out after {self.config.max_retries + 1} tries") from None
        except openai.APIConnectionError as exc:
            raise _Failed(f"cannot reach {self.config.base_url} ({exc.__class__.__name__})") from None
        except openai.APIStatusError as exc:
            raise _Failed(f"the server answered HTTP {exc.status_code}") from None
        if not reply.choices:
            return None
        return reply.choices[0].message.content

    def sample(self, task: RelevanceTask, feature: str, index: int) -> int:
        """One label for one feature (from the cache when possible); raises ``_Failed``."""
        prompt = feature_prompt(task, feature)
        key = answer_key(self.config.base_url, self.config.model, prompt, index, self.config.options())
        if self.cache is not None:
            cached = self.cache.get(key)
            if cached is not None:
                return parse_label(cached)
        last = ""
        for _ in range(self.config.attempts):
            if self.on_request is not None:
                self.on_request(feature, index)
            content = self._ask(prompt)
            try:
                label = parse_label(content)
            except (ValueError, TypeError):
                last = (content or "").strip()[:80]
                continue
            if self.cache is not None:
                self.cache.put(key, self.config.base_url, self.config.model, prompt, index, content)
            return label
        raise _Failed(f"no well-formed answer in {self.config.attempts} attempts (last: {last!r})")

    def label(self, task: RelevanceTask, progress: Callable[[], None] | None = None) -> Relevance:
        """Labels by majority over ``samples`` answers (a tie counts as 0, the prompt's rule for doubt)."""
        labels, probabilities, errors = {}, {}, {}
        for name in task.names:
            votes = []
            try:
                for index in range(self.config.samples):
                    votes.append(self.sample(task, name, index))
            except _Failed as exc:
                errors[name] = str(exc)
            if progress is not None:
                progress()
            if name in errors:
                continue
            fraction = sum(votes) / len(votes)
            labels[name] = int(fraction > 0.5)
            probabilities[name] = fraction
        return Relevance(labels, probabilities, "llm", self.config.model, errors)


class _Failed(Exception):
    """A feature's question could not be answered."""
