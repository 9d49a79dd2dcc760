"""``asq demo``: one ASQ teaching episode on a built-in environment, with what it needs prepared.

The pool, the references (filtered by relevance where the setting has
distractors) and the tuned β come from the same code as the experiments and are
kept in the cache folder; the episode is :func:`asqrl.episode.teach`, so its
numbers equal ASQ's rows of the experiments' episode with the same condition and seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..envs.base import Environment, get_environment
from ..episode import EpisodeConfig, EpisodeReport, Episodes, teach
from ..features import feature_mask
from ..pool import TrajectoryPool
from ..weighting import Rationality
from .experiment import prepare_setting
from .results import RowLabels
from .runner import environment_episodes
from .tuning import tuned_rationality


@dataclass
class Demo:
    """What ``asq demo`` shows: the environment, its pool, the tuned levels and the episode."""

    env: Environment
    pool: TrajectoryPool
    levels: Rationality
    report: EpisodeReport


def choose_neglected(env: Environment, neglect: Sequence[str] | None, seed: int) -> tuple[str, ...]:
    """The features the simulated person neglects: ``neglect`` (checked), else one task feature at random."""
    if neglect:
        feature_mask(env.names, neglect)  # names an unknown feature in the error
        return tuple(n for n in env.names if n in set(neglect))
    singles = [c[0] for c in env.conditions()]
    return (str(np.random.default_rng(seed).choice(singles)),)


def demo_episodes(
    env_name: str | Environment = "grid",
    n_init: int = 10,
    n_extra: int = 5,
    options: dict | None = None,
    progress: bool = False,
    detector: str = "independent",
) -> tuple[Environment, Episodes]:
    """The environment (``env_name``: by its name, or one already made) and its episodes at the tuned β: pool,
    references and β prepared or reused from the cache."""
    env = get_environment(env_name, **(options or {})) if isinstance(env_name, str) else env_name
    setting = prepare_setting(env, None, n_init, progress, detector)
    config = EpisodeConfig(n_init=n_init, n_extra=n_extra)
    template = environment_episodes(env, setting.pool, setting.references, Rationality(), config, setting.prior,
                                    setting.joint)
    labels = RowLabels(env.name, "demo", setting.relevance_source)
    levels, _ = tuned_rationality(template, env.conditions(), None, labels, progress=progress,
                                  quick=env.quick_demo_tuning)
    return env, replace(template, levels=levels)


def run_demo(
    env_name: str = "grid",
    neglect: Sequence[str] | None = None,
    seed: int = 0,
    n_init: int = 10,
    n_extra: int = 5,
    options: dict | None = None,
    progress: bool = False,
    detector: str = "independent",
) -> Demo:
    """Prepare (or reuse from the cache) pool, references and β, then run one episode of ASQ and the uniform learner."""
    env = get_environment(env_name, **(options or {}))
    neglected = choose_neglected(env, neglect, seed)  # an unknown feature is said before the minutes of preparing
    env, episodes = demo_episodes(env, n_init, n_extra, options, progress, detector)
    report = teach(episodes, neglected, seed, env.task)
    return Demo(env, episodes.pool, episodes.levels, report)
