"""Run teaching episodes with a simulated human and score every method.

One *episode* is a (condition, seed): the simulated human gives ``n_init``
initial demonstrations neglecting the condition's features, the detector reads
them, and each method asks for up to ``n_extra`` more. IRL is run after
0, 1, …, n_extra extra demonstrations and each learned reward is scored by the
normalised top-k reward on the evaluation split.

Random streams are derived from (seed, condition): the initial demonstrations
are shared by every method, and the extra demonstrations use one stream for all
methods, so two methods that ask the same questions get the same answers.
"""

from __future__ import annotations

import csv
import multiprocessing
import multiprocessing.connection
import pickle
import signal
import traceback
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..demonstrators import SimulatedHuman
from ..detection import Detection, Prior, detect
from ..envs.base import Environment
from ..errors import AsqError
from ..evaluation import TOP_K, normalized_reward
from ..features import join_names
from ..files import atomic_write
from ..irl import WeightedMaxEntIRL
from ..methods import METHODS, make_plan
from ..pool import TrajectoryPool
from ..reference import ReferenceDistributions
from ..weighting import Rationality
from .store import EpisodeStore

COLUMNS = ("env", "setting", "underspecified", "method", "n_extra", "seed", "normalized_reward", "detected")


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


def streams(seed: int, condition: Sequence[str]) -> tuple[np.random.Generator, ...]:
    """Independent generators for (initial demos, extra demos, random baselines)."""
    key = zlib.crc32(join_names(condition).encode())
    children = np.random.SeedSequence([seed, key]).spawn(3)
    return tuple(np.random.default_rng(c) for c in children)


@dataclass
class EpisodeRuns:
    """The IRL problems of one episode: one (demo_phi, demo_beta) per (method, n_extra), before learning."""

    detection: Detection
    problems: list[tuple[np.ndarray, np.ndarray]]
    labels: list[tuple[str, int, str]]  # (method, n_extra, features treated as underspecified)


def episode_runs(
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    condition: Sequence[str],
    seed: int,
    levels: Rationality,
    config: EpisodeConfig = EpisodeConfig(),
    prior: Prior | None = None,
) -> EpisodeRuns:
    """Demonstrate, detect and ask for every method of ``config``; everything but the learning."""
    rng_init, rng_extra, rng_random = streams(seed, condition)
    human = SimulatedHuman(pool, env.theta_star, neglected=condition, beta=env.beta_ref)
    init = human.demonstrate(config.n_init, rng=rng_init)
    detection = detect(pool.phi_all[init], references, prior, names=pool.names)
    extra_state = rng_extra.bit_generator.state
    problems, labels = [], []
    for method in config.methods:
        plan = make_plan(method, pool.names, detection.underspecified, condition, config.n_extra, rng_random)
        rng_extra.bit_generator.state = extra_state
        given = list(init)
        for request in plan.requests:
            given.extend(human.demonstrate(1, request, rng=rng_extra, exclude=np.asarray(given)))
        for n in config.points():
            problems.append((pool.phi_all[given[: config.n_init + n]],
                             plan.rationalities(pool.names, config.n_init, n, levels)))
            labels.append((method, n, join_names(plan.asked(pool.names, n))))
    return EpisodeRuns(detection, problems, labels)


def run_episode(
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    condition: Sequence[str],
    seed: int,
    levels: Rationality,
    config: EpisodeConfig = EpisodeConfig(),
    prior: Prior | None = None,
    setting: str = "",
    relevance_source: str | None = None,
) -> tuple[list[dict], Detection]:
    """Run every method of ``config`` on one (condition, seed); returns result rows and the detection.

    All IRL runs of the episode are learned in one batch (:meth:`WeightedMaxEntIRL.fit_many`).
    ``references`` may analyse only some of the pool's features (the relevant ones);
    ``relevance_source`` is recorded in every row when relevance filtering was used.
    """
    runs = episode_runs(env, pool, references, condition, seed, levels, config, prior)
    thetas = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit_many(runs.problems, pool.phi("train")).theta
    eval_phi = pool.phi(config.split)
    rows = [{
        "env": env.name,
        "setting": setting or f"{pool.k}-feature",
        "underspecified": join_names(condition),
        "method": method,
        "n_extra": n,
        "seed": seed,
        "normalized_reward": normalized_reward(theta, eval_phi, env.theta_star, config.top_k),
        "detected": asked,
        **({"relevance_source": relevance_source} if relevance_source else {}),
    } for (method, n, asked), theta in zip(runs.labels, thetas)]
    return rows, runs.detection


_SHARED: tuple | None = None  # what forked workers inherit (the pool is large: never pickled)


def _episode_in_worker(task: tuple[tuple[str, ...], int]) -> tuple[tuple[str, ...], int, list[dict]]:
    condition, seed = task
    rows, _ = run_episode(*_SHARED[:3], condition, seed, *_SHARED[3:])
    return condition, seed, rows


EXECUTORS = ("local", "ray")


def _run_on_ray(shared: tuple, todo: list, jobs: int):
    """Yield (condition, seed, rows) as Ray finishes the episodes."""
    try:
        import ray
    except ImportError:
        raise AsqError("the ray executor needs Ray: pip install 'asqrl[ray]'") from None
    if not ray.is_initialized():
        ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)

    @ray.remote
    def episode(context, condition, seed):
        rows, _ = run_episode(*context[:3], condition, seed, *context[3:])
        return condition, seed, rows

    context = ray.put(shared)  # the pool goes to the object store once, not once per episode
    pending = [episode.remote(context, c, s) for c, s in todo]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        yield ray.get(ready[0])


