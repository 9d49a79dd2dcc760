"""Reward features: a name for code and a description for people.

Every feature is oriented so that larger is better; an environment that measures
a cost (a distance to a goal) negates it before handing it over.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import AsqError


@dataclass(frozen=True)
class Feature:
    """One reward feature.

    Parameters
    ----------
    name:
        Short identifier used in files and on the command line (``"obstacle"``).
    description:
        Words that fit the explanation template, e.g. ``"distance to the obstacle"``.

    Example
    -------
    >>> Feature("obstacle", "distance to the obstacle").description
    'distance to the obstacle'
    """

    name: str
    description: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.name.strip():
            raise AsqError("a feature needs a non-empty name")
        if not self.description:
            object.__setattr__(self, "description", self.name)


def feature_mask(names: Sequence[str], chosen: Iterable[str]) -> np.ndarray:
    """Boolean mask over ``names`` that is true for the ``chosen`` features.

    Raises :class:`AsqError` for a name that is not a feature.

    >>> feature_mask(["goal", "obstacle"], ["obstacle"]).tolist()
    [False, True]
    """
    chosen = list(chosen)
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise AsqError(
            f"unknown feature {', '.join(map(repr, unknown))}; known: {', '.join(names)}"
        )
    return np.isin(np.asarray(names, dtype=object), chosen)


def join_names(names: Iterable[str]) -> str:
    """Feature set as one string, ``"goal+obstacle"`` (empty set: ``""``)."""
    return "+".join(names)
