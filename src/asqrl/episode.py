"""One whole teaching episode with a simulated human: the `asq demo` story as data.

The human neglects some features; the robot reads the variances of the initial
demonstrations, says what it is unsure about, receives targeted demonstrations
and learns the reward with ASQ's weighting, before and after asking.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .demonstrators import SimulatedHuman
from .detection import Detection, Prior, detect
from .envs.base import Environment
from .evaluation import normalized_reward
from .irl import WeightedMaxEntIRL
from .methods import make_plan
from .pool import TrajectoryPool
from .query import Query, explanation, make_query
from .reference import ReferenceDistributions
from .weighting import Rationality


@dataclass
class EpisodeReport:
    """What happened in one episode (all indices are pool rows)."""

    neglected: tuple[str, ...]
    initial: np.ndarray
    detection: Detection
    query: Query | None
    explanation: str
    extra: np.ndarray
    theta_before: np.ndarray
    theta_after: np.ndarray
    reward_before: float
    reward_after: float
    reward_best: float


def teach(
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    neglected: Sequence[str],
    levels: Rationality,
    rng: np.random.Generator,
    n_init: int = 10,
    n_extra: int = 5,
    prior: Prior | None = None,
) -> EpisodeReport:
    """Run ASQ once: initial demonstrations, detection, question, answers, learning."""
    human = SimulatedHuman(pool, env.theta_star, neglected=neglected, beta=env.beta_ref)
    initial = human.demonstrate(n_init, rng=rng)
    detection = detect(pool.phi_all[initial], references, prior)
    query = make_query(detection.underspecified, pool.features, env.task)
    extra = human.demonstrate(n_extra, query.features if query else None, rng=rng, exclude=initial)
    plan = make_plan("ASQ", pool.names, detection.underspecified, neglected, n_extra, rng)
    irl = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr)
    sample = pool.phi("train")
    demos = pool.phi_all[np.concatenate([initial, extra])]
    before, after = irl.fit_many([
        (pool.phi_all[initial], plan.rationalities(pool.names, n_init, 0, levels)),
        (demos, plan.rationalities(pool.names, n_init, n_extra, levels)),
    ], sample).theta
    test = pool.phi("test")
    return EpisodeReport(
        tuple(neglected), initial, detection, query, explanation(query), extra, before, after,
        normalized_reward(before, test, env.theta_star), normalized_reward(after, test, env.theta_star),
        normalized_reward(env.theta_star, test, env.theta_star),
    )
