"""The trajectory pool: what a robot could do, as a matrix of trajectory features.

A pool holds Φ (N×k, φ(τ) = Σ_t φ(s_t)), the features' names and descriptions,
optional raw states and a train/validation/test split. Demonstrators choose from
the training split, the partition function is estimated over it, tuning scores on
the validation split and evaluation on the test split. Features are min–max
normalised with statistics of the training split only, applied to every split,
so no information leaks from held-out trajectories into learning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .artefacts import artefact_key
from .errors import AsqError
from .features import Feature

SPLITS = ("train", "val", "test")
DEFAULT_FRACTIONS = (0.6, 0.2, 0.2)


def random_split(
    n: int, seed: int = 0, fractions: Sequence[float] = DEFAULT_FRACTIONS
) -> np.ndarray:
    """Assign each of ``n`` trajectories to a split (0 train, 1 val, 2 test) at random.

    >>> np.bincount(random_split(10, seed=0)).tolist()
    [6, 2, 2]
    """
    if len(fractions) != 3 or min(fractions) < 0 or not np.isclose(sum(fractions), 1):
        raise AsqError(f"split fractions must be three non-negative numbers summing to 1, got {fractions}")
    n_train = int(round(fractions[0] * n))
    n_val = int(round(fractions[1] * n))
    labels = np.full(n, 2, dtype=np.int8)
    order = np.random.default_rng(seed).permutation(n)
    labels[order[:n_train]] = 0
    labels[order[n_train : n_train + n_val]] = 1
    return labels


@dataclass
class TrajectoryPool:
    """Trajectory features of every candidate trajectory, normalised and split.

    Parameters
    ----------
    raw:
        (N, k) trajectory feature sums, larger is better, before normalisation.
    features:
        The k features, in column order.
    split:
        (N,) labels, 0 train, 1 validation, 2 test; a 60/20/20 random split
        (``split_seed``) when omitted.
    states:
        Optional raw states, (N, T, d), kept for pictures and for recomputing features.
    info:
        Optional per-trajectory arrays an environment wants to keep (its
        configuration: goal, obstacle, ...), each with N rows.

    Example
    -------
    >>> pool = TrajectoryPool(np.arange(20.0).reshape(10, 2) ** [1, 2],
    ...                       [Feature("a"), Feature("b")])
    >>> pool.phi("train").min(axis=0).tolist()
    [0.0, 0.0]
    """

    raw: np.ndarray
    features: Sequence[Feature]
    split: np.ndarray | None = None
    states: np.ndarray | None = None
    info: dict[str, np.ndarray] = field(default_factory=dict)
    split_seed: int = 0
    phi_all: np.ndarray = field(init=False, repr=False)
    low: np.ndarray = field(init=False, repr=False)
    span: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        raw = np.asarray(self.raw, dtype=float)
        self.features = tuple(self.features)
        if raw.ndim != 2 or raw.shape[1] != len(self.features):
            raise AsqError(
                f"pool features must be an (N, {len(self.features)}) array, got shape {raw.shape}"
            )
        if len({f.name for f in self.features}) != len(self.features):
            raise AsqError("feature names must be distinct")
        if not np.all(np.isfinite(raw)):
            row = int(np.argwhere(~np.isfinite(raw))[0, 0])
            raise AsqError(f"pool has a NaN or infinite feature value (trajectory {row})")
        self.raw = raw
        if self.split is None:
            self.split = random_split(len(raw), self.split_seed)
        self.split = np.asarray(self.split, dtype=np.int8)
        if self.split.shape != (len(raw),) or not np.isin(self.split, (0, 1, 2)).all():
            raise AsqError("split must hold one label in {0, 1, 2} per trajectory")
        train = raw[self.split == 0]
        if len(train) < 2:
            raise AsqError(f"the training split has {len(train)} trajectories; need at least 2")
        self.low = train.min(axis=0)
        self.span = train.max(axis=0) - self.low
        constant = [f.name for f, s in zip(self.features, self.span) if s <= 0]
        if constant:
            raise AsqError(
                f"feature {', '.join(map(repr, constant))} is constant over the training split, "
                "so it carries no information"
            )
        self.phi_all = self.normalize(raw)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    @property
    def descriptions(self) -> tuple[str, ...]:
        return tuple(f.description for f in self.features)

    @property
    def k(self) -> int:
        return len(self.features)

    def __len__(self) -> int:
        return len(self.raw)

    def indices(self, split: str) -> np.ndarray:
        """Global row indices of one split (``"train"``, ``"val"`` or ``"test"``)."""
        if split not in SPLITS:
            raise AsqError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
        return np.flatnonzero(self.split == SPLITS.index(split))

    def phi(self, split: str) -> np.ndarray:
        """Normalised features of one split, (N_split, k)."""
        return self.phi_all[self.indices(split)]

    def normalize(self, raw: np.ndarray) -> np.ndarray:
        """Apply the training split's min–max normalisation to other feature rows."""
        return (np.asarray(raw, dtype=float) - self.low) / self.span

    def select(self, names: Sequence[str]) -> "TrajectoryPool":
        """The same trajectories and split with only the named feature columns."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise AsqError(f"unknown feature {', '.join(map(repr, missing))}; known: {', '.join(self.names)}")
        cols = [self.names.index(n) for n in names]
        return TrajectoryPool(self.raw[:, cols], [self.features[c] for c in cols], split=self.split,
                              states=self.states, info=self.info)

    def fingerprint(self) -> str:
        """Hash of the features and split, to key artefacts built from this pool."""
        return artefact_key(self.raw, self.split, self.names)
