"""One teaching episode with a simulated human, the unit of every experiment and of ``asq demo``.

An episode is a (condition, seed): a simulated person who neglects the
condition's features gives ``n_init`` initial demonstrations, the detector reads
their variances, and each method asks for up to ``n_extra`` more. The reward is
learned after 0, 1, …, ``n_extra`` extra demonstrations (all of an episode's runs in
one batch, :meth:`WeightedMaxEntIRL.fit_many`) and scored by the normalised top-k
reward on the evaluation split.

Random streams are derived from the seed and the condition, never shared in
sequence: the initial demonstrations come from one stream and the answers to
extra requests from another (restarted for every method, so two methods that ask
the same questions get the same answers), and each method's own random choices
(the random baselines' requests) come from a stream of (seed, condition, method).
So running one method alone gives exactly its rows of a run with all five.
ASQ-AskFirst's yes/no answers come from a stream of their own (:func:`answer_stream`),
drawn only when that method runs, so adding it changes no other method's rows.

This module knows nothing of environments: it takes the pool, the references,
the person's true weights and rationality, the rationality levels and the learner.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .artefacts import artefact_key
from .joint import JointReferences
from .demonstrators import SimulatedHuman
from .errors import AsqError
from .detection import Detection, Prior, detect
from .evaluation import TOP_K, normalized_reward, normalized_rewards
from .features import join_names
from .irl import WeightedMaxEntIRL
from .methods import ASK_FIRST, METHODS, Plan, make_plan
from .pool import TrajectoryPool
from .query import Query, explanation, make_query
from .reference import ReferenceDistributions
from .weighting import Rationality

#: The methods whose questions come from the detector (the others use the truth or chance).
USES_DETECTOR = ("ASQ", "ASQ-Unweighted", ASK_FIRST)
#: Part of every episode's key: bump it when the episode code changes what an episode gives, so that
#: stored episodes and tunings made by older code are not reused.
EPISODE_VERSION = 2  # 2: the float32 engine's padded product (θ moves by about 1e-7) and the learner's samples


@dataclass(frozen=True)
class EpisodeConfig:
    """Settings shared by all episodes of a sweep."""

    n_init: int = 10
    n_extra: int = 5
    top_k: int = TOP_K
    split: str = "test"
    methods: tuple[str, ...] = METHODS
    eval_points: tuple[int, ...] | None = None  # which numbers of extra demonstrations to learn at (None: all)

    def points(self) -> tuple[int, ...]:
        return tuple(range(self.n_extra + 1)) if self.eval_points is None else self.eval_points


def _code(text: str) -> int:
    return zlib.crc32(text.encode())


def demonstration_streams(seed: int, condition: Sequence[str]) -> tuple[np.random.Generator, np.random.Generator]:
    """Generators for the initial demonstrations and for the answers to extra requests."""
    children = np.random.SeedSequence([seed, _code(join_names(condition))]).spawn(2)
    return np.random.default_rng(children[0]), np.random.default_rng(children[1])


def answer_stream(seed: int, condition: Sequence[str]) -> np.random.Generator:
    """The generator of the simulated person's yes/no answers (ASQ-AskFirst's questions) in one episode."""
    # four words, where a method's stream has three: no method name can make it collide with this one
    return np.random.default_rng(np.random.SeedSequence([seed, _code(join_names(condition)), _code("answers"), 1]))


def method_stream(seed: int, condition: Sequence[str], method: str) -> np.random.Generator:
    """The generator of one method's own random choices in one episode."""
    return np.random.default_rng(np.random.SeedSequence([seed, _code(join_names(condition)), _code(method)]))


@dataclass(frozen=True)
class Run:
    """One IRL run of an episode: which method, after how many extra demonstrations, believing what."""

    method: str
    n_extra: int
    asked: tuple[str, ...]  # the features the method treats as underspecified at this point


