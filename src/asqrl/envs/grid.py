"""GridRobot: navigate a 5×5 grid from a start to a goal, keeping away from an obstacle.

Each configuration places start, goal and obstacle on three distinct random
cells. A trajectory is 9 states (the start and 8 moves among N/S/E/W/stay that
stay inside the grid) drawn uniformly from all such paths that end at the goal:
the number of ways to reach the goal from each cell in r moves is counted once
per goal (a matrix power of the grid's adjacency), and every step picks a move
with probability proportional to the count of completions it leaves. Everything
is vectorised over trajectories; the whole pool takes well under a second.

Features (summed over the 9 states, larger is better):
``goal`` = −Σ_t ‖s_t − goal‖ (be near the goal) and
``obstacle`` = Σ_t ‖s_t − obstacle‖ (keep away from the obstacle).
States are the cells' (x, y), so a trajectory is 18 numbers.
"""

from __future__ import annotations

import numpy as np

from ..errors import AsqError
from ..features import Feature
from ..pool import TrajectoryPool
from .base import Environment, register

SIZE = 5
N_MOVES = 8
N_STATES = N_MOVES + 1
MOVES = np.array([[0, 1], [0, -1], [1, 0], [-1, 0], [0, 0]])  # N, S, E, W, stay

FEATURES = (
    Feature("goal", "distance to the goal"),
    Feature("obstacle", "distance to the obstacle"),
)
TASK = "navigate to the goal"

CELLS = np.stack(np.meshgrid(np.arange(SIZE), np.arange(SIZE), indexing="xy"), -1).reshape(-1, 2)


def _neighbours() -> np.ndarray:
    """(25, 5): the cell each move leads to, −1 where it would leave the grid."""
    nxt = CELLS[:, None, :] + MOVES[None, :, :]
    inside = np.all((nxt >= 0) & (nxt < SIZE), axis=-1)
    return np.where(inside, nxt[..., 1] * SIZE + nxt[..., 0], -1)


NEIGHBOURS = _neighbours()


def _completions() -> np.ndarray:
    """(goal, r, cell): number of r-move paths from cell to goal, as floats."""
    n = SIZE * SIZE
    adjacency = np.zeros((n, n))
    for move in range(len(MOVES)):
        ok = NEIGHBOURS[:, move] >= 0
        adjacency[np.flatnonzero(ok), NEIGHBOURS[ok, move]] = 1.0
    counts = np.empty((n, N_MOVES + 1, n))
    counts[:, 0, :] = np.eye(n)
    for r in range(1, N_MOVES + 1):
        counts[:, r, :] = counts[:, r - 1, :] @ adjacency.T
    return counts


COMPLETIONS = _completions()


def sample_configurations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) distinct cells per configuration: start, goal, obstacle."""
    return np.argsort(rng.random((n, SIZE * SIZE)), axis=1)[:, :3]


def sample_paths(start: np.ndarray, goal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniform 8-move paths from ``start`` ending at ``goal`` (cell ids), (M, 9)."""
    cells = np.empty((len(start), N_STATES), dtype=np.int64)
    cells[:, 0] = start
    for t in range(N_MOVES):
        nb = NEIGHBOURS[cells[:, t]]
        remaining = N_MOVES - t - 1
        weight = np.where(nb >= 0, COMPLETIONS[goal[:, None], remaining, np.maximum(nb, 0)], 0.0)
        cum = np.cumsum(weight, axis=1)
        pick = (cum > rng.random(len(start))[:, None] * cum[:, -1:]).argmax(axis=1)
        cells[:, t + 1] = nb[np.arange(len(start)), pick]
    return cells


def trajectory_features(states: np.ndarray, goal_xy: np.ndarray, obstacle_xy: np.ndarray) -> np.ndarray:
    """(M, 2) features of (M, 9, 2) states: −Σ distance to goal, Σ distance to obstacle."""
    to_goal = np.linalg.norm(states - goal_xy[:, None, :], axis=-1).sum(axis=1)
    to_obstacle = np.linalg.norm(states - obstacle_xy[:, None, :], axis=-1).sum(axis=1)
    return np.stack([-to_goal, to_obstacle], axis=1)


