"""The JacoRobot scene: a table, the arm at its edge, a laptop, a person and four
other objects, read from a file that a user can edit (JSON or TOML).

World frame = robot base frame: z up, table top at z = 0. Each object has a
``position`` (x, y, z of its base centre, m), a ``size`` (x, y, z extents, m) and
an optional ``color`` (r, g, b in [0, 1]). The shipped layout is
``assets/scene.json``. ``safety_radius`` (m) caps the distance features.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ...errors import AsqError
from ...files import read_mapping

OBJECTS = ("laptop", "human", "apple", "bowl", "fork", "marker")


@dataclass(frozen=True)
class SceneObject:
    position: np.ndarray
    size: np.ndarray
    color: tuple[float, float, float]


@dataclass(frozen=True)
class Scene:
    """Table geometry and the six objects, in :data:`OBJECTS` order."""

    table_center: np.ndarray
    table_size: np.ndarray
    table_thickness: float
    table_height_above_floor: float
    objects: dict[str, SceneObject]
    safety_radius: float = 0.5
    source: str = ""

    def xyz(self) -> np.ndarray:
        """(6, 3) object positions in :data:`OBJECTS` order (the state's last 18 numbers)."""
        return np.array([self.objects[n].position for n in OBJECTS])

    def xy(self, name: str) -> np.ndarray:
        return self.objects[name].position[:2]


def default_scene_path() -> Path:
    return Path(str(resources.files("asqrl.envs.jaco") / "assets" / "scene.json"))


def _vector(value, where: str, positive: bool = False, length: int = 3) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise AsqError(f"{where} must be {length} numbers, got {value!r}") from None
    if v.shape != (length,) or not np.all(np.isfinite(v)):
        raise AsqError(f"{where} must be {length} finite numbers, got {value!r}")
    if positive and np.any(v <= 0):
        raise AsqError(f"{where} must be positive, got {value!r}")
    return v


def load_scene(path: str | os.PathLike[str] | None = None) -> Scene:
    """Read and validate a scene file (default: the shipped one); errors name the field."""
    path = Path(path) if path is not None else default_scene_path()
    label = f"scene file {str(path)!r}"
    return parse_scene(read_mapping(path, label), label, str(path))


def parse_scene(data: object, label: str = "scene", source: str = "") -> Scene:
    """Validate a scene given as a mapping (what a JSON or TOML scene file holds)."""
    if not isinstance(data, dict):
        raise AsqError(f"{label} must hold a table/object mapping")
    table = data.get("table")
    objects = data.get("objects")
    if not isinstance(table, dict):
        raise AsqError(f"{label} has no 'table' section")
    if not isinstance(objects, dict):
        raise AsqError(f"{label} has no 'objects' section")
    missing = [n for n in OBJECTS if n not in objects]
    if missing:
        raise AsqError(f"{label} is missing object {', '.join(map(repr, missing))}")
    parsed = {}
    for name in OBJECTS:
        spec = objects[name]
        if not isinstance(spec, dict):
            raise AsqError(f"{label}: object {name!r} must be a mapping with position and size")
        color = tuple(float(c) for c in _vector(spec.get("color", (0.6, 0.6, 0.6)), f"{label}: {name}.color"))
        if not all(0 <= c <= 1 for c in color):
            raise AsqError(f"{label}: {name}.color must be in [0, 1]")
        parsed[name] = SceneObject(
            _vector(spec.get("position"), f"{label}: {name}.position"),
            _vector(spec.get("size"), f"{label}: {name}.size", positive=True),
            color,
        )
    thickness = _vector([table.get("thickness", 0.04)], f"{label}: table.thickness", True, 1)[0]
    height = _vector([table.get("height_above_floor", 0.75)], f"{label}: table.height_above_floor", True, 1)[0]
    radius = _vector([data.get("safety_radius", 0.5)], f"{label}: safety_radius", True, 1)[0]
    return Scene(
        _vector(table.get("center"), f"{label}: table.center", length=2),
        _vector(table.get("size"), f"{label}: table.size", positive=True, length=2),
        float(thickness), float(height), parsed, float(radius), source,
    )


def scene_to_dict(scene: Scene) -> dict:
    """The mapping form of a scene, as a scene file would hold it."""
    return {
        "safety_radius": scene.safety_radius,
        "table": {"center": scene.table_center.tolist(), "size": scene.table_size.tolist(),
                  "thickness": scene.table_thickness, "height_above_floor": scene.table_height_above_floor},
        "objects": {n: {"position": o.position.tolist(), "size": o.size.tolist(), "color": list(o.color)}
                    for n, o in scene.objects.items()},
    }
