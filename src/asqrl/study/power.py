"""How many participants does a replication need? Simulated whole studies, analysed as the paper did.

For each number of participants N, ``simulations`` studies are simulated in
process (no server): participant i gets the protocol's i-th balanced order and
behaves as :mod:`asqrl.study.simulate`'s model says (attention by condition,
uniform targets, Boltzmann demonstrations among the pool's training trajectories,
never one twice); each demonstration is its pool trajectory's features, which is
what the server records for a simulated participant. Each study is analysed as
:mod:`asqrl.study.analysis` does: reward improvement under the paper's weighting
rule (fresh initial demonstrations per study, one learning repeat, the median over
repeats is left to the real analysis), averaged over the experimental tasks, then
the LMM's F-test for condition. The power is the fraction of studies with
p < α, with its Monte Carlo standard error √(p(1−p)/S).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AsqError
from .analysis import SAMPLE_SET, _lmm, _mean_over_tasks, improvements
from .baseline import initial_demonstrations
from .simulate import Model, attention, choose_demonstration


def simulate_cells(protocol, model: Model, env, pool, n: int, study: int, rng) -> dict:
    """The cells of one simulated study: ``(study, participant, condition, position, task) → (own φ, initial key,
    feature)``; the initial key is ``(study, task)``."""
    names = list(pool.names)
    targets = np.asarray(pool.info["target"])
    train = set(pool.indices("train").tolist())
    tasks = [t for t in protocol.tasks if not t.practice]
    cells = {}
    for i in range(n):
        given: list[int] = []
        for position, condition in enumerate(protocol.order_for(i), start=1):
            for task in protocol.tasks:
                focus = attention(protocol, condition, task.name, model, names, rng)
                target = str(rng.choice(protocol.targets))
                rows = []
                for _ in range(protocol.demonstrations_per_task):
                    rows.append(choose_demonstration(env, pool, names, targets, train, given, focus, target, model,
                                                     rng))
                    given.append(rows[-1])
                if task in tasks:
                    cells[(study, i + 1, condition, position, task.name)] = (pool.phi_all[rows], (study, task.name),
                                                                             task.underspecified)
    return cells


@dataclass(frozen=True)
class Learner:
    """What the analysis needs of an environment, as plain data (it travels to worker processes and Ray)."""

    name: str
    theta_star: np.ndarray
    beta_ref: float
    n_iter: int
    lr: float

    @classmethod
    def of(cls, env) -> "Learner":
        return cls(env.name, np.asarray(env.theta_star, dtype=float), float(env.beta_ref), int(env.n_iter),
                   float(env.lr))


STUDIES_PER_TASK = 10  # simulated studies learned together in one batch (one task of the executor)


def _studies(context: tuple, task: tuple[int, int, int, int]) -> list[float | None]:
    """One task: simulate ``count`` studies of ``n`` participants, analyse each; their p-values (None: not fitted)."""
    protocol, model, learner, pool, sample_set = context
    n, first, count, seed = task
    rng = np.random.default_rng([seed, n, first])
    naming = set(protocol.naming_conditions)
    tasks = [t for t in protocol.tasks if not t.practice]
    batch, initial = {}, {}
    for s in range(first, first + count):
        batch.update(simulate_cells(protocol, model, learner, pool, n, s, rng))
        for t in tasks:
            initial[(s, t.name)] = initial_demonstrations(protocol, learner, pool, t, rng)
    train = pool.phi("train")
    samples = train[rng.choice(len(train), size=min(sample_set, len(train)), replace=False)]
    rule = {}
    for weights in ("asq", "uniform"):  # the paper's rule: weighted where the feature was named
        cells = {k: v for k, v in batch.items() if (k[2] in naming) == (weights == "asq")}
        if cells:
            inits = {k: initial[k] for k in {v[1] for v in cells.values()}}
            rule.update({k: v for (k, _), v in improvements(learner, pool, cells, inits, (weights,), samples).items()})
    out: list[float | None] = []
    for study in range(first, first + count):
        rows = [{"participant": k[1], "condition": k[2], "position": k[3], "rule": v}
                for k, v in rule.items() if k[0] == study]
        fit = _lmm(_mean_over_tasks(rows, "rule"), "rule", protocol.condition_names, "python")
        out.append(None if "error" in fit else float(fit["anova"]["p"]))
    return out


def power(protocol, model: Model, env, pool, participants: list[int], simulations: int = 200, alpha: float = 0.05,
          seed: int = 0, sample_set: int = SAMPLE_SET, progress: bool = False, executor=None) -> list[dict]:
    """Per N: the share of simulated studies whose condition effect on reward improvement has p < ``alpha``.

    The studies are cut into tasks of :data:`STUDIES_PER_TASK`, each with its own
    random stream, so the result does not depend on the executor or its workers.
    """
    from ..experiments.executors import Serial

    if simulations < 2 or not participants or min(participants) < 2:
        raise AsqError("power needs at least 2 simulations and at least 2 participants per study")
    if not [t for t in protocol.tasks if not t.practice]:
        raise AsqError("the study has no experimental task (every task is marked practice)")
    context = (protocol, model, Learner.of(env), pool, sample_set)
    tasks = [(n, first, min(STUDIES_PER_TASK, simulations - first), seed)
             for n in participants for first in range(0, simulations, STUDIES_PER_TASK)]
    results: dict[int, list[float | None]] = {n: [] for n in participants}
    from tqdm.auto import tqdm

    with tqdm(total=len(tasks) * 1, desc="simulated studies", unit="batch", disable=not progress) as bar:
        for index, pvalues in (executor or Serial()).map(_studies, context, tasks):
            results[tasks[index][0]].extend(pvalues)
            bar.update(1)
    out = []
    for n in participants:
        pvalues = [p for p in results[n] if p is not None]
        fitted = len(pvalues)
        share = sum(p < alpha for p in pvalues) / fitted if fitted else float("nan")
        out.append({"participants": n, "simulations": simulations, "fitted": fitted,
                    "failed": simulations - fitted, "power": share,
                    "mc_se": float(np.sqrt(share * (1 - share) / fitted)) if fitted else float("nan"),
                    "median_p": float(np.median(pvalues)) if pvalues else float("nan")})
    return out


def plot_power(rows: list[dict], path, alpha: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 3.4))
    n = [r["participants"] for r in rows]
    ax.errorbar(n, [r["power"] for r in rows], yerr=[1.96 * r["mc_se"] for r in rows], marker="o", capsize=3)
    ax.axhline(0.8, color="grey", ls="--", lw=0.8)
    ax.set_ylim(0, 1.02)
    ax.set_xticks(n)
    ax.set_xlabel("participants")
    ax.set_ylabel(f"power (p < {alpha:g})")
    ax.set_title("Detecting the condition effect on reward improvement")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
