"""Do the demonstrations lie where the pool has trajectories? If not, the detector and the learner extrapolate.

The references of detection (:mod:`asqrl.reference`) and the sample set of MaxEnt
IRL (:mod:`asqrl.irl`) are made of pool trajectories, and features are normalised
to the pool's range. A demonstration whose feature lies outside that range, or an
arm's demonstration that starts or ends where no pool trajectory does, is judged
against trajectories unlike it: what detection and learning say of it is then not
reliable. These checks name such features and how far out they lie, for one line
of warning:

* a feature is out when some demonstration's value lies beyond the pool's
  [min, max] by more than :data:`RANGE_MARGIN` of that range;
* an endpoint is out when it lies farther than :data:`ENDPOINT_DISTANCE` from
  every pool trajectory's start (for a start) or end (for an end).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

RANGE_MARGIN = 0.05  # of the pool's range of a feature
ENDPOINT_DISTANCE = 0.05  # metres from the nearest pool start (or end)


def outside_range(pool: np.ndarray, demos: np.ndarray, names: Sequence[str],
                  margin: float = RANGE_MARGIN) -> list[str]:
    """Per feature beyond the pool's range: "laptop: 3 of 20 above the pool's range by up to 0.41 (12% of it)"."""
    pool, demos = np.asarray(pool, dtype=float), np.asarray(demos, dtype=float)
    low, high = pool.min(axis=0), pool.max(axis=0)
    span = np.where(high > low, high - low, 1.0)
    below, above = (low - demos) / span, (demos - high) / span
    out = []
    for j, name in enumerate(names):
        for side, beyond in (("below", below[:, j]), ("above", above[:, j])):
            far = beyond > margin
            if far.any():
                worst = float(beyond.max())
                out.append(f"{name}: {int(far.sum())} of {len(demos)} {side} the pool's range "
                           f"[{low[j]:.3g}, {high[j]:.3g}] by up to {worst * span[j]:.3g} ({worst:.0%} of it)")
    return out


def far_endpoints(pool_ends: np.ndarray, demo_ends: np.ndarray, sources: Sequence[str],
                  distance: float = ENDPOINT_DISTANCE) -> list[str]:
    """Recorded starts and ends (N, 2, 3) farther than ``distance`` m from every pool start or end (M, 2, 3)."""
    from scipy.spatial import cKDTree

    out = []
    for k, which in enumerate(("start", "end")):
        gap, _ = cKDTree(pool_ends[:, k]).query(demo_ends[:, k])
        far = gap > distance
        if far.any():
            worst = int(np.argmax(gap))
            out.append(f"{int(far.sum())} of {len(gap)} recorded {which}s lie farther than {distance:g} m from every "
                       f"pool trajectory's {which}, up to {gap[worst]:.3f} m ({sources[worst]})")
    return out


def coverage_warning(problems: Sequence[str]) -> str | None:
    """The one line that says the demonstrations lie outside the pool, or None when they do not."""
    if not problems:
        return None
    return ("the demonstrations lie outside what the pool covers, so detection and learning say nothing reliable "
            "about them there: " + "; ".join(problems))
