"""Reward features declared in a scene file, computed from a robot's link frames.

Each feature is one entry of the scene's ``features`` list, oriented so that larger
is better, evaluated at every waypoint and summed over the trajectory:

=============  ==========================================================  ===================
kind           per waypoint                                                settings
=============  ==========================================================  ===================
``distance``   distance from ``link`` to ``object``, in ``plane`` xy or      object, plane, cap
               xyz, capped at ``cap`` m (default: the scene's
               ``safety_radius``; ``cap = 0`` for the plain distance)
``height``     −(height of ``link`` above the table top), or +height with  prefer
               ``prefer = "high"``
``alignment``  ``link``'s ``axis`` (x, y, z) dotted with the world          axis, world
               direction ``world`` (1 = aligned)
=============  ==========================================================  ===================

``link`` defaults to the scene's tool link. A cap makes "keep away" a local
concern (beyond the radius nobody minds), which keeps avoidance features from
trading off against each other across the whole table.

>>> from asqrl.envs.arm.scene import SceneObject
>>> objs = {"laptop": SceneObject(np.array([0.3, 0.5, 0.0]), np.ones(3) * 0.1)}
>>> f = parse_features([{"name": "laptop", "kind": "distance", "object": "laptop"}], objs, 0.5, "scene")
>>> f[0]["plane"], f[0]["cap"], declared_features(f, "hand")[0].description
('xy', 0.5, 'distance to the laptop')
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...errors import AsqError
from ...features import Feature

KINDS = ("distance", "height", "alignment")
COMMON = ("name", "description", "kind", "link", "weight", "label")  # label: relevance (asqrl.relevance)
SETTINGS = {"distance": ("object", "plane", "cap"), "height": ("prefer",), "alignment": ("axis", "world")}
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


def _describe(spec: dict) -> str:
    if spec["kind"] == "distance":
        return f"distance to the {spec['object']}"
    if spec["kind"] == "height":
        return "the height above the table"
    return f"the orientation of the {spec['link']}"


def parse_features(specs: object, objects: dict, safety_radius: float, label: str) -> tuple[dict, ...]:
    """Validate the ``features`` list of a scene; returns one normalised dict per feature."""
    if not isinstance(specs, list) or not specs:
        raise AsqError(f"{label} has no 'features' list")
    out, names = [], set()
    for i, spec in enumerate(specs):
        if not isinstance(spec, dict):
            raise AsqError(f"{label}: features[{i}] must be a mapping")
        name = spec.get("name")
        where = f"{label}: feature {name!r}" if name else f"{label}: features[{i}]"
        if not isinstance(name, str) or not name.strip():
            raise AsqError(f"{where} needs a name")
        if name in names:
            raise AsqError(f"{where} is declared twice")
        names.add(name)
        kind = spec.get("kind")
        if kind not in KINDS:
            raise AsqError(f"{where}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
        from .scene import known_fields

        known_fields(spec, COMMON + SETTINGS[kind], f"features[{i}].", label)
        f = {"name": name, "kind": kind, "link": spec.get("link")}
        if f["link"] is not None and not isinstance(f["link"], str):
            raise AsqError(f"{where}: link must be a link name")
        if kind == "distance":
            obj = spec.get("object")
            if obj not in objects:
                raise AsqError(f"{where}: missing object {obj!r} (the scene has {', '.join(objects) or 'none'})")
            plane = spec.get("plane", "xy")
            if plane not in ("xy", "xyz"):
                raise AsqError(f"{where}: plane must be xy or xyz, got {plane!r}")
            cap = spec.get("cap", safety_radius)
            try:
                cap = float(cap)
            except (TypeError, ValueError):
                raise AsqError(f"{where}: cap must be a number of metres (0: no cap), got {cap!r}") from None
            if not np.isfinite(cap) or cap < 0:
                raise AsqError(f"{where}: cap must be a number >= 0, got {cap}")
            f.update(object=obj, plane=plane, cap=cap if cap > 0 else np.inf)
        elif kind == "height":
            prefer = spec.get("prefer", "low")
            if prefer not in ("low", "high"):
                raise AsqError(f"{where}: prefer must be low or high, got {prefer!r}")
            f.update(prefer=prefer)
        else:
            axis = spec.get("axis", "z")
            if axis not in AXIS_INDEX:
                raise AsqError(f"{where}: axis must be x, y or z, got {axis!r}")
            world = np.asarray(spec.get("world", (0.0, 0.0, 1.0)), dtype=float)
            if world.shape != (3,) or not np.all(np.isfinite(world)) or np.linalg.norm(world) == 0:
                raise AsqError(f"{where}: world must be a non-zero direction of 3 numbers")
            f.update(axis=axis, world=world / np.linalg.norm(world))
        weight = spec.get("weight", 1.0)
        try:
            f["weight"] = float(weight)
        except (TypeError, ValueError):
            raise AsqError(f"{where}: weight must be a number, got {weight!r}") from None
        description = spec.get("description")
        f["description"] = description if isinstance(description, str) and description else None
        out.append(f)
    return tuple(out)


def declared_features(specs: Sequence[dict], tool: str) -> tuple[Feature, ...]:
    """The core's :class:`Feature` for each declared feature (the description fills the question)."""
    return tuple(Feature(s["name"], s["description"] or _describe({**s, "link": s["link"] or tool})) for s in specs)


def waypoint_features(frames: dict[str, tuple[np.ndarray, np.ndarray]], specs: Sequence[dict], scene) -> np.ndarray:
    """(..., k) features of waypoints from link frames: link → (positions (..., 3), rotations (..., 3, 3))."""
    cols = []
    for s in specs:
        pos, rot = frames[s["link"] or scene.tool]
        if s["kind"] == "distance":
            obj = scene.objects[s["object"]].position
            if s["plane"] == "xy":
                gap = np.linalg.norm(pos[..., :2] - obj[:2], axis=-1)
            else:
                gap = np.linalg.norm(pos - obj, axis=-1)
            cols.append(np.minimum(gap, s["cap"]))
        elif s["kind"] == "height":
            above = pos[..., 2] - scene.table_top
            cols.append(-above if s["prefer"] == "low" else above)
        else:
            cols.append(rot[..., :, AXIS_INDEX[s["axis"]]] @ s["world"])
    return np.stack(cols, axis=-1)
