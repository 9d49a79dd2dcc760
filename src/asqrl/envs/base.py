"""What an environment hands to the core, and a registry of the ones we ship."""

from __future__ import annotations

import itertools
from pathlib import Path
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import AsqError
from ..features import Feature
from ..pool import TrajectoryPool
from ..relevance.task import RelevanceTask, load_task


@dataclass(frozen=True)
class Environment:
    """A domain as the core sees it.

    Attributes
    ----------
    name: short identifier (``"grid"``).
    features: the reward features, in column order.
    task: the phrase after "Show me how best to ..." in the robot's question.
    theta_star: the simulated person's true weights (1 task-relevant, 0 distractor).
    beta_ref: β of the reference demonstrators (50 Grid, 80 Jaco in the paper).
    n_iter, lr: Adam settings of the IRL (Grid 200 at 0.01, Jaco 1000 at 0.001).
    make_pool: ``make_pool(seed=...) -> TrajectoryPool``.
    plot_demonstrations: optional ``f(pool, {label: rows}, path)`` that draws
        demonstrations for people (``asq demo --plot``).
    task_file: optional task file (instruction, feature descriptions, static
        relevance labels) for :mod:`asqrl.relevance`.
    quick_demo_tuning: tune β for ``asq demo`` on one seed and 0/n extra
        demonstrations only (for learners too slow for the full grid there).
    arm: for a robot arm, its :class:`asqrl.envs.arm.Arm` (chain, scene,
        features): what pool files, pictures and recorded demonstrations need.
    relevance: the task for :mod:`asqrl.relevance` when it is not a file
        (a scene file's ``instruction`` and labels).
    spec: what ``--env`` takes to get this environment back (its name, or
        the path of its scene file).
    explainer: optional :class:`asqrl.explanation.Explainer`: the feature's
        value waypoint by waypoint, the region where it matters, the tool's path
        and the picture of an explanation (``asq demo --explain visual``).
    """

    name: str
    features: tuple[Feature, ...]
    task: str
    theta_star: np.ndarray
    beta_ref: float
    n_iter: int
    lr: float
    make_pool: Callable[..., TrajectoryPool] = field(repr=False)
    plot_demonstrations: Callable[..., None] | None = field(default=None, repr=False)
    task_file: str | None = None
    quick_demo_tuning: bool = False
    arm: object | None = field(default=None, repr=False)
    relevance: RelevanceTask | None = field(default=None, repr=False)
    spec: str = ""
    explainer: object | None = field(default=None, repr=False)

    def conditions(self, size: int = 1) -> list[tuple[str, ...]]:
        """Every set of ``size`` task-relevant features (θ* ≠ 0), each underspecified in turn."""
        relevant = [f.name for f, w in zip(self.features, self.theta_star) if w != 0]
        return [tuple(c) for c in itertools.combinations(relevant, size)]

    @property
    def option(self) -> str:
        """``--env`` and its value, as a message tells the user to write it."""
        return f"--env {self.spec or self.name}"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    def relevance_task(self) -> RelevanceTask:
        """The environment's task file, restricted to the features of this setting."""
        if self.task_file is None and self.relevance is None:
            raise AsqError(f"environment {self.name!r} has no task description; give --task-file FILE")
        task = load_task(self.task_file) if self.task_file is not None else self.relevance
        missing = [n for n in self.names if n not in task.names]
        if missing:
            raise AsqError(f"{task.source} does not describe {', '.join(missing)}")
        keep = [task.names.index(n) for n in self.names]
        labels = {n: task.labels[n] for n in self.names} if task.labels else None
        return RelevanceTask(task.instruction, self.names, tuple(task.descriptions[i] for i in keep), labels,
                             task.source)


_REGISTRY: dict[str, Callable[..., Environment]] = {}


def register(name: str, factory: Callable[..., Environment]) -> None:
    """Make an environment available by name (to the command line and experiments)."""
    _REGISTRY[name] = factory


SCENE_SUFFIXES = (".json", ".toml")


def is_scene_file(name: str) -> bool:
    """True when ``--env`` names a scene file (by its suffix) rather than a shipped environment."""
    return Path(name).suffix.lower() in SCENE_SUFFIXES


def get_environment(name: str, **options) -> Environment:
    """An environment by name, or from a scene file (``path/to/scene.json`` or ``.toml``, :mod:`asqrl.envs.arm`);
    ``options`` go to its factory (e.g. ``features=8``, ``pairs=1000``)."""
    from . import franka, grid, jaco  # noqa: F401  (they register themselves)

    if is_scene_file(name):
        from .arm import scene_environment

        try:
            return scene_environment(name, **options)
        except TypeError as exc:
            raise AsqError(f"a scene file's environment does not take these options: {exc}") from None
    if name not in _REGISTRY:
        hint = "" if Path(name).suffix else " or a scene file (path/to/scene.json or .toml)"
        raise AsqError(f"unknown environment {name!r}; available: {', '.join(sorted(_REGISTRY))}{hint}")
    try:
        return _REGISTRY[name](**options)
    except TypeError as exc:
        raise AsqError(f"environment {name!r} does not take these options: {exc}") from None
