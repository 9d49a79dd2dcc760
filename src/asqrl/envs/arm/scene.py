"""A tabletop arm scene, read from a file a user can copy and edit (JSON or TOML).

World frame = robot base frame: z up. The file names

* ``robot``: ``urdf`` (a path, relative to the scene file, or ``package:NAME``
  for a URDF shipped in ``asqrl/envs/NAME/assets``) and ``tool`` (the link that
  carries the cup, whose frame the features read);
* ``table``: ``center`` (x, y), ``size`` (x, y), ``top`` (the height of the table top in
  the base frame, default 0: a base mounted on a 10 cm plinth has ``top = -0.1``),
  ``thickness``, ``height_above_floor``;
* ``objects``: name → ``position`` (x, y, z of the base centre), ``size`` (x, y, z),
  optional ``color`` (r, g, b in [0, 1]) and ``shape`` (box, sphere, cylinder,
  person (drawn facing the table), laptop) for pictures;
* ``features``: the reward features, in column order, each with a ``name``, a
  ``description`` (the words of the robot's question), a ``kind`` and its settings
  (see :mod:`asqrl.envs.arm.features`), and optionally ``weight`` (θ*, default 1:
  0 makes a distractor);
* ``endpoints``: where trajectories start and end, either ``{"sample": [[x0, x1],
  [y0, y1], [z0, z1]]}`` (random start and goal positions of the tool in that box,
  above the table top) or ``{"start": [x, y, z], "targets": {"A": [x, y, z], ...},
  "jitter": r}`` (one start, named targets; each pair's start and target moved by up
  to ``r`` metres);
* ``upright``: the tool axis (``x``, ``y`` or ``z``) that points up at the endpoints, either
  exactly (``"z"``), within a cone (``{axis = "z", tolerance = 25}``, degrees: each
  endpoint's axis is drawn uniformly in the cone, so that a pool covers how people really
  hold the cup), or not at all (``"any"``: the position alone is reached);
* ``name``, ``task`` (optional): the scene's name and the phrase after "Show me how best
  to ..." in the robot's question (default: the file's name, "do the task");
* ``instruction`` (optional): the task in a sentence, for relevance (:mod:`asqrl.relevance`);
  each feature may then carry a ``label`` (1 relevant, 0 not). A ``task.toml`` beside the
  scene file, or the file named by ``task_file``, takes its place;
* ``learning`` (optional): ``beta_ref`` (the reference demonstrators' β, default 80),
  ``iterations`` and ``lr`` of the IRL's Adam (default 1000 at 0.001), JacoRobot's settings;
* ``pool`` (optional): ``pairs`` (start–goal pairs, default 5000; ``--pairs`` overrides it),
  ``candidates`` (perturbed candidates drawn per kept trajectory, default 2) and
  ``amplitude`` (rad, the largest bump, default 1.2);
* ``safety_radius`` (optional): the default cap of distance features.

Every problem names the field it is in.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ...errors import AsqError
from ...files import read_mapping

SHAPES = ("box", "sphere", "cylinder", "person", "laptop")
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class SceneObject:
    position: np.ndarray
    size: np.ndarray
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    shape: str = "box"


@dataclass(frozen=True)
class Endpoints:
    """Where trajectories start and end: a sampling box, or one start and named targets."""

    box: np.ndarray | None = None  # (3, 2) lower/upper per axis
    start: np.ndarray | None = None
    targets: dict[str, np.ndarray] = field(default_factory=dict)
    jitter: float = 0.0


@dataclass(frozen=True)
class ArmScene:
    """The table, the objects, the robot, the declared features and the endpoints."""

    urdf: Path
    tool: str
    table_center: np.ndarray
    table_size: np.ndarray
    table_thickness: float
    table_height_above_floor: float
    objects: dict[str, SceneObject]
    features: tuple[dict, ...]
    endpoints: Endpoints
    upright: str = "z"
    upright_tolerance: float = 0.0  # degrees the upright axis may lean at the endpoints (180: any orientation)
    table_top: float = 0.0  # z of the table top in the base frame
    safety_radius: float = 0.5
    candidates: int = 2  # perturbed candidates drawn per kept trajectory (rejects are replaced from them)
    amplitude: float = 1.2  # rad, the largest bump of a perturbation
    pairs: int = 5000  # start-goal pairs of the scene's pool unless a command says otherwise
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    def xy(self, name: str) -> np.ndarray:
        return self.objects[name].position[:2]

    def xyz(self) -> np.ndarray:
        """(objects, 3) object positions in file order."""
        return np.array([o.position for o in self.objects.values()])

    def over_table(self, xy: np.ndarray) -> np.ndarray:
        """True for (N, T, 2) tool paths that stay above the table's footprint."""
        low = self.table_center - self.table_size / 2
        high = self.table_center + self.table_size / 2
        return np.all((xy >= low) & (xy <= high), axis=(1, 2))