def make_pool(n_configs: int = 3000, per_config: int = 10, seed: int = 0) -> TrajectoryPool:
    """The GridRobot pool: ``n_configs`` × ``per_config`` trajectories, split 60/20/20.

    >>> pool = make_pool(n_configs=20, per_config=5, seed=1)
    >>> len(pool), pool.states.shape
    (100, (100, 9, 2))
    """
    if n_configs < 1 or per_config < 1:
        raise AsqError("need at least one configuration and one trajectory per configuration")
    rng = np.random.default_rng(seed)
    config = sample_configurations(n_configs, rng)
    which = np.repeat(np.arange(n_configs), per_config)
    start, goal, obstacle = config[which].T
    cells = sample_paths(start, goal, rng)
    states = CELLS[cells].astype(float)
    raw = trajectory_features(states, CELLS[goal].astype(float), CELLS[obstacle].astype(float))
    info = {"config": which, "start": CELLS[start], "goal": CELLS[goal], "obstacle": CELLS[obstacle]}
    return TrajectoryPool(raw, FEATURES, states=states, info=info, split_seed=seed)


def environment() -> Environment:
    """GridRobot with the paper's settings."""
    return Environment(
        name="grid",
        features=FEATURES,
        task=TASK,
        theta_star=np.ones(len(FEATURES)),
        beta_ref=50.0,
        n_iter=200,
        lr=0.01,
        make_pool=make_pool,
        plot_demonstrations=plot_demonstrations,
        explainer=GridExplainer(),
    )


register("grid", environment)


def plot_demonstrations(pool: TrajectoryPool, groups: dict[str, np.ndarray], path) -> None:
    """Draw demonstrations on their grids, one row per group (e.g. initial, targeted); saves a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..files import atomic_path

    width = max(len(v) for v in groups.values())
    fig, axes = plt.subplots(len(groups), width, figsize=(1.25 * width, 1.45 * len(groups) + 0.3), squeeze=False)
    for r, (label, rows) in enumerate(groups.items()):
        for c in range(width):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(rows):
                ax.axis("off")
                continue
            i = int(rows[c])
            ax.set_xlim(-0.5, SIZE - 0.5)
            ax.set_ylim(-0.5, SIZE - 0.5)
            ax.set_aspect("equal")
            for edge in np.arange(-0.5, SIZE, 1.0):
                ax.axhline(edge, color="0.85", lw=0.5)
                ax.axvline(edge, color="0.85", lw=0.5)
            ob, go, st = pool.info["obstacle"][i], pool.info["goal"][i], pool.info["start"][i]
            ax.add_patch(plt.Rectangle(ob - 0.4, 0.8, 0.8, color="0.15"))
            ax.plot(*go, marker="*", ms=11, color="#2ca02c")
            ax.plot(*st, marker="o", ms=6, color="#1f77b4")
            xy = pool.states[i] + np.linspace(-0.12, 0.12, N_STATES)[:, None]  # offset repeats a little
            ax.plot(xy[:, 0], xy[:, 1], color="#d62728", lw=1.4)
        axes[r, 0].set_ylabel(label, fontsize=9)
    fig.suptitle("start ●   goal ★   obstacle ■   path in red", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)


#: Cells within this many cells of the goal or the obstacle are the region where its feature matters most.
REGION_RADIUS = 1.0
_OBJECT = {"goal": "goal", "obstacle": "obstacle"}


class GridExplainer:
    """Grid's hooks for :mod:`asqrl.explanation`: configurations, per-step distances, the cells near the object."""

    def groups(self, pool: TrajectoryPool) -> np.ndarray:
        """One id per configuration (start, goal and obstacle)."""
        return np.asarray(pool.info["config"])

    def waypoint_values(self, pool: TrajectoryPool, rows, feature: str) -> np.ndarray:
        """(M, 9): −distance to the goal or +distance to the obstacle at each state; sums are ``pool.raw``."""
        rows = np.asarray(rows, dtype=int)
        target = pool.info[_OBJECT[feature]][rows].astype(float)
        gap = np.linalg.norm(pool.states[rows] - target[:, None, :], axis=-1)
        return -gap if feature == "goal" else gap

    def region(self, pool: TrajectoryPool, row: int, feature: str):
        """The cells within :data:`REGION_RADIUS` of the goal (``goal``) or the obstacle (``obstacle``)."""
        from ..explanation import Region

        centre = pool.info[_OBJECT[feature]][row]
        near = CELLS[np.linalg.norm(CELLS - centre, axis=1) <= REGION_RADIUS]
        return Region("cells", feature, {"object": _OBJECT[feature], "centre": [int(v) for v in centre],
                                         "radius": REGION_RADIUS, "cells": near.tolist()})

    def path(self, pool: TrajectoryPool, rows) -> np.ndarray:
        """(M, 9, 3): the cells visited, z = 0."""
        xy = pool.states[np.asarray(rows, dtype=int)]
        return np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1)

    def plot(self, pool: TrajectoryPool, explanation, path) -> None:
        plot_explanation(self, pool, explanation, path)