@dataclass
class EpisodeRuns:
    """An episode up to the learning: the demonstrations and one IRL problem per run."""

    condition: tuple[str, ...]
    seed: int
    detection: Detection
    initial: np.ndarray  # pool rows of the initial demonstrations
    plans: dict[str, Plan]
    extra: dict[str, np.ndarray]  # pool rows of each method's extra demonstrations, in order
    runs: list[Run]
    problems: list[tuple[np.ndarray, np.ndarray]]  # (demo_phi, demo_beta) per run


@dataclass
class EpisodeResult:
    """A learned episode: every run's θ and normalised reward."""

    episode: EpisodeRuns
    theta: np.ndarray  # (runs, k)
    reward: np.ndarray  # (runs,)

    def detected(self, method: str) -> tuple[str, ...] | None:
        """The detector's MAP set if ``method`` acts on it, else ``None``."""
        return self.episode.detection.underspecified if method in USES_DETECTOR else None


@dataclass(frozen=True)
class Episodes:
    """Everything a family of teaching episodes shares; one episode is :meth:`run` (condition, seed).

    Parameters
    ----------
    pool: the candidate trajectories (demonstrations come from its training split).
    references: fitted reference distributions of the analysed features.
    theta_star: the simulated person's true weights.
    beta: the person's rationality on the features they attend to.
    levels: β_high/β_low of the weighting rule.
    irl: the learner (its Adam settings).
    config: numbers of demonstrations, methods, evaluation split.
    prior: P(φ_hyp) over the analysed features (uniform when ``None``).
    answer_error: the probability that the person answers a yes/no question wrongly (ASQ-AskFirst's
        "does it matter?"); part of :meth:`key` only when ASQ-AskFirst is among the methods, since only it asks.
    """

    pool: TrajectoryPool
    references: ReferenceDistributions
    theta_star: np.ndarray
    beta: float
    levels: Rationality
    irl: WeightedMaxEntIRL
    config: EpisodeConfig = EpisodeConfig()
    prior: Prior | None = None
    joint: JointReferences | None = None  # given: the joint detector (asqrl.joint) instead of the paper's
    answer_error: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.answer_error) and 0.0 <= self.answer_error <= 1.0):
            raise AsqError(f"the answer error rate must be a probability in [0, 1], got {self.answer_error}")

    def key(self) -> str:
        """Content hash of everything that decides an episode's results but its (condition, seed)."""
        parts = ("episodes", EPISODE_VERSION, self.pool.fingerprint(), self.references.key(), self.theta_star,
                 float(self.beta), self.levels, self.irl, self.config, self.prior)
        asks = ("answer_error", float(self.answer_error)) if ASK_FIRST in self.config.methods else ()
        return artefact_key(*parts, *(("joint", self.joint.key()) if self.joint is not None else ()), *asks)

    def plan(self, condition: Sequence[str], seed: int) -> EpisodeRuns:
        """Demonstrate, detect and ask for every method: everything but the learning."""
        condition = tuple(condition)
        config, pool = self.config, self.pool
        rng_init, rng_extra = demonstration_streams(seed, condition)
        human = SimulatedHuman(pool, self.theta_star, neglected=condition, beta=self.beta)
        initial = human.demonstrate(config.n_init, rng=rng_init)
        detection = detect(pool.phi_all[initial], self.references, self.prior, names=pool.names, joint=self.joint)
        answers = rng_extra.bit_generator.state
        said = (human.answer(detection.underspecified, answer_stream(seed, condition), self.answer_error)
                if ASK_FIRST in config.methods else None)  # "does it matter?", only when a method asks it
        plans, extra, runs, problems = {}, {}, [], []
        for method in config.methods:
            plan = make_plan(method, pool.names, detection.underspecified, condition, config.n_extra,
                             method_stream(seed, condition, method), said if method == ASK_FIRST else None)
            rng_extra.bit_generator.state = answers
            given = list(initial)
            for request in plan.requests:
                given.extend(human.demonstrate(1, request, rng=rng_extra, exclude_rows=np.asarray(given)))
            plans[method], extra[method] = plan, np.asarray(given[config.n_init:], dtype=int)
            for n in config.points():
                runs.append(Run(method, n, plan.asked(pool.names, n)))
                problems.append((pool.phi_all[given[: config.n_init + plan.used(n)]],
                                 plan.rationalities(pool.names, config.n_init, n, self.levels)))
        return EpisodeRuns(condition, seed, detection, initial, plans, extra, runs, problems)

    def run(self, condition: Sequence[str], seed: int) -> EpisodeResult:
        """Plan the episode, learn all its runs in one batch, score each on the evaluation split."""
        episode = self.plan(condition, seed)
        theta = self.irl.fit_many(episode.problems, self.pool.phi("train")).theta
        phi = self.pool.phi(self.config.split)
        reward = normalized_rewards(theta, phi, self.theta_star, self.config.top_k)
        return EpisodeResult(episode, theta, reward)


