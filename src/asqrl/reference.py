"""Reference variance distributions: what a feature's spread looks like when optimised.

Following the paper's appendix, for every subset S of the features a Boltzmann
demonstrator with β_ref on S (θ = 1 there) and 0 elsewhere gives 20 distinct
demonstrations (2n when n > 10). 500 times we draw n of them and take each
feature's sample variance (ddof=1). Feature i's variances are pooled into
"optimised" (i ∈ S) and "non-optimised" (i ∉ S) and each pool is fitted with a
scaled chi-squared distribution.

Fitting: scipy's ``chi2.fit`` with ``loc`` fixed at 0 (a variance is
non-negative, and a free loc lets the fit slide its support past the data) and
``df`` and ``scale`` free, started from the method-of-moments values. A scaled
chi-squared is what a sample variance of Gaussian values follows, σ²/(n-1)·χ²(n-1);
the free df absorbs the non-Gaussian shapes. Variances below
:data:`VARIANCE_FLOOR` (ties in discrete domains) are raised to it before
fitting and before scoring, so neither log 0 nor an infinite density occurs.

With more than :data:`ALL_SUBSETS_UP_TO` features (or more than ``max_subsets``
subsets) the 2^k subsets are replaced by ``max_subsets`` random ones (each feature
in with probability ½).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats
from tqdm.auto import tqdm

from .artefacts import artefact_key
from .cache import cache_path
from .demonstrators import sample_distinct
from .errors import AsqError
from .files import atomic_write
from .pool import TrajectoryPool

VARIANCE_FLOOR = 1e-10
LOGLIK_FLOOR = -1e3
ALL_SUBSETS_UP_TO = 10  # features; above, the references simulate random subsets
DEFAULT_MAX_SUBSETS = 2**ALL_SUBSETS_UP_TO
DEFAULT_DRAWS = 500
FORMAT_VERSION = 2


def subsets(k: int, max_subsets: int = DEFAULT_MAX_SUBSETS, seed: int = 0) -> np.ndarray:
    """All 2^k subsets of k features as a boolean matrix, or ``max_subsets`` random ones.

    >>> subsets(2).astype(int).tolist()
    [[0, 0], [1, 0], [0, 1], [1, 1]]
    """
    if k <= ALL_SUBSETS_UP_TO and 2**k <= max_subsets:
        codes = np.arange(2**k)[:, None]
        return ((codes >> np.arange(k)) & 1).astype(bool)
    return np.random.default_rng(seed).random((max_subsets, k)) < 0.5


def reference_pool_size(n_demos: int) -> int:
    """Demonstrations per subset: 20, or 2n when n > 10 (the paper's rule)."""
    return 20 if n_demos <= 10 else 2 * n_demos


def _fit_chi2(samples: np.ndarray) -> tuple[float, float]:
    x = np.maximum(samples, VARIANCE_FLOOR)
    mean, var = x.mean(), x.var()
    df0 = 2 * mean**2 / var if var > 0 else 100.0
    scale0 = mean / df0
    df, _, scale = stats.chi2.fit(x, df0, floc=0, scale=scale0)
    return float(df), float(scale)


@dataclass(eq=False)
class ReferenceDistributions:
    """Fitted P(σ²_i | o_i) for every feature; column 0 is o=0 (not optimised), 1 is o=1.

    Build once per pool with :meth:`build` (or :func:`build_or_load`), then score
    the variances of new demonstrations with :meth:`log_likelihood`.
    """

    names: tuple[str, ...]
    df: np.ndarray
    scale: np.ndarray
    beta: float
    n_demos: int
    n_draws: int
    seed: int
    pool_fingerprint: str
    max_subsets: int = DEFAULT_MAX_SUBSETS
    samples: list[tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def build(
        cls,
        pool: TrajectoryPool,
        beta: float,
        n_demos: int = 10,
        n_draws: int = DEFAULT_DRAWS,
        seed: int = 0,
        max_subsets: int = DEFAULT_MAX_SUBSETS,
        progress: bool = False,
    ) -> "ReferenceDistributions":
        """Simulate demonstrators for every feature subset and fit the chi-squared pairs.

        Parameters
        ----------
        pool: the trajectory pool; demonstrators choose from its training split.
        beta: β_ref, the rationality on optimised features (50 Grid, 80 Jaco).
        n_demos: n, the number of demonstrations whose variance will be analysed.
        n_draws: how many size-n draws per subset (500 in the paper).
        max_subsets: how many random subsets replace the 2^k above :data:`ALL_SUBSETS_UP_TO` features.
        """
        if n_draws < 1 or max_subsets < 1:
            raise AsqError(f"need n_draws >= 1 and max_subsets >= 1, got {n_draws} and {max_subsets}")
        if n_demos < 2:
            raise AsqError(f"need at least 2 demonstrations to compute a variance, got {n_demos}")
        phi = pool.phi("train")
        per_subset = reference_pool_size(n_demos)
        if len(phi) < per_subset:
            raise AsqError(
                f"the pool is too small for the reference distributions: its training split has "
                f"{len(phi)} trajectories, needs at least {per_subset} (pool of at least "
                f"{int(np.ceil(per_subset / 0.6))} rows)"
            )
        rng = np.random.default_rng(seed)
        sets = subsets(pool.k, max_subsets, seed)
        k = pool.k
        variances = np.empty((len(sets), n_draws, k))
        chunk = max(1, int(2e7 // (n_draws * n_demos * k + len(phi))))
        starts = range(0, len(sets), chunk)
        for start in tqdm(starts, desc="reference distributions", disable=not progress, leave=False):
            block = sets[start : start + chunk]
            logits = (phi @ (beta * block.T)).T
            demos = sample_distinct(logits, per_subset, rng)
            picks = np.argsort(rng.random((len(block), n_draws, per_subset)), axis=-1)[..., :n_demos]
            chosen = np.take_along_axis(demos[:, None, :], picks, axis=-1)
            variances[start : start + len(block)] = phi[chosen].var(axis=2, ddof=1)
        df = np.empty((k, 2))
        scale = np.empty((k, 2))
        samples = []
        for i in range(k):
            pair = (variances[~sets[:, i], :, i].ravel(), variances[sets[:, i], :, i].ravel())
            for o, x in enumerate(pair):
                if x.size == 0:
                    raise AsqError(f"no reference subsets with feature {pool.names[i]!r} {'in' if o else 'out'}")
                df[i, o], scale[i, o] = _fit_chi2(x)
            samples.append(pair)
        return cls(pool.names, df, scale, float(beta), int(n_demos), int(n_draws), int(seed),
                   pool.fingerprint(), int(max_subsets), samples)

    def log_likelihood(self, variances: np.ndarray) -> np.ndarray:
        """log P(σ²_i | o_i) as a (k, 2) array, floored at :data:`LOGLIK_FLOOR`."""
        v = np.maximum(np.asarray(variances, dtype=float), VARIANCE_FLOOR)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            ll = stats.chi2.logpdf(v, self.df, loc=0, scale=self.scale)
        return np.maximum(np.nan_to_num(ll, nan=LOGLIK_FLOOR, neginf=LOGLIK_FLOOR), LOGLIK_FLOOR)

    def matches(self, pool: TrajectoryPool, beta: float, n_demos: int, n_draws: int = DEFAULT_DRAWS,
                seed: int = 0, max_subsets: int = DEFAULT_MAX_SUBSETS) -> bool:
        """True if :meth:`build` with these arguments would have made exactly these references."""
        return (self.pool_fingerprint == pool.fingerprint() and self.names == pool.names
                and self.beta == float(beta) and self.n_demos == int(n_demos) and self.n_draws == int(n_draws)
                and self.seed == int(seed) and self.max_subsets == int(max_subsets))

    def key(self) -> str:
        """Content hash of the fitted references, to key what is computed from them."""
        return artefact_key(self.to_dict())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ReferenceDistributions) and self.to_dict() == other.to_dict()

    def to_dict(self) -> dict:
        return {
            "format": FORMAT_VERSION, "names": list(self.names), "df": self.df.tolist(),
            "scale": self.scale.tolist(), "beta": self.beta, "n_demos": self.n_demos,
            "n_draws": self.n_draws, "seed": self.seed, "pool_fingerprint": self.pool_fingerprint,
            "max_subsets": self.max_subsets,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted parameters as JSON (atomically)."""
        atomic_write(path, lambda f: json.dump(self.to_dict(), f, indent=1))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "ReferenceDistributions":
        """Read references written by :meth:`save`."""
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            if data.get("format") != FORMAT_VERSION:
                raise AsqError(f"reference file {str(path)!r} has an unknown format")
            return cls(tuple(data["names"]), np.asarray(data["df"], float), np.asarray(data["scale"], float),
                       float(data["beta"]), int(data["n_demos"]), int(data["n_draws"]), int(data["seed"]),
                       str(data["pool_fingerprint"]), int(data["max_subsets"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise AsqError(f"cannot read reference file {str(path)!r}: {exc}") from None


def build_or_load(
    pool: TrajectoryPool,
    beta: float,
    n_demos: int = 10,
    path: str | os.PathLike[str] | None = None,
    seed: int = 0,
    progress: bool = False,
    n_draws: int = DEFAULT_DRAWS,
    max_subsets: int = DEFAULT_MAX_SUBSETS,
) -> ReferenceDistributions:
    """Load references from ``path`` if they were built from exactly these inputs; else build and save them."""
    if path is not None and Path(path).exists():
        try:
            ref = ReferenceDistributions.load(path)
            if ref.matches(pool, beta, n_demos, n_draws, seed, max_subsets):
                return ref
        except AsqError:
            pass  # an unreadable or stale file is rebuilt, never trusted
    ref = ReferenceDistributions.build(pool, beta, n_demos, n_draws=n_draws, seed=seed, max_subsets=max_subsets,
                                       progress=progress)
    if path is not None:
        ref.save(path)
    return ref


def cached_references(
    pool: TrajectoryPool,
    beta: float,
    n_demos: int = 10,
    seed: int = 0,
    use_cache: bool = True,
    progress: bool = False,
    n_draws: int = DEFAULT_DRAWS,
    max_subsets: int = DEFAULT_MAX_SUBSETS,
) -> ReferenceDistributions:
    """:func:`build_or_load` in the cache folder, under the content key of every input."""
    path = None
    if use_cache:
        path = cache_path("references", artefact_key(pool.fingerprint(), pool.names, float(beta), int(n_demos),
                                                     int(seed), int(n_draws), int(max_subsets)))
    return build_or_load(pool, beta, n_demos, path, seed, progress, n_draws, max_subsets)