def plot_explanation(explainer: GridExplainer, pool: TrajectoryPool, explanation, path) -> None:
    """Three grids: the current best path, and the counterfactual pair; the feature coloured along each, its region
    shaded; saves a PNG."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from ..files import atomic_path

    feature, pair = explanation.feature, explanation.counterfactual
    description = explanation.description or feature
    rows = [explanation.best, pair.matters, pair.ignored]
    titles = [f"current best (trajectory {rows[0]})", f"if {description} mattered\n(trajectory {rows[1]})",
              f"if it did not matter\n(trajectory {rows[2]})"]
    values = explainer.waypoint_values(pool, rows, feature)
    norm = plt.Normalize(values.min(), values.max())
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, 3, figsize=(10.2, 4.6))
    column = pool.names.index(feature)
    for ax, row, title, v in zip(axes, rows, titles, values):
        ax.set_xlim(-0.5, SIZE - 0.5)
        ax.set_ylim(-0.5, SIZE - 0.5)
        ax.set_aspect("equal")
        ax.set_xticks(range(SIZE))
        ax.set_yticks(range(SIZE))
        ax.tick_params(labelsize=7)
        for edge in np.arange(-0.5, SIZE, 1.0):
            ax.axhline(edge, color="0.85", lw=0.5)
            ax.axvline(edge, color="0.85", lw=0.5)
        region = explainer.region(pool, row, feature)
        for i, cell in enumerate(region.params["cells"]):
            ax.add_patch(plt.Rectangle(np.asarray(cell) - 0.5, 1, 1, color="#fdd9a0", zorder=0,
                                       label="region: cells next to the " + region.params["object"] if i == 0 else None))
        ob, go, st = pool.info["obstacle"][row], pool.info["goal"][row], pool.info["start"][row]
        ax.add_patch(plt.Rectangle(ob - 0.4, 0.8, 0.8, color="0.15", zorder=1, label="obstacle"))
        ax.plot(*go, marker="*", ms=14, color="#2ca02c", ls="none", zorder=2, label="goal")
        ax.plot(*st, marker="o", ms=8, color="#1f77b4", ls="none", zorder=2, label="start")
        xy = pool.states[row] + np.linspace(-0.15, 0.15, N_STATES)[:, None]  # offset repeats a little
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        ax.add_collection(LineCollection(segments, colors=cmap(norm((v[:-1] + v[1:]) / 2)), lw=3, zorder=3))
        ax.scatter(xy[:, 0], xy[:, 1], c=v, cmap=cmap, norm=norm, s=28, edgecolors="k", linewidths=0.4, zorder=4)
        ax.set_title(f"{title}\n{description}: {pool.phi_all[row, column]:.2f} (0-1 scale)", fontsize=9)
        ax.set_xlabel("x (cell)", fontsize=8)
    axes[0].set_ylabel("y (cell)", fontsize=8)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.05, right=0.88, top=0.76, bottom=0.16, wspace=0.25)
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), cax=fig.add_axes([0.91, 0.2, 0.013, 0.52]))
    sign = " (negated: larger is nearer)" if feature == "goal" else ""
    bar.set_label(f"{description} at each step (cells){sign}", fontsize=8)
    words = "\n".join(textwrap.wrap(f'Robot: "{explanation.sentence}"', 120) + textwrap.wrap(pair.sentence, 120))
    fig.suptitle(words, fontsize=8.5)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
