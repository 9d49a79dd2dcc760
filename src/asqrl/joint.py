"""The joint detector's reference model: how the features' variances move *together* under each hypothesis.

The paper's references (:mod:`asqrl.reference`) pool every feature's variances
over all hypotheses and fit each feature alone, so the detector multiplies
per-feature likelihoods: it assumes the variances are independent given the
hypothesis, which fails where features trade off (plain distances to objects
that lie on one side of the table move together). Here every hypothesis φ_hyp
(the set left unattended) gets a density of the whole variance vector:

1. a Boltzmann demonstrator on the attended features (θ = 1 there, 0 elsewhere)
   gives ``n_draws`` sets of n distinct demonstrations, each drawn afresh from the
   pool's training split (not resampled from one fixed set, so the spread is the
   demonstrator's, not one sample's), its β spread log-uniformly over
   :data:`BETA_SPREAD` × β_ref in half-octave steps, the same number of sets at
   each: people are seldom exactly as rational as β_ref says, and references
   at one β are too sure of what a demonstrator does (below);
2. each set's vector of feature variances is taken to log(σ² + :data:`OFFSET`)
   (the log makes the positive, skewed spread near-symmetric). The offset, 10⁻³
   of the normalised features' squared range (a standard deviation of about 3%
   of it), is the resolution below which a difference in spread is not a
   difference in attention: with 10⁻⁶, the exact zeros of discrete features (a
   demonstrator who always takes their top level) became a spike far out in log
   space that no real demonstrator matched, and a person who once took the level
   below was judged to have ignored the feature;
3. a Gaussian is fitted to the vectors with a Ledoit–Wolf shrunk covariance
   (Ledoit & Wolf 2004, "A well-conditioned estimator for large-dimensional
   covariance matrices": the convex combination of the sample covariance and a
   scaled identity with the least expected Frobenius loss), so it stays invertible
   when features are nearly collinear.

Why the spread of β: with every reference at β_ref exactly, each hypothesis's
Gaussian is narrow, and demonstrations from a person more or less rational than
that, or not Boltzmann at all (the best trajectories with some noise), land off
every one of them. The posterior then goes, confidently, to whichever hypothesis
has the broadest density, most often "everything underspecified" (the uniform
demonstrator's). In ``benchmarks/detection.py``'s robustness table that made the
joint detector confidently wrong in up to 40% of the episodes of cells where the
paper's detector, whose densities pool every hypothesis and are broad, was in at
most 13%. Simulating the demonstrator over a range of β gives each hypothesis the
breadth its real demonstrators have; the range leans towards less rational
(β_ref/8 to 2·β_ref), because above β_ref a demonstrator changes little (the best
trajectories are taken either way) and below it a great deal. A Student-t
likelihood, a floor on the covariance, an outlier component, a Gaussian copula
over kernel density marginals and averaging with the paper's detector by their
evidence were measured too; none did as well as the spread of β with the offset
above.

Up to :data:`asqrl.reference.ALL_SUBSETS_UP_TO` features every one of the 2^k
hypotheses is simulated; above, ``max_subsets`` random ones, and the posterior is
over those (the detection says how many it scored).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .artefacts import artefact_key
from .cache import cache_path
from .demonstrators import sample_distinct
from .errors import AsqError
from .files import atomic_write
from .pool import TrajectoryPool
from .reference import DEFAULT_MAX_SUBSETS, subsets

OFFSET = 1e-3  # added to the (normalised) variances before the log: a spread of ~0.03 of a feature's range
FORMAT_VERSION = 2
DRAWS = 1008  # simulated sets per hypothesis: 112 at each of the 9 β (the fit's noise decided cells at 504)
BETA_SPREAD = (1 / 8, 2.0)  # the references' β, as multiples of β_ref: log-uniform in half-octave steps


def beta_levels(beta: float) -> np.ndarray:
    """The β at which the references simulate demonstrators: β·2^(j/2) from BETA_SPREAD[0]·β to BETA_SPREAD[1]·β."""
    low, high = (int(round(2 * np.log2(f))) for f in BETA_SPREAD)
    return beta * 2.0 ** (np.arange(low, high + 1) / 2)
CHUNK_ELEMENTS = 2e7  # logits held at once while drawing (rows × trajectories)


def shrunk_gaussians(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean (H, k), Ledoit–Wolf covariance (H, k, k) and shrinkage (H,) of H samples (H, D, k) at once.

    Σ = δ·μI + (1 − δ)·S with S the sample covariance (1/D), μ = tr(S)/k and
    δ = min(1, b̄²/d²), d² = ‖S − μI‖², b̄² = (Σ_d ‖x_d‖⁴ − D‖S‖²)/D² (x centred).
    """
    x = np.asarray(x, dtype=float)
    _, d, k = x.shape
    mean = x.mean(axis=1)
    xc = x - mean[:, None, :]
    cov = np.einsum("hdi,hdj->hij", xc, xc) / d
    mu = np.trace(cov, axis1=1, axis2=2) / k
    eye = np.eye(k)
    d2 = ((cov - mu[:, None, None] * eye) ** 2).sum(axis=(1, 2))
    b2 = ((xc**2).sum(axis=2) ** 2).sum(axis=1) / d**2 - (cov**2).sum(axis=(1, 2)) / d
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(d2 > 0, np.clip(np.minimum(b2, d2) / d2, 0.0, 1.0), 1.0)
    return mean, delta[:, None, None] * mu[:, None, None] * eye + (1 - delta[:, None, None]) * cov, delta