def run_together(episodes: Sequence[tuple[Episodes, Sequence[str], int]]) -> list[EpisodeResult]:
    """:meth:`Episodes.run` for many (family, condition, seed) episodes whose families share the pool and the
    learner, with all their runs learned in one batch (so identical runs, across episodes too, are learned once).

    Each result equals the episode's :meth:`Episodes.run` up to the rounding of the batch (its θ, not its
    rows: the tests compare the rows).
    """
    if not episodes:
        return []
    first = episodes[0][0]
    if any(e.pool is not first.pool or e.irl != first.irl for e, _, _ in episodes):
        raise ValueError("run_together needs episodes that share the pool and the learner")
    plans = [e.plan(condition, seed) for e, condition, seed in episodes]
    theta = first.irl.fit_many([p for plan in plans for p in plan.problems], first.pool.phi("train")).theta
    results, start = [], 0
    for (e, _, _), plan in zip(episodes, plans):
        mine, start = theta[start:start + len(plan.problems)], start + len(plan.problems)
        phi = e.pool.phi(e.config.split)
        reward = normalized_rewards(mine, phi, e.theta_star, e.config.top_k)
        results.append(EpisodeResult(plan, mine, reward))
    return results


@dataclass
class EpisodeReport:
    """What ASQ did in one episode, for people (``asq demo``); indices are pool rows.

    ``reward_uniform_*`` is the uniform learner (ASQ-Unweighted: the same
    demonstrations, β_high on every feature of every one), so the story can show
    what the weighting adds to the asking.
    """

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
    reward_uniform_before: float
    reward_uniform_after: float


def teach(episodes: Episodes, neglected: Sequence[str], seed: int, task: str) -> EpisodeReport:
    """Run ASQ and the uniform learner on one episode and tell its story: detection, question, answers,
    reward before and after.

    The same episode code as the experiments, so the numbers equal the ASQ and
    ASQ-Unweighted rows of an experiment's episode with the same condition and seed.
    """
    n_extra = episodes.config.n_extra
    pair = replace(episodes, config=replace(episodes.config, methods=("ASQ", "ASQ-Unweighted"),
                                            eval_points=(0, n_extra)))
    result = pair.run(neglected, seed)  # runs: ASQ at 0 and n_extra, then ASQ-Unweighted at 0 and n_extra
    ep, reward = result.episode, [float(r) for r in result.reward]
    query = make_query(ep.detection.underspecified, episodes.pool.features, task)
    phi = episodes.pool.phi(episodes.config.split)
    best = normalized_reward(episodes.theta_star, phi, episodes.theta_star, episodes.config.top_k)
    return EpisodeReport(ep.condition, ep.initial, ep.detection, query, explanation(query), ep.extra["ASQ"],
                         result.theta[0], result.theta[1], reward[0], reward[1], best, reward[2], reward[3])
