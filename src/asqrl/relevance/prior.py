"""From relevance labels to the detector's hypothesis space and prior.

Features labelled 0 are filtered out: they are not analysed at all (the paper's
"excluded from subsequent detection"), so the hypothesis space shrinks from 2^k
to 2^k' subsets of the k' relevant features. The relevant ones get the
factorised prior

    P(feature i underspecified) = p_i = ½ · r_i^λ,

where r_i is the probability that the feature is relevant (the fraction of
language-model samples that said 1; 1 for a static label) and λ ≥ 0 the
strength: λ = 0 is the uniform prior over subsets of the relevant features;
larger λ makes a feature the model was unsure about less likely to be asked about.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..detection import FactorisedPrior
from ..errors import AsqError
from .task import Relevance

DEFAULT_STRENGTH = 1.0


def relevance_prior(
    relevance: Relevance, names: Sequence[str], strength: float = DEFAULT_STRENGTH
) -> tuple[tuple[str, ...], FactorisedPrior]:
    """The relevant features (in ``names`` order) and their factorised prior."""
    if not np.isfinite(strength) or strength < 0:
        raise AsqError(f"the prior strength must be a number >= 0, got {strength}")
    missing = [n for n in names if n not in relevance.labels]
    if missing:
        raise AsqError(f"no relevance label for {', '.join(missing)}")
    kept = tuple(n for n in names if relevance.labels[n] == 1)
    if not kept:
        raise AsqError("every feature was judged irrelevant: nothing is left to detect")
    r = np.array([relevance.probabilities.get(n, 1.0) for n in kept])
    return kept, FactorisedPrior(0.5 * r**strength)
