"""The arm's model, shared by every tab, and one participant's arm: where it is, what is being recorded, which
tabs show it."""

from __future__ import annotations

import io
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from viser import _messages  # viser's wire messages (pinned 1.1.1), for the setters' fast path

from ...robots import JointPoses

UP = np.array([0.0, 0.0, 1.0])


def place(handle, wxyz: tuple[float, ...] | None = None, position: tuple[float, ...] | None = None) -> None:
    """Turn and move one viser scene node (``wxyz``, ``position``: tuples of floats, None: left as it is), sending
    what its ``wxyz`` and ``position`` setters would send, for a fifth of their cost.

    A drag's turn sets a dozen such values in every tab, and viser 1.1.1's setters were a third of the turn: each
    one looks up its class's type hints and compares the value with ``np.allclose`` before it queues a message
    (about 78 us against 16 us here, on the 2-core machine). A value equal to the one held is not sent again
    (viser's own check also skips changes within ``allclose``'s tolerance). A node already removed is left alone,
    where its setter would raise. A test holds the messages to those of viser's setters."""
    impl = handle._impl
    if impl.removed:
        return
    if wxyz is not None and wxyz != tuple(impl.wxyz.tolist()):
        impl.wxyz[:] = wxyz
        impl.api._queue_scene_message(_messages.SetOrientationMessage(impl.name, wxyz))
    if position is not None and position != tuple(impl.position.tolist()):
        impl.position[:] = position
        impl.api._queue_scene_message(_messages.SetPositionMessage(impl.name, position))


def reshape(handle, points: np.ndarray) -> None:
    """Give one viser line-segments node new ``points`` (n, 2, 3), sending what its ``points`` setter would send
    (a copy of the points, in the dtype the node holds), without the setter's per-call type-hint lookup and casts
    (see :func:`place`)."""
    impl = handle._impl
    if impl.removed:
        return
    held = impl.props.points
    points = np.asarray(points, dtype=held.dtype)
    if points.shape == held.shape:
        if np.array_equal(points, held):
            return
        held[:] = points
    else:
        impl.props.points = points.copy()
    impl.api._queue_scene_message(_messages.SceneNodeUpdateMessage(impl.name, {"points": points.copy()}))


class ArmModel:
    """The arm's URDF, loaded once, with its meshes exported once (binary glTF): every tab's scene reuses them.

    Loading the URDF and exporting its meshes is most of the cost of a scene (about 0.4 s of Python a
    tab with viser's ``ViserUrdf``); done once here, a tab's arm is a few frames and the same GLB bytes.
    The frame tree is viser's own for URDFs (``viser.extras``), so the arm looks as ``ViserUrdf`` draws it.
    """

    def __init__(self, urdf_path: str | Path, root: str = "/arm") -> None:
        import functools

        import yourdfpy
        from viser.extras._urdf import _viser_name_from_frame  # viser's naming of a URDF's frames (pinned 1.1.1)

        path = Path(urdf_path)
        self.urdf = yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=True,
                                       build_collision_scene_graph=False, load_collision_meshes=False,
                                       filename_handler=functools.partial(yourdfpy.filename_handler_magic,
                                                                          dir=path.parent))
        scene = self.urdf.scene
        self.root = f"{root}/visual"
        self.joints = list(self.urdf.joint_map.values())
        self.frames = [_viser_name_from_frame(scene, j.child, self.root) for j in self.joints]
        self.local = JointPoses.from_urdf(path, self.urdf.actuated_joint_names)  # the poses, without yourdfpy's state
        self.meshes: list[tuple[str, bytes]] = []
        for link, mesh in scene.geometry.items():
            placed = mesh.copy()  # the geometry's fixed offset from its link, applied once
            placed.apply_transform(self.urdf.get_transform(link, scene.graph.transforms.parents[link]))
            buffer = io.BytesIO()
            placed.export(buffer, file_type="glb")
            self.meshes.append((_viser_name_from_frame(scene, link, self.root), buffer.getvalue()))

    def poses(self, q: np.ndarray) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """Each joint frame's (wxyz, position) relative to its parent at configuration ``q``."""
        wxyz, xyz = self.local(np.asarray(q, dtype=float))
        return [(tuple(w), tuple(p)) for w, p in zip(wxyz.tolist(), xyz.tolist())]

    def add_to(self, scene, q: np.ndarray) -> list:
        """The arm in one tab's scene at ``q``; returns its joint frames (for :meth:`pose`)."""
        scene.add_frame(self.root, show_axes=False)
        frames = [scene.add_frame(name, show_axes=False, wxyz=wxyz, position=position)
                  for name, (wxyz, position) in zip(self.frames, self.poses(q))]
        for name, glb in self.meshes:
            scene.add_glb(name, glb)
        return frames

    def pose(self, frames: list, poses: list) -> None:
        """Move one tab's joint frames to ``poses`` (from :meth:`poses`): only the values a new q can change
        (:attr:`JointPoses.turning` and ``sliding``), each of which viser sends as a message of its own
        (:func:`place`)."""
        turning, sliding = self.local.turning, self.local.sliding
        for k, (frame, (wxyz, position)) in enumerate(zip(frames, poses)):
            place(frame, wxyz if k in turning else None, position if k in sliding else None)


@dataclass
class ArmSession:
    """One participant's arm: where it is, what is being recorded, which browser tabs show it."""

    participant: int
    q: np.ndarray
    clients: dict = field(default_factory=dict)  # viser client id -> (client, the arm's joint frames, gizmo)
    recording: bool = False
    t0: float = 0.0
    t: list = field(default_factory=list)
    samples: list = field(default_factory=list)
    take: dict | None = None
    playing: bool = False
    tab: str | None = None  # the browser tab that drives this arm (the page's own id for itself); None: any
    lock: threading.RLock = field(default_factory=threading.RLock)
    #: viser client id -> ({target: (sphere, disc, label, ring)}, the start's label, {target: its letter or None})
    marks: dict = field(default_factory=dict)
    shown: tuple = (None, False, None)  # what the markers show: the target the cup is at, the start's label, the chosen
    chosen: str | None = None  # the target chosen for the demonstrations now (the view shows it)
    up: np.ndarray = field(default_factory=lambda: UP.copy())  # the cup's up axis last asked for (the rings' tilt)
    missed: np.ndarray | None = None  # the point the IK's fallback last failed to reach (not tried again at once)
    beyond: bool = False  # the sign shows that the cup cannot follow the handle
    signs: dict = field(default_factory=dict)  # viser client id -> (ball, label, plumb line, shadow, footprint)
    visual: dict | None = None  # the explanation the scene shows (the view's "visual"), if any
    drawn: dict = field(default_factory=dict)  # viser client id -> the explanation's scene handles there
    showing: str | None = None  # the path of the counterfactual pair being shown: "matters", "ignored" or None
    grab: bool = True  # the cup's handles are shown (the screen has something to drag)
    dragging: bool = False  # between a drag's first start and its end (each logged once)
    #: the cup's path in the take being recorded or held (points :data:`~asqrl.study.arm.recording.TRAIL_STEP` apart)
    trail: list = field(default_factory=list)
    trails: dict = field(default_factory=dict)  # viser client id -> the take's path drawn there
