"""The five ways of asking and weighting compared in the paper ("Methods"), and an opt-in sixth.

A method decides two things: what to request for each extra demonstration, and
which rationality vector to assume for every demonstration when learning.

* **ASQ** requests the detector's MAP set φ_under and weights by the rule of
  :mod:`asqrl.weighting` (β_init from φ_under, β_extra from the request).
* **ASQ-Unweighted** asks the same, but gives every demonstration β_high on every feature.
* **Random-Demo** requests N random features (N = the true number of
  underspecified features, which the random baselines are told) anew for each
  extra demonstration. Each extra demonstration is weighted by its own request;
  the initial ones by the union of the requests made so far (none: β_high everywhere).
* **Random-Feat** draws N random features once; every extra demonstration
  requests them; weighting is ASQ's rule with that set in place of φ_under.
* **Oracle** is ASQ with the true underspecified set in place of the detected one.

If ASQ detects nothing it asks no focused question; its extra demonstrations
are then plain requests (the person behaves as initially) and are weighted like
the initial demonstrations.

**ASQ-AskFirst** (not in the paper: its future work's two-stage interaction;
opt-in, not in :data:`METHODS`) first asks one yes/no question per detected
feature, "Does {feature} matter for this task?". A "no" fixes the feature's weight
at 0: rationality 0 on it for every demonstration, so the weighted MaxEnt gradient
on it is 0 and θ_f stays at its start, 0 (:mod:`asqrl.irl`); no demonstration is
requested for it. The "yes" features are ASQ's φ_under: ASQ's targeted request and
weighting. If no feature is answered "yes" (or nothing was detected) the robot
requests no demonstration at all: its rows at every n_extra are then the reward
learned from the initial demonstrations with the "no" features at 0, and
:meth:`Plan.used` says how many extra demonstrations were actually given.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import AsqError
from .features import feature_mask
from .weighting import Rationality

#: The paper's five methods: the default of every experiment.
METHODS = ("ASQ", "ASQ-Unweighted", "Random-Demo", "Random-Feat", "Oracle")
#: Asks whether each detected feature matters before it requests demonstrations (opt-in).
ASK_FIRST = "ASQ-AskFirst"
#: Every method an experiment can run: the five and the opt-in ones.
ALL_METHODS = (*METHODS, ASK_FIRST)

Request = tuple[str, ...] | None


@dataclass(frozen=True)
class Plan:
    """What a method asks for, one request per extra demonstration, and how it weights."""

    method: str
    requests: tuple[Request, ...]
    believed: tuple[str, ...] | None
    questions: tuple[str, ...] = ()  # the features asked about ("does it matter?") before any demonstration
    irrelevant: tuple[str, ...] = ()  # those answered "no": weight fixed at 0, rationality 0 everywhere

    def used(self, n_extra: int) -> int:
        """How many extra demonstrations are given when up to ``n_extra`` may be (fewer when it asks for fewer)."""
        return min(n_extra, len(self.requests))

    def asked(self, names: Sequence[str], n_extra: int) -> tuple[str, ...]:
        """The features treated as underspecified after ``n_extra`` extra demonstrations."""
        if self.believed is not None:
            return self.believed
        seen = {f for r in self.requests[:n_extra] if r for f in r}
        return tuple(n for n in names if n in seen)

    def rationalities(self, names: Sequence[str], n_init: int, n_extra: int, levels: Rationality) -> np.ndarray:
        """(n_init + used, k) rationality vectors for the first ``used = self.used(n_extra)`` extra demonstrations.

        The features answered "no" get rationality 0 in every row.
        """
        k, n_extra = len(names), self.used(n_extra)
        if self.method == "ASQ-Unweighted":
            return np.tile(levels.uniform(k), (n_init + n_extra, 1))
        init = levels.initial(feature_mask(names, self.asked(names, n_extra)))
        extra = [init if r is None else levels.targeted(feature_mask(names, r)) for r in self.requests[:n_extra]]
        betas = np.array([init] * n_init + extra).reshape(n_init + n_extra, k)
        if self.irrelevant:
            betas[:, feature_mask(names, self.irrelevant)] = 0.0
        return betas


def make_plan(
    method: str,
    names: Sequence[str],
    detected: Sequence[str],
    truth: Sequence[str],
    n_extra: int,
    rng: np.random.Generator,
    answers: Mapping[str, bool] | None = None,
) -> Plan:
    """Decide the requests of ``method`` for ``n_extra`` extra demonstrations.

    Parameters
    ----------
    detected: the detector's MAP set (used by ASQ, ASQ-Unweighted and ASQ-AskFirst).
    truth: the truly underspecified features (Oracle; its size N for the random baselines).
    rng: randomness of the random baselines.
    answers: ASQ-AskFirst only: the person's answer to "does it matter?" for each detected feature
        (``True``: yes); see :meth:`asqrl.demonstrators.SimulatedHuman.answer`.
    """
    if method not in ALL_METHODS:
        raise AsqError(f"unknown method {method!r}; choose from {', '.join(ALL_METHODS)}")

    def ordered(chosen: Sequence[str]) -> tuple[str, ...]:
        return tuple(n for n in names if n in set(chosen))

    def random_set() -> tuple[str, ...]:
        return ordered(rng.choice(np.asarray(names, dtype=object), size=len(truth), replace=False))

    if method == ASK_FIRST:
        questions = ordered(detected)
        missing = [f for f in questions if answers is None or f not in answers]
        if missing:
            raise AsqError(f"{ASK_FIRST} needs an answer for every detected feature; none for {', '.join(missing)}")
        yes = tuple(f for f in questions if answers[f])
        no = tuple(f for f in questions if not answers[f])
        return Plan(method, (yes,) * n_extra if yes else (), yes, questions, no)
    if method in ("ASQ", "ASQ-Unweighted"):
        fixed = ordered(detected)
        return Plan(method, (fixed or None,) * n_extra, fixed)
    if method == "Oracle":
        return Plan(method, (ordered(truth) or None,) * n_extra, ordered(truth))
    if method == "Random-Feat":
        chosen = random_set()
        return Plan(method, (chosen or None,) * n_extra, chosen)
    return Plan(method, tuple(random_set() or None for _ in range(n_extra)), None)


def parse_methods(text: str) -> tuple[str, ...]:
    """The methods of a ``--methods`` value: names separated by commas, in the order given; a value that
    starts with ``+`` adds its names to the five of :data:`METHODS` (``+ASQ-AskFirst``: all six).

    >>> parse_methods("+ASQ-AskFirst")[-2:]
    ('Oracle', 'ASQ-AskFirst')
    >>> parse_methods("ASQ, Oracle")
    ('ASQ', 'Oracle')
    """
    text = text.strip()
    added = text.startswith("+")
    names = tuple(n.strip() for n in text.lstrip("+").split(",") if n.strip())
    unknown = [n for n in names if n not in ALL_METHODS]
    if unknown:
        raise AsqError(f"unknown method {', '.join(map(repr, unknown))}; choose from {', '.join(ALL_METHODS)}")
    chosen = (*METHODS, *names) if added else names
    if not chosen:
        raise AsqError("--methods names no method")
    repeated = sorted({n for n in chosen if chosen.count(n) > 1})
    if repeated:
        raise AsqError(f"method {', '.join(map(repr, repeated))} named twice in --methods")
    return chosen