def package_asset(package: str, name: str) -> Path:
    """A file shipped in ``asqrl/envs/PACKAGE/assets``."""
    return Path(str(resources.files(f"asqrl.envs.{package}") / "assets" / name))


def vector(value, where: str, positive: bool = False, length: int = 3) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise AsqError(f"{where} must be {length} numbers, got {value!r}") from None
    if v.shape != (length,) or not np.all(np.isfinite(v)):
        raise AsqError(f"{where} must be {length} finite numbers, got {value!r}")
    if positive and np.any(v <= 0):
        raise AsqError(f"{where} must be positive, got {value!r}")
    return v


def number(value, where: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise AsqError(f"{where} must be a number, got {value!r}")
    if positive and value <= 0:
        raise AsqError(f"{where} must be positive, got {value!r}")
    return float(value)


FIELDS = {
    "": ("about", "name", "task", "instruction", "task_file", "robot", "table", "objects", "features", "endpoints",
         "upright", "pool", "safety_radius", "learning"),
    "robot": ("urdf", "tool"),
    "table": ("center", "size", "top", "thickness", "height_above_floor"),
    "object": ("position", "size", "color", "shape"),
    "upright": ("axis", "tolerance"),
    "pool": ("pairs", "candidates", "amplitude"),
    "sample": ("sample",),
    "targets": ("start", "targets", "jitter"),
}


def known_fields(spec: dict, allowed: tuple[str, ...], where: str, label: str) -> None:
    """Refuse a misspelt or unknown field, naming it, the fields its section takes and the nearest of them."""
    import difflib

    for key in spec:
        if key not in allowed:
            near = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise AsqError(f"{label}: unknown field {where}{key!r} ({where.rstrip('.') or 'a scene file'} takes "
                           f"{', '.join(allowed)}){hint}")


def load_scene(path: str | os.PathLike[str]) -> ArmScene:
    """Read and validate a scene file; errors name the field."""
    path = Path(path)
    label = f"scene file {str(path)!r}"
    return parse_scene(read_mapping(path, label), label, str(path), path.parent)


def _urdf(spec: object, label: str, folder: Path | None) -> Path:
    if not isinstance(spec, str) or not spec:
        raise AsqError(f"{label}: robot.urdf must be a path or package:NAME/FILE")
    if spec.startswith("package:"):
        package, _, name = spec[len("package:"):].partition("/")
        if not package.isidentifier() or not name:
            raise AsqError(f"{label}: robot.urdf {spec!r} must look like package:franka/fr3.urdf")
        path = package_asset(package, name)
    else:
        path = Path(spec)
        if not path.is_absolute() and folder is not None:
            path = folder / path
    if not path.is_file():
        raise AsqError(f"{label}: robot.urdf {spec!r} does not exist ({str(path)!r})")
    return path


def _endpoints(spec: object, label: str) -> Endpoints:
    if not isinstance(spec, dict):
        raise AsqError(f"{label} has no 'endpoints' section (a sampling box, or a start and targets)")
    known_fields(spec, FIELDS["sample" if "sample" in spec else "targets"], "endpoints.", label)
    if "sample" in spec:
        box = np.asarray(spec["sample"], dtype=float) if isinstance(spec["sample"], list) else None
        if box is None or box.shape != (3, 2) or not np.all(np.isfinite(box)) or np.any(box[:, 0] > box[:, 1]):
            raise AsqError(f"{label}: endpoints.sample must be [[x0, x1], [y0, y1], [z0, z1]] with x0 <= x1 ...")
        return Endpoints(box=box)
    if "start" in spec and "targets" in spec:
        targets = spec["targets"]
        if not isinstance(targets, dict) or not targets:
            raise AsqError(f"{label}: endpoints.targets must map names to positions")
        parsed = {str(k): vector(v, f"{label}: endpoints.targets.{k}") for k, v in targets.items()}
        jitter = number(spec.get("jitter", 0.0), f"{label}: endpoints.jitter", positive=False)
        if jitter < 0:
            raise AsqError(f"{label}: endpoints.jitter must be >= 0, got {jitter}")
        return Endpoints(start=vector(spec["start"], f"{label}: endpoints.start"), targets=parsed, jitter=jitter)
    raise AsqError(f"{label}: endpoints needs either 'sample' or 'start' and 'targets'")


def parse_scene(data: object, label: str = "scene", source: str = "", folder: Path | None = None) -> ArmScene:
    """Validate a scene given as a mapping (what a JSON or TOML scene file holds)."""
    from .features import parse_features  # the feature kinds validate their own settings

    if not isinstance(data, dict):
        raise AsqError(f"{label} must hold a mapping with robot, table, objects, features and endpoints")
    for section in ("robot", "table", "objects"):
        if not isinstance(data.get(section), dict):
            raise AsqError(f"{label} has no {section!r} section")
    robot, table, objects = data["robot"], data["table"], data["objects"]
    known_fields(data, FIELDS[""], "", label)
    known_fields(robot, FIELDS["robot"], "robot.", label)
    known_fields(table, FIELDS["table"], "table.", label)
    urdf = _urdf(robot.get("urdf"), label, folder)
    tool = robot.get("tool")
    if not isinstance(tool, str) or not tool:
        raise AsqError(f"{label}: robot.tool must name the link that carries the cup")
    parsed = {}
    for name, spec in objects.items():
        if not isinstance(spec, dict):
            raise AsqError(f"{label}: object {name!r} must be a mapping with position and size")
        known_fields(spec, FIELDS["object"], f"{name}.", label)
        color = tuple(float(c) for c in vector(spec.get("color", (0.6, 0.6, 0.6)), f"{label}: {name}.color"))
        if not all(0 <= c <= 1 for c in color):
            raise AsqError(f"{label}: {name}.color must be in [0, 1]")
        shape = spec.get("shape", "box")
        if shape not in SHAPES:
            raise AsqError(f"{label}: {name}.shape must be one of {', '.join(SHAPES)}, got {shape!r}")
        parsed[str(name)] = SceneObject(vector(spec.get("position"), f"{label}: {name}.position"),
                                        vector(spec.get("size"), f"{label}: {name}.size", positive=True), color, shape)
    radius = number(data.get("safety_radius", 0.5), f"{label}: safety_radius")
    upright, tolerance = _upright(data.get("upright", "z"), label)
    features = parse_features(data.get("features"), parsed, radius, label)
    pool = data.get("pool", {})
    if not isinstance(pool, dict):
        raise AsqError(f"{label}: pool must be a mapping with pairs, candidates and amplitude")
    known_fields(pool, FIELDS["pool"], "pool.", label)
    candidates = pool.get("candidates", 2)
    if not isinstance(candidates, int) or isinstance(candidates, bool) or not 1 <= candidates <= 50:
        raise AsqError(f"{label}: pool.candidates must be a whole number from 1 to 50, got {candidates!r}")
    amplitude = number(pool.get("amplitude", 1.2), f"{label}: pool.amplitude")
    pairs = pool.get("pairs", 5000)
    if not isinstance(pairs, int) or isinstance(pairs, bool) or pairs < 1:
        raise AsqError(f"{label}: pool.pairs must be a whole number >= 1, got {pairs!r}")
    top = number(table.get("top", 0.0), f"{label}: table.top", positive=False)
    endpoints = _endpoints(data.get("endpoints"), label)
    lowest = endpoints.box[2, 0] if endpoints.box is not None else \
        min(p[2] for p in [endpoints.start, *endpoints.targets.values()]) - endpoints.jitter
    if lowest < top:  # the pool rejects every path that dips below the table top: these endpoints would be lost
        raise AsqError(f"{label}: the endpoints reach z = {lowest:g}, below the table top (table.top = {top:g}); "
                       "raise them, or lower table.top to where the table is")
    return ArmScene(
        urdf, tool,
        vector(table.get("center"), f"{label}: table.center", length=2),
        vector(table.get("size"), f"{label}: table.size", positive=True, length=2),
        number(table.get("thickness", 0.04), f"{label}: table.thickness"),
        number(table.get("height_above_floor", 0.75), f"{label}: table.height_above_floor"),
        parsed, features, endpoints, upright, tolerance, top, radius, candidates, amplitude, pairs,
        source, data,
    )


def _upright(spec: object, label: str) -> tuple[str, float]:
    """The upright axis and how far (degrees) it may lean: ``"z"``, ``{axis, tolerance}`` or ``"any"``."""
    if spec == "any":
        return "z", 180.0
    if isinstance(spec, dict):
        known_fields(spec, FIELDS["upright"], "upright.", label)
        axis, tolerance = spec.get("axis", "z"), spec.get("tolerance", 0.0)
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not 0 <= tolerance <= 180:
            raise AsqError(f"{label}: upright.tolerance must be degrees from 0 to 180, got {tolerance!r}")
    else:
        axis, tolerance = spec, 0.0
    if axis not in AXES:
        raise AsqError(f"{label}: upright must be x, y, z or any, or {{ axis = \"z\", tolerance = DEGREES }}, "
                       f"got axis {axis!r}")
    return str(axis), float(tolerance)