@dataclass(eq=False)
class JointReferences:
    """One Gaussian of the log-variance vector per hypothesis; build with :meth:`build` or
    :func:`cached_joint_references`."""

    names: tuple[str, ...]
    masks: np.ndarray  # (H, k) bool: each hypothesis's underspecified features
    mean: np.ndarray  # (H, k)
    cov: np.ndarray  # (H, k, k)
    beta: float
    n_demos: int
    n_draws: int
    seed: int
    pool_fingerprint: str
    max_subsets: int = DEFAULT_MAX_SUBSETS

    @classmethod
    def build(cls, pool: TrajectoryPool, beta: float, n_demos: int = 10, n_draws: int = DRAWS,
              seed: int = 0, max_subsets: int = DEFAULT_MAX_SUBSETS, progress: bool = False) -> "JointReferences":
        """Simulate each hypothesis's demonstrator ``n_draws`` times and fit its Gaussian."""
        if n_demos < 2:
            raise AsqError(f"need at least 2 demonstrations to compute a variance, got {n_demos}")
        if n_draws < 2 or max_subsets < 1:
            raise AsqError(f"need n_draws >= 2 and max_subsets >= 1, got {n_draws} and {max_subsets}")
        phi = pool.phi("train")
        if len(phi) < n_demos:
            raise AsqError(f"the training split has {len(phi)} trajectories, fewer than {n_demos} demonstrations")
        sets = np.unique(subsets(pool.k, max_subsets, seed), axis=0)  # attended features
        rng = np.random.default_rng([seed, 1])
        levels = beta_levels(beta)
        level = levels[np.arange(n_draws) % len(levels)]  # the β of each simulated set, in turn
        logv = np.empty((len(sets), n_draws, pool.k))
        draws_at_once = max(1, int(CHUNK_ELEMENTS // len(phi)))
        for h in tqdm(range(len(sets)), desc="joint references", disable=not progress, leave=False):
            score = phi @ sets[h]
            for start in range(0, n_draws, draws_at_once):
                m = min(draws_at_once, n_draws - start)
                logits = level[start:start + m, None] * score[None, :]
                chosen = sample_distinct(logits, n_demos, rng)
                logv[h, start:start + m] = np.log(phi[chosen].var(axis=1, ddof=1) + OFFSET)
        mean, cov, _ = shrunk_gaussians(logv)
        return cls(pool.names, ~sets, mean, cov, float(beta), int(n_demos), int(n_draws), int(seed),
                   pool.fingerprint(), int(max_subsets))

    @property
    def all_hypotheses(self) -> bool:
        """True if every one of the 2^k hypotheses is modelled (k ≤ 10), not a sample of them."""
        return len(self.masks) == 2 ** len(self.names)

    def log_likelihood(self, variances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The hypotheses (H, k) and log N(log(σ² + offset); μ_h, Σ_h) of one variance vector under each (H,).

        It is the density of the log-variances; its Jacobian is the same under every
        hypothesis, so the posterior does not depend on it.
        """
        k = len(self.names)
        v = np.asarray(variances, dtype=float)
        if v.shape != (k,):
            raise AsqError(f"need {k} variances, got {v.shape}")
        spread = np.trace(self.cov, axis1=1, axis2=2)
        degenerate = np.flatnonzero(~(spread > 0))
        if len(degenerate):
            named = [n for n, m in zip(self.names, self.masks[degenerate[0]]) if m] or ["nothing"]
            raise AsqError(f"the reference variances of the hypothesis '{', '.join(named)} underspecified' are "
                           "degenerate (every simulated demonstration set gave the same variances), so the joint "
                           "detector cannot score it; use --detector independent or a larger pool")
        diff = np.log(np.maximum(v, 0.0) + OFFSET)[None, :] - self.mean
        chol = np.linalg.cholesky(self.cov)
        z = np.linalg.solve(chol, diff[:, :, None])[:, :, 0]
        log_det = 2 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        return self.masks, -0.5 * ((z**2).sum(axis=1) + log_det + k * np.log(2 * np.pi))

    def matches(self, pool: TrajectoryPool, beta: float, n_demos: int, n_draws: int, seed: int,
                max_subsets: int) -> bool:
        return (self.pool_fingerprint == pool.fingerprint() and self.names == pool.names
                and self.beta == float(beta) and self.n_demos == int(n_demos) and self.n_draws == int(n_draws)
                and self.seed == int(seed) and self.max_subsets == int(max_subsets))

    def to_dict(self) -> dict:
        return {"format": FORMAT_VERSION, "names": list(self.names), "masks": self.masks.astype(int).tolist(),
                "mean": self.mean.tolist(), "cov": self.cov.tolist(), "beta": self.beta, "n_demos": self.n_demos,
                "n_draws": self.n_draws, "seed": self.seed, "pool_fingerprint": self.pool_fingerprint,
                "max_subsets": self.max_subsets}

    def key(self) -> str:
        return artefact_key(self.to_dict())

    def save(self, path: str | os.PathLike[str]) -> None:
        atomic_write(path, lambda f: json.dump(self.to_dict(), f))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "JointReferences":
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
            if data.get("format") != FORMAT_VERSION:
                raise AsqError(f"joint reference file {str(path)!r} has an unknown format")
            return cls(tuple(data["names"]), np.asarray(data["masks"], dtype=bool), np.asarray(data["mean"], float),
                       np.asarray(data["cov"], float), float(data["beta"]), int(data["n_demos"]),
                       int(data["n_draws"]), int(data["seed"]), str(data["pool_fingerprint"]),
                       int(data["max_subsets"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise AsqError(f"cannot read joint reference file {str(path)!r}: {exc}") from None


def cached_joint_references(pool: TrajectoryPool, beta: float, n_demos: int = 10, seed: int = 0,
                            use_cache: bool = True, progress: bool = False, n_draws: int = DRAWS,
                            max_subsets: int = DEFAULT_MAX_SUBSETS) -> JointReferences:
    """:meth:`JointReferences.build`, kept in the cache folder under the content key of every input."""
    path = None
    if use_cache:
        path = cache_path("joint-references", artefact_key(pool.fingerprint(), pool.names, float(beta),
                                                           int(n_demos), int(seed), int(n_draws), int(max_subsets),
                                                           FORMAT_VERSION))
        if path.exists():
            try:
                joint = JointReferences.load(path)
                if joint.matches(pool, beta, n_demos, n_draws, seed, max_subsets):
                    return joint
            except AsqError:
                pass  # rebuilt, never trusted
    joint = JointReferences.build(pool, beta, n_demos, n_draws, seed, max_subsets, progress)
    if path is not None:
        joint.save(path)
    return joint
