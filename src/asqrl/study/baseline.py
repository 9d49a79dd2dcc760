"""The robot's reward before a participant teaches it: each task's initial demonstrations and what is learned
from them, in one place for the server, the simulated participants, the analysis and the power analysis.

Every task starts from ``protocol.initial_demonstrations`` demonstrations of a simulated person who neglects
the task's feature (Boltzmann, β_ref on every other feature, among the pool's training trajectories). The
robot's current reward is plain MaxEnt IRL on them, every feature weighted alike; under Rollout a participant
sees the pool's best trajectory under it.

The analysis can measure a participant's improvement against either of two baselines
(``asq study analyze --baseline``):

* ``served``: the reward the server learned and held while the study ran. Its initial demonstrations are
  drawn with the study file's ``seed``, and MaxEnt's sample set is the whole training split. This is exactly
  the reward whose best trajectory Rollout showed. The server records it in its database (:func:`record`),
  and ``asq study export`` writes it as ``served.json``.
* ``resampled``: fresh initial demonstrations for every learning repeat, so the result averages over which
  initial demonstrations the robot happened to get.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AsqError
from .protocol import Protocol, Task

RECORD_VERSION = 1


def initial_demonstrations(protocol: Protocol, env, pool, task: Task, rng: np.random.Generator) -> np.ndarray:
    """Pool rows of one draw of ``task``'s initial demonstrations: a simulated person who neglects its feature."""
    from ..demonstrators import SimulatedHuman

    human = SimulatedHuman(pool, env.theta_star, neglected=(task.underspecified,), beta=env.beta_ref)
    return human.demonstrate(protocol.initial_demonstrations, rng=rng)


def served_rng(protocol: Protocol) -> np.random.Generator:
    """The stream the server draws a task's initial demonstrations from: the study file's seed, afresh for each
    task (each task neglects its own feature, so the draws differ)."""
    return np.random.default_rng(protocol.seed)


@dataclass(frozen=True)
class Served:
    """One task's reward as the server held it."""

    task: str
    underspecified: str
    rows: np.ndarray  # pool rows of the initial demonstrations
    theta: np.ndarray  # the learned reward's weights, in the pool's feature order
    normalised: float  # its normalised top-20 reward on the test split (the baseline of an improvement)


def served_reward(protocol: Protocol, env, pool, task: Task) -> Served:
    """Learn ``task``'s reward as the server does: plain MaxEnt IRL on the served initial demonstrations, the
    whole training split as the sample set."""
    from ..evaluation import normalized_reward
    from ..irl import WeightedMaxEntIRL

    rows = initial_demonstrations(protocol, env, pool, task, served_rng(protocol))
    theta = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit(pool.phi_all[rows], np.ones(pool.k),
                                                                pool.phi("train")).theta_
    return Served(task.name, task.underspecified, np.asarray(rows), theta,
                  normalized_reward(theta, pool.phi("test"), env.theta_star))


def pool_identity(pool) -> dict:
    """What identifies a pool: its fingerprint (features and split), its size, and its start-goal pairs."""
    pairs = int(len(np.unique(pool.info["pair"]))) if "pair" in pool.info else None
    return {"fingerprint": pool.fingerprint(), "trajectories": len(pool), "pairs": pairs}


def record(protocol: Protocol, env, pool, served: list[Served]) -> dict:
    """The served rewards and everything they were learned from, as JSON-ready data."""
    return {"version": RECORD_VERSION, "environment": protocol.environment, "pool": pool_identity(pool),
            "seed": protocol.seed, "initial_demonstrations": protocol.initial_demonstrations,
            "beta_ref": float(env.beta_ref), "learner": {"n_iter": int(env.n_iter), "lr": float(env.lr)},
            "sample_set": {"split": "train", "trajectories": int(len(pool.indices("train")))},
            "features": list(pool.names),
            "tasks": {s.task: {"underspecified": s.underspecified, "initial_rows": s.rows.tolist(),
                               "theta": s.theta.tolist(), "normalised_reward": s.normalised} for s in served}}


def from_record(data: dict, pool, where: str) -> dict[str, Served]:
    """The served rewards of a :func:`record`, checked against ``pool``; a pool that differs from the one the
    server used is refused in one line that says which option fixes it."""
    try:
        if data.get("version") != RECORD_VERSION:
            raise AsqError(f"{where} is of another version ({data.get('version')!r}); export the study again")
        used, ours = data["pool"], pool_identity(pool)
        if used["fingerprint"] != ours["fingerprint"]:
            fix = f"--pairs {used['pairs']}" if used.get("pairs") else "the study server's --pairs"
            raise AsqError(f"{where} was learned on another pool: {used['trajectories']} trajectories "
                           f"({used.get('pairs')} start-goal pairs), not this one of {ours['trajectories']} "
                           f"({ours['pairs']} pairs): give {fix}, or --baseline resampled")
        if list(data["features"]) != list(pool.names):
            raise AsqError(f"{where} has the features {', '.join(data['features'])}, not {', '.join(pool.names)}")
        return {name: Served(name, t["underspecified"], np.asarray(t["initial_rows"], dtype=int),
                             np.asarray(t["theta"], dtype=float), float(t["normalised_reward"]))
                for name, t in data["tasks"].items()}
    except AsqError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise AsqError(f"{where} is not a record of served rewards ({exc})") from None