def _ignore_interrupts() -> None:
    """Workers leave Ctrl-C to the parent, which stops them and reports once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class WorkerTraceback(Exception):
    """The traceback of an error raised in a worker process, attached as the re-raised error's cause."""


def _portable(exc: Exception) -> Exception:
    """``exc`` if it survives pickling, else a RuntimeError with the same message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _worker_loop(conn) -> None:
    """A forked worker: run the episodes sent down ``conn`` until it sends ``None`` or goes away."""
    _ignore_interrupts()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if task is None:
            return
        try:
            conn.send(("ok", _episode_in_worker(task), None))
        except Exception as exc:  # reported by the parent, which stops the sweep
            conn.send(("error", _portable(exc), traceback.format_exc()))


def _died() -> AsqError:
    return AsqError("a worker process died (out of memory?); run the same command again to resume")


def _run_forked(todo: list, jobs: int):
    """Yield (condition, seed, rows) from ``jobs`` forked workers as they finish episodes.

    Each worker has its own pipe and gets one episode at a time, so there is no
    shared queue or lock to leave behind: however the sweep stops (Ctrl-C, an
    error, a worker killed), the workers are killed and joined before this returns.
    An error in a worker is raised here with the worker's traceback as its cause.
    """
    context = multiprocessing.get_context("fork")
    workers = []
    try:
        for _ in range(min(jobs, len(todo))):
            parent_end, child_end = context.Pipe()
            process = context.Process(target=_worker_loop, args=(child_end,), daemon=True)
            process.start()
            child_end.close()
            workers.append((process, parent_end))
        pending = list(reversed(todo))
        busy = set()

        def give(conn, task) -> None:
            try:
                conn.send(task)
            except OSError:
                raise _died() from None

        for _, conn in workers:
            give(conn, pending.pop())
            busy.add(conn)
        while busy:
            for conn in multiprocessing.connection.wait(list(busy)):
                try:
                    status, payload, remote = conn.recv()
                except (EOFError, OSError):
                    raise _died() from None
                if status == "error":
                    raise payload from WorkerTraceback(remote)
                if pending:
                    give(conn, pending.pop())
                else:
                    give(conn, None)
                    busy.discard(conn)
                yield payload
    finally:
        for process, conn in workers:
            if process.is_alive():
                process.kill()
            process.join()
            conn.close()


def episode_name(setting: str, condition: Sequence[str], seed: int) -> str:
    return f"{setting}-{join_names(condition) or 'none'}-seed{seed}"


def run_sweep(
    env: Environment,
    pool: TrajectoryPool,
    references: ReferenceDistributions,
    conditions: Iterable[Sequence[str]],
    seeds: Iterable[int],
    levels: Rationality,
    config: EpisodeConfig = EpisodeConfig(),
    prior: Prior | None = None,
    setting: str = "",
    on_episode: Callable[[], None] | None = None,
    relevance_source: str | None = None,
    jobs: int = 1,
    store: EpisodeStore | None = None,
    executor: str = "local",
) -> list[dict]:
    """Every (condition, seed) episode, rows in condition-then-seed order whatever ``jobs`` is.

    ``executor`` "local" runs episodes in ``jobs`` forked worker processes (one
    process when ``jobs`` is 1); "ray" sends them to Ray (a local instance with
    ``jobs`` CPUs unless one is already connected, e.g. a cluster via
    ``ray.init(address=...)``). Every episode draws its randomness from
    (seed, condition) alone, so the rows are identical for any executor and ``jobs``. With a ``store`` each finished episode is saved at
    once and episodes already saved are read back instead of run again.
    ``on_episode`` is called after each episode (progress bars).
    """
    global _SHARED
    conditions = [tuple(c) for c in conditions]
    seeds = list(seeds)
    done: dict[tuple[tuple[str, ...], int], list[dict]] = {}
    todo = []
    for condition in conditions:
        for seed in seeds:
            saved = store.load(episode_name(setting, condition, seed)) if store is not None else None
            if saved is not None:
                done[condition, seed] = saved
                if on_episode is not None:
                    on_episode()
            else:
                todo.append((condition, seed))

    def finished(condition, seed, rows) -> None:
        done[condition, seed] = rows
        if store is not None:
            store.save(episode_name(setting, condition, seed), rows)
        if on_episode is not None:
            on_episode()

    if executor not in EXECUTORS:
        raise AsqError(f"unknown executor {executor!r}; choose {' or '.join(EXECUTORS)}")
    _SHARED = (env, pool, references, levels, config, prior, setting, relevance_source)
    try:
        if executor == "ray" and todo:
            for condition, seed, rows in _run_on_ray(_SHARED, todo, jobs):
                finished(condition, seed, rows)
        elif jobs > 1 and len(todo) > 1:
            for condition, seed, rows in _run_forked(todo, jobs):
                finished(condition, seed, rows)
        else:
            for task in todo:
                finished(*_episode_in_worker(task))
    finally:
        _SHARED = None
    return [row for condition in conditions for seed in seeds for row in done[condition, seed]]


def write_results(path, rows: Sequence[dict]) -> None:
    """Write result rows as the tidy ``results.csv`` (atomically); ``relevance_source`` is added when present."""

    extra = [c for c in ("relevance_source",) if any(c in r for r in rows)]

    def write(handle) -> None:
        writer = csv.DictWriter(handle, fieldnames=[*COLUMNS, *extra], extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for r in rows:
            writer.writerow({**r, "normalized_reward": f"{r['normalized_reward']:.10g}"})

    atomic_write(path, write)
