"""What every tabletop arm scene shares: a URDF, a scene file with declared features, a pool, pictures.

An arm environment is a URDF (any serial arm, :class:`asqrl.robots.Chain`), a
scene file (:mod:`asqrl.envs.arm.scene`: the table, the objects, the features,
where trajectories start and end) and a few lines of registration; JacoRobot and
the study's Franka FR3 are two of them. A new robot or a new object needs no
Python: copy a scene file, point it at a URDF, declare the features.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...artefacts import artefact_key
from ...cache import cache_path
from ...errors import AsqError
from ...features import Feature
from ...pool import TrajectoryPool
from ...robots import Chain
from ..base import Environment
from .explain import ArmExplainer
from .features import declared_features, waypoint_features
from .pool import ArmPoolData, generate_pool, load_pool, pool_stats, save_pool
from .scene import ArmScene, load_scene, parse_scene

GENERATOR_VERSION = 1  # bump when pool generation changes, so cached pools are rebuilt

__all__ = ["Arm", "ArmPoolData", "ArmScene", "arm_environment", "scene_environment", "generate_pool", "load_pool", "load_scene",
           "parse_scene", "pool_scene", "pool_stats", "save_pool"]


def pool_scene(data: ArmPoolData) -> ArmScene:
    """The scene a pool was generated in (recorded in its ``meta``)."""
    if "scene" not in data.meta:
        raise AsqError("the pool does not record its scene; give --scene FILE")
    source = data.meta.get("scene_source", "")
    folder = Path(source).parent if source else None
    return parse_scene(data.meta["scene"], "the pool's scene", source, folder)


@dataclass(frozen=True)
class Arm:
    """A robot in its scene: the kinematic chain to the tool link, and the declared features."""

    scene: ArmScene
    chain: Chain
    features: tuple[Feature, ...]

    @classmethod
    def from_scene(cls, scene: ArmScene) -> "Arm":
        chain = Chain.from_urdf(scene.urdf, tip=scene.tool)
        for spec in scene.features:
            link = spec["link"] or scene.tool
            if link not in chain.link_names:
                raise AsqError(f"{scene.source or 'scene'}: feature {spec['name']!r} reads link {link!r}, which is not "
                               f"on the chain to {scene.tool!r} ({', '.join(chain.link_names)})")
        return cls(scene, chain, declared_features(scene.features, scene.tool))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    @property
    def theta_star(self) -> np.ndarray:
        """The simulated person's weights, as declared (1 unless a feature says otherwise)."""
        return np.array([s["weight"] for s in self.scene.features])

    def tool_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All link frames of (..., dof) ``q`` and the tool's position (..., 3) and rotation (..., 3, 3)."""
        pos, rot = self.chain.forward_kinematics(q)
        return pos, rot, pos[..., -1, :], rot[..., -1, :, :]

    def ends(self, q: np.ndarray) -> np.ndarray:
        """(N, 2, 3): the tool's position at the first and the last waypoint of (N, T, dof) joint paths."""
        return self.tool_frames(np.asarray(q)[:, [0, -1]])[2]

    def trajectory_features(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trajectory feature sums (N, k) of (N, T, dof) joint paths, and the tool's path (N, T, 3)."""
        pos, rot, tool, _ = self.tool_frames(q)
        frames = {name: (pos[..., i, :], rot[..., i, :, :]) for i, name in enumerate(self.chain.link_names)}
        return waypoint_features(frames, self.scene.features, self.scene).sum(axis=-2), tool

    def states(self, q: np.ndarray) -> np.ndarray:
        """(..., d) states: joint positions, rotations (row-major) and positions of the moving links, objects' xyz.

        The moving links are the child links of the movable joints (links 1–7 of a
        7-DoF arm); for Jaco this is the paper's 109 numbers.
        """
        q = self.chain.check(q)
        pos, rot = self.chain.forward_kinematics(q)
        moving = [self.chain.link_names.index(j.child) for j in self.chain.joints if j.kind != "fixed"]
        lead = q.shape[:-1]
        objects = np.broadcast_to(self.scene.xyz().ravel(), lead + (3 * len(self.scene.objects),))
        return np.concatenate([q, rot[..., moving, :, :].reshape(lead + (9 * len(moving),)),
                               pos[..., moving, :].reshape(lead + (3 * len(moving),)), objects], axis=-1)

    def scene_key(self) -> str:
        """Content key of what the features of a joint path depend on: the URDF's bytes, the tool link, the declared
        features, the positions of the objects they read and the table top's height. Recorded demonstrations and
        learned rewards belong to it; a change to pictures (colours, shapes), words, endpoints or pool settings
        keeps it."""
        sc = self.scene
        read = sorted({f["object"] for f in sc.features if f["kind"] == "distance"})
        meaning = [{k: v for k, v in f.items() if k not in ("description", "weight")} for f in sc.features]
        return artefact_key("arm-scene", 2, sc.urdf.read_bytes(), sc.tool, meaning,
                            {name: sc.objects[name].position for name in read}, sc.table_top)

    def pool_key(self, pairs: int, per_pair: int, seed: int) -> str:
        """Content key of a generated pool: the scene, the URDF's bytes, the sizes, the seed."""
        return artefact_key("arm-pool", GENERATOR_VERSION, self.scene.raw, self.scene.urdf.read_bytes(),
                            int(pairs), int(per_pair), int(seed))

    def cached_pool(self, name: str, pairs: int = 5000, per_pair: int = 10, seed: int = 0,
                    progress: bool = False) -> ArmPoolData:
        """The pool of this scene, generated once and kept in the cache folder under its content key."""
        path = cache_path("pools", f"arm-{self.pool_key(pairs, per_pair, seed)}", ".npz")  # one file per scene
        if path.exists():
            try:
                return load_pool(path, self.chain.dof)
            except AsqError:
                pass  # a damaged cache is rebuilt
        data = generate_pool(self, pairs, per_pair, seed, progress=progress, label=name)
        save_pool(data, path)
        return data

    def to_trajectory_pool(self, data: ArmPoolData, features: int | None = None) -> TrajectoryPool:
        """The core's view of a pool, with the first ``features`` columns (all by default)."""
        k = len(self.features) if features is None else features
        if data.feature_names[:k] != self.names[:k]:
            raise AsqError(f"the pool's features {', '.join(data.feature_names)} are not the scene's "
                           f"{', '.join(self.names)}")
        return TrajectoryPool(data.features[:, :k], self.features[:k], split=data.split_codes(),
                              info={"q": data.q, "pair": data.pair, "target": data.target})


def arm_environment(
    name: str,
    scene: str | os.PathLike[str] | ArmScene,
    task: str,
    features: int | None = None,
    pairs: int = 5000,
    per_pair: int = 10,
    progress: bool = False,
    beta_ref: float = 80.0,
    n_iter: int = 1000,
    lr: float = 0.001,
    task_file: str | None = None,
    relevance=None,
    spec: str = "",
) -> Environment:
    """An :class:`Environment` for an arm scene: its first ``features`` declared features, its pool, its pictures.

    The IRL and reference settings default to the paper's JacoRobot ones (β_ref 80,
    Adam 1000 iterations at lr 0.001).
    """
    scene = scene if isinstance(scene, ArmScene) else load_scene(scene)
    arm = Arm.from_scene(scene)
    k = len(arm.features) if features is None else features
    if not 1 <= k <= len(arm.features):
        raise AsqError(f"{name} declares {len(arm.features)} features, not {k}")

    def make_pool(seed: int = 0) -> TrajectoryPool:
        return arm.to_trajectory_pool(arm.cached_pool(name, pairs, per_pair, seed, progress), k)

    def plot_demonstrations(pool: TrajectoryPool, groups: dict[str, np.ndarray], path: str | Path) -> None:
        from .render import plot_paths

        rows = [int(i) for g in groups.values() for i in g]
        plot_paths(arm, pool.info["q"][rows], path, labels=[f"{g} {int(i)}" for g, r in groups.items() for i in r],
                   title="demonstrations, tool paths from above (○ start, □ goal)",
                   groups=[g for g, r in groups.items() for _ in r])

    return Environment(
        name=name,
        features=arm.features[:k],
        task=task,
        theta_star=arm.theta_star[:k],
        beta_ref=beta_ref,
        n_iter=n_iter,
        lr=lr,
        make_pool=make_pool,
        plot_demonstrations=plot_demonstrations,
        task_file=task_file,
        quick_demo_tuning=True,
        arm=arm,
        relevance=relevance,
        spec=spec,
        explainer=ArmExplainer(arm, k),
    )


TASK_FILE = "task.toml"  # a task file beside a scene file is its task's (instruction, descriptions, labels)


def _learning(scene: ArmScene) -> dict:
    """The scene's ``learning`` section: β_ref and the IRL's Adam settings (JacoRobot's by default)."""
    label = scene.source or "scene"
    spec = scene.raw.get("learning", {})
    if not isinstance(spec, dict):
        raise AsqError(f"{label}: learning must be a mapping with beta_ref, iterations and lr")
    unknown = sorted(set(spec) - {"beta_ref", "iterations", "lr"})
    if unknown:
        raise AsqError(f"{label}: learning has unknown keys {', '.join(unknown)} (beta_ref, iterations, lr)")
    from .scene import number

    iterations = spec.get("iterations", 1000)
    if not isinstance(iterations, int) or isinstance(iterations, bool) or iterations < 1:
        raise AsqError(f"{label}: learning.iterations must be a whole number >= 1, got {iterations!r}")
    return {"beta_ref": number(spec.get("beta_ref", 80.0), f"{label}: learning.beta_ref"), "n_iter": iterations,
            "lr": number(spec.get("lr", 0.001), f"{label}: learning.lr")}


def _scene_task(scene: ArmScene, folder: Path):
    """The task phrase, and the relevance task: a task file (``task_file``, else ``task.toml`` beside the scene),
    else the scene's ``instruction`` and its features' ``label``s, else none."""
    from ...relevance.task import parse_task

    label = scene.source or "scene"
    raw = scene.raw
    phrase = raw.get("task", "do the task")
    if not isinstance(phrase, str) or not phrase.strip():
        raise AsqError(f"{label}: task must be the phrase after 'Show me how best to', e.g. 'carry the cup'")
    named = raw.get("task_file")
    if named is not None:
        if not isinstance(named, str) or not (folder / named).is_file():
            raise AsqError(f"{label}: task_file {named!r} does not exist (a path relative to the scene file)")
        return phrase.strip(), str(folder / named), None
    if (folder / TASK_FILE).is_file() and "instruction" not in raw:
        return phrase.strip(), str(folder / TASK_FILE), None
    if "instruction" not in raw:
        return phrase.strip(), None, None
    features = {}
    for spec, feature in zip(raw.get("features", []), scene.features):
        entry = {"description": feature["description"] or feature["name"]}
        if isinstance(spec, dict) and "label" in spec:
            entry["label"] = spec["label"]
        features[feature["name"]] = entry
    return phrase.strip(), None, parse_task({"instruction": raw["instruction"], "features": features}, label)


def scene_environment(path: str | os.PathLike[str], pairs: int | None = None, progress: bool = False,
                      features: int | None = None) -> Environment:
    """The environment of a scene file: its arm, its declared features, its pool, its task and learning settings.

    The name is the scene's ``name`` (default: the file's name without its suffix);
    ``--env path/to/scene.toml`` gives it back (:attr:`Environment.spec`).
    """
    scene = load_scene(path)
    phrase, task_file, relevance = _scene_task(scene, Path(path).parent)
    name = scene.raw.get("name", Path(path).stem)
    if not isinstance(name, str) or not name.strip():
        raise AsqError(f"{scene.source}: name must be a non-empty string")
    return arm_environment(name.strip(), scene, phrase, features=features, pairs=pairs or scene.pairs,
                           progress=progress,
                           task_file=task_file, relevance=relevance, spec=str(path), **_learning(scene))
