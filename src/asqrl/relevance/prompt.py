"""The paper's prompt for feature importance (appendix "LLM Prompt for Feature Importance").

Word for word, with the task instruction and the feature list (name and
description) filled in from the environment or a task file, and one prompt per
feature. Line breaks inside the paper's paragraphs are LaTeX source breaks and
read as spaces.
"""

from __future__ import annotations

from .task import RelevanceTask

TEMPLATE = (
    "The following is an instruction for a task that the agent needs to complete. instruction = {instruction}\n"
    "\n"
    "The current available feature names are:\n"
    "{feature_list}\n"
    "\n"
    "We are evaluating whether {feature} ({feature_description}) is part of the set of features that a typical "
    "human would consider necessary for this task.\n"
    "\n"
    "Please return either a 1 or 0 for the following feature:\n"
    "feature = {feature} ({feature_description}).\n"
    "\n"
    "A feature should be labeled 1 only if a typical human would expect that ignoring it would commonly lead to a "
    "clearly undesirable outcome in this specific task. If it is unclear whether the feature would meaningfully "
    "affect behavior in this context, then it should be labeled 0.\n"
    "\n"
    "Please reason step by step internally.\n"
    "\n"
    "Provide your answer as ONLY JSON in one of these two forms:\n"
    '{{"label": 0}} or {{"label": 1}} Do not include any surrounding explanation or text.'
)


def feature_prompt(task: RelevanceTask, feature: str) -> str:
    """The prompt that asks about one feature."""
    listing = "\n".join(f"{n} ({d})" for n, d in zip(task.names, task.descriptions))
    return TEMPLATE.format(instruction=task.instruction, feature_list=listing, feature=feature,
                           feature_description=task.description(feature))
