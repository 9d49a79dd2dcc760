"""The study's arm in the browser: a 3D scene per participant (viser), dragged by its cup, recorded on buttons.

A :class:`ArmView` runs a viser server on 127.0.0.1 only; the study server
reaches it for the participant's page through :mod:`asqrl.study.server` (which
serves viser's client and relays its websocket behind a per-participant key), so
the 3D view needs no second open port and no unauthenticated connection.

Every participant has one :class:`ArmSession`: the arm's configuration, the take
being recorded and the viser clients (browser tabs) that show it. Dragging the
cup's gizmo (position and tilt) moves the arm through the chain's damped least
squares IK (:meth:`asqrl.robots.Chain.inverse_kinematics`, the cup's up axis
towards the gizmo's); while recording, every configuration reached is a sample
(time since the start, joint angles). A take is kept until it is submitted or
redone; the page submits it by its id, and the server records the take it holds
(never samples the page sends) through the same checks and featurisation as any
other recording.

In a Visual condition the scene also shows the robot's explanation
(:meth:`ArmView.explain`, the view's ``"visual"`` payload from
:func:`asqrl.explanation.visual_payload`): its current best trajectory as a trace
coloured by the uncertain feature's value (:func:`trace_colours`: red at the
feature's low end, blue at its high end), the region where the feature counts drawn
translucent, and on "Show me" (:meth:`ArmView.show_pair`) the counterfactual pair,
one path after the other, the arm moving along each as it is drawn.
"""

from __future__ import annotations

import contextlib
import io
import re
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import AsqError
from .takes import TakeRules

UP = np.array([0.0, 0.0, 1.0])
CAMERA_FOV = 0.6  # vertical field of view, radians: narrow, so that the wide view is not distorted at its sides
#: the default camera (:meth:`ArmView.default_camera`): across the table from the robot, beyond the targets, turned
#: this far towards the side away from the person and looking down this steeply, so that the targets read
#: A to H from left to right and the cup, in front of the arm, shows every handle of its gizmo
CAMERA_SWING = np.radians(15.0)
CAMERA_ELEVATION = np.radians(47.0)
CAMERA_MARGIN = 0.08  # of the view's half-width and half-height, left free around the scene
CAMERA_ASPECT = 1050 / 460  # the study page's 3D view at 1280 pixels wide, until a tab reports its own
GIZMO_SCALE = 0.26
#: how near (metres, tool position to target) the cup must be to count as at a target (:meth:`ArmView.at_target`),
#: unless the study file says otherwise (``[demonstrations] target_tolerance``, which the server hands the view)
TARGET_TOLERANCE = TakeRules().target_tolerance
BLUE, GREEN = (40, 110, 220), (30, 170, 70)
IK_ITERATIONS = 25  # per round, warm-started from the previous configuration
IK_ROUNDS = 6
IK_TOLERANCE = 1e-3  # metres
MAX_TAKE_S = 120.0
MAX_LIFT = 0.4  # metres above the table top: the highest the cup is taken
#: the explanation's colour scale from the feature's low end to its high end (ColorBrewer's RdYlBu: red, pale
#: yellow, blue, which stay apart for the common colour blindnesses); the page's legend draws the same three
SCALE = np.array([(215, 48, 39), (254, 224, 144), (69, 117, 180)], dtype=float)
REGION = (240, 130, 40)  # the region where the feature counts: translucent orange, unlike the targets' blue
#: the counterfactual pair's paths: "if it mattered" purple, "if it did not" teal (neither on the trace's scale)
PAIR = {"matters": (118, 42, 131), "ignored": (0, 150, 140)}
PAIR_SECONDS = 4.0  # how long the arm takes along each path of the pair
TRACE_WIDTH = 0.008  # metres: the trace's thickness; its waypoints are dots twice as wide


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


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
        self.meshes: list[tuple[str, bytes]] = []
        for link, mesh in scene.geometry.items():
            placed = mesh.copy()  # the geometry's fixed offset from its link, applied once
            placed.apply_transform(self.urdf.get_transform(link, scene.graph.transforms.parents[link]))
            buffer = io.BytesIO()
            placed.export(buffer, file_type="glb")
            self.meshes.append((_viser_name_from_frame(scene, link, self.root), buffer.getvalue()))
        self._lock = threading.Lock()  # yourdfpy keeps one configuration: one pose at a time

    def poses(self, q: np.ndarray) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """Each joint frame's (wxyz, position) relative to its parent at configuration ``q``."""
        from viser import transforms

        with self._lock:
            self.urdf.update_cfg(np.asarray(q, dtype=float))
            out = []
            for joint in self.joints:
                t = self.urdf.get_transform(joint.child, joint.parent)
                out.append((tuple(transforms.SO3.from_matrix(t[:3, :3]).wxyz), tuple(t[:3, 3])))
        return out

    def add_to(self, scene, q: np.ndarray) -> list:
        """The arm in one tab's scene at ``q``; returns its joint frames (for :meth:`pose`)."""
        scene.add_frame(self.root, show_axes=False)
        frames = [scene.add_frame(name, show_axes=False, wxyz=wxyz, position=position)
                  for name, (wxyz, position) in zip(self.frames, self.poses(q))]
        for name, glb in self.meshes:
            scene.add_glb(name, glb)
        return frames

    @staticmethod
    def pose(frames: list, poses: list) -> None:
        """Move one tab's joint frames to ``poses`` (from :meth:`poses`)."""
        for frame, (wxyz, position) in zip(frames, poses):
            frame.wxyz, frame.position = wxyz, position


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
    marks: dict = field(default_factory=dict)  # viser client id -> ({target: (sphere, disc, label)}, start's label)
    shown: tuple = (None, False)  # what the tabs' markers show: the target the cup is at, the start's label
    visual: dict | None = None  # the explanation the scene shows (the view's "visual"), if any
    drawn: dict = field(default_factory=dict)  # viser client id -> the explanation's scene handles there
    showing: str | None = None  # the path of the counterfactual pair being shown: "matters", "ignored" or None
    grab: bool = True  # the cup's handles are shown (the screen has something to drag)


def trace_colours(values, low: float | None = None, high: float | None = None) -> np.ndarray:
    """(n, 3) RGB colours (0-255) of a feature's values on :data:`SCALE`: ``low`` red, ``high`` blue, between
    them through pale yellow (by default the values' own range; a flat trace is all yellow)."""
    v = np.asarray(values, dtype=float)
    low = float(np.min(v)) if low is None else float(low)
    high = float(np.max(v)) if high is None else float(high)
    x = np.clip((v - low) / (high - low), 0.0, 1.0) if high > low else np.full(v.shape, 0.5)
    return np.stack([np.interp(x, [0.0, 0.5, 1.0], SCALE[:, c]) for c in range(3)], axis=-1).round()


def _segments(points: np.ndarray) -> np.ndarray:
    """(n, k) points as the (n - 1, 2, k) segments of the path through them."""
    return np.stack([points[:-1], points[1:]], axis=1)


def _clip_to_box(polygon: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The part of a convex (n, 2) polygon inside the box ``low``-``high`` (Sutherland-Hodgman, one edge of
    the box at a time); fewer than 3 points when they do not overlap."""
    for axis, bound, sign in ((0, low[0], 1), (0, high[0], -1), (1, low[1], 1), (1, high[1], -1)):
        if len(polygon) == 0:
            break
        nxt = np.roll(polygon, -1, axis=0)
        a, b = sign * (polygon[:, axis] - bound), sign * (nxt[:, axis] - bound)
        out = []
        for p, q, da, db in zip(polygon, nxt, a, b):
            if da >= 0:
                out.append(p)
            if (da >= 0) != (db >= 0):
                out.append(p + (q - p) * da / (da - db))
        polygon = np.array(out).reshape(-1, 2)
    return polygon


class ArmView:
    """A viser server with one arm scene per participant; see the module's docstring."""

    def __init__(self, arm, tolerance: float = TARGET_TOLERANCE) -> None:
        try:
            import viser
            import yourdfpy  # noqa: F401
        except ImportError:
            raise AsqError("the arm in the browser needs viser and yourdfpy: pip install 'asqrl[study]'") from None
        self.arm, self.chain, self.scene = arm, arm.chain, arm.scene
        self.tolerance = tolerance  # metres: how near a target the cup shows "At C" (the study's target tolerance)
        self.start_q = self._start_configuration()
        self.model = ArmModel(self.scene.urdf)  # loaded once, shared by every tab
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own address, which no one should open
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.port = self.server.get_port()
        self._keys: dict[str, int] = {}
        self._sessions: dict[int, ArmSession] = {}
        self._lock = threading.RLock()
        self._admitted: dict[str, tuple[int, str]] = {}  # relay secret -> (participant, view key), used once
        self._client_keys: dict[int, str] = {}  # viser client id -> the view key its tab came with
        #: called with (participant, event, detail) for what the events log keeps (grabs, interrupted takes)
        self.on_event = None
        self._building = threading.Lock()  # a scene costs ~0.2 s of Python (the URDF's meshes): built one by one
        self.scene_seconds: list[float] = []  # how long each tab waited for its scene (benchmarks read it)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    # -- participants and their keys ------------------------------------------------------------
    def key_for(self, participant: int) -> str:
        """The random key of this participant's 3D view (one per participant while the server runs)."""
        with self._lock:
            for key, who in self._keys.items():
                if who == participant:
                    return key
            key = secrets.token_urlsafe(24)
            self._keys[key] = participant
            return key

    def participant_for(self, key: str) -> int | None:
        """The participant of a key, compared in constant time."""
        found = None
        with self._lock:
            for stored, who in self._keys.items():
                if secrets.compare_digest(stored.encode(), key.encode()):
                    found = who
        return found

    def holds(self, key: str) -> bool:
        """Is ``key`` (already checked by :meth:`participant_for`) still valid? False once revoked."""
        with self._lock:
            return key in self._keys

    def revoke(self, participant: int) -> None:
        """The participant's link was re-issued: their view's key stops working and every tab on it is closed
        by the relay at its next frame; the next :meth:`key_for` is a fresh one."""
        with self._lock:
            for key in [k for k, who in self._keys.items() if who == participant]:
                del self._keys[key]
            for secret in [s for s, who in self._admitted.items() if who == participant]:
                del self._admitted[secret]

    def session(self, participant: int) -> ArmSession:
        with self._lock:
            if participant not in self._sessions:
                self._sessions[participant] = ArmSession(participant, self.start_q.copy())
            return self._sessions[participant]

    def admit(self, participant: int, key: str = "") -> str:
        """A fresh secret the relay presents on its connection to viser, so that viser's next client with it is
        ``participant``'s, on view ``key`` (see :mod:`asqrl.study.relay`)."""
        secret = secrets.token_urlsafe(32)
        with self._lock:
            self._admitted[secret] = (participant, key)
        return secret

    def claim(self, participant: int, tab: str | None) -> str:
        """Browser tab ``tab`` drives the participant's arm from now on; returns the view key for it.

        A different tab than the driving one takes over: the other's view key is revoked (the relay closes
        that tab's 3D view at its next frame) and a take being recorded there ends, kept but not submitted
        (``interrupted``). The same tab again (a reload keeps its id) keeps its key. ``None``: no tab named
        (scripts), nothing changes hands."""
        session = self.session(participant)
        with session.lock:
            if tab is not None and session.tab not in (None, tab):
                self.revoke(participant)
                if session.recording:
                    self._stop(session, interrupted="the study was opened in another tab")
            if tab is not None:
                session.tab = tab
        return self.key_for(participant)

    def drives(self, participant: int, tab: str | None) -> bool:
        """May tab ``tab`` (None: unnamed) record on the participant's arm? Only the driving one may."""
        session = self.session(participant)
        with session.lock:
            return tab is None or session.tab in (None, tab)

    def forget(self, secret: str) -> None:
        """The relay's connection has ended: its secret admits nobody any more."""
        with self._lock:
            self._admitted.pop(secret, None)

    def _participant_of(self, client) -> int | None:
        """Whose connection this viser client is: the participant of the secret in its handshake, if issued.

        viser 1.1.1 exposes no public way to read a connection's request; its websocket server keeps the
        connection by client id (``_live_connections``), whose handshake carries the relay's header. The
        version is pinned and a test fails if this ever stops finding the secret.
        """
        from .relay import RELAY_HEADER

        connection = getattr(self.server._websock_server, "_live_connections", {}).get(client.client_id)
        request = getattr(connection, "request", None)
        secret = request.headers.get(RELAY_HEADER) if request is not None else None
        if not secret:
            return None
        with self._lock:
            for issued in list(self._admitted):
                if secrets.compare_digest(issued.encode(), secret.encode()):
                    participant, key = self._admitted.pop(issued)
                    self._client_keys[client.client_id] = key
                    return participant
        return None

    # -- viser callbacks -----------------------------------------------------------------------
    def _on_connect(self, client) -> None:
        participant = self._participant_of(client)
        if participant is None:  # not through the relay, or a secret already used: nothing to show
            return
        asked = time.monotonic()
        with self._building:  # one scene at a time: many tabs opening at once must not starve the API's threads
            self._build(participant, client)
        self.scene_seconds.append(time.monotonic() - asked)  # from the tab's first camera message to its scene

    def _on_disconnect(self, client) -> None:
        """A tab went away (closed, reloaded, back/forward, its network lost): if it was the driving tab's view
        and a take was being recorded, the take ends there, kept but not submitted (``interrupted``)."""
        with self._lock:
            key = self._client_keys.pop(client.client_id, None)
            current = key is not None and key in self._keys
            sessions = list(self._sessions.values())
        for session in sessions:
            with session.lock:
                session.marks.pop(client.client_id, None)
                session.drawn.pop(client.client_id, None)
                if session.clients.pop(client.client_id, None) is not None and current and session.recording:
                    self._stop(session, interrupted="the page was closed or reloaded")

    def _build(self, participant: int, client) -> None:
        """The scene of one browser tab: the table, the labelled objects, the targets and the start on the table,
        the arm and the cup's gizmo, seen from :meth:`default_camera`.

        The gizmo has its arrows (one axis each), its plane squares (the one between the red and green arrows
        moves the cup over the table, height kept) and its rings (tilt), turned to face the default camera
        (:meth:`_gizmo_wxyz`); it is drawn over the arm
        (``depth_test=False``), so the gripper, which sits right above the cup, hides none of it, and at the end
        of every drag it goes back onto the cup, wherever the arm could take the cup.
        """
        session = self.session(participant)
        client.gui.configure_theme(control_layout="floating", control_width="small", show_logo=False,
                                   show_share_button=False)
        self._aim(client)
        scene, sc = client.scene, self.scene
        scene.add_box("/table", color=(200, 180, 150), dimensions=(*sc.table_size, sc.table_thickness),
                      position=(*sc.table_center, sc.table_top - sc.table_thickness / 2))
        for name, obj in sc.objects.items():
            self._add_object(scene, name, obj)
        with session.lock:
            q = session.q.copy()
        shown = (None, self._shows(q)[1])
        marks = {}
        for name, xyz in sc.endpoints.targets.items():
            marks[name] = self._add_marker(scene, f"/targets/{name}", np.asarray(xyz, dtype=float), name, BLUE)
        start = self._add_marker(scene, "/start", self._start_position(), "start", GREEN, shown[1])[2]
        frames = self.model.add_to(scene, q)
        with session.lock:
            grab = session.grab and not session.playing
        gizmo = scene.add_transform_controls("/cup", scale=GIZMO_SCALE, line_width=3.0, depth_test=False,
                                             position=tuple(self._tool(q)), wxyz=tuple(self._gizmo_wxyz(q)),
                                             visible=grab)
        gizmo.on_update(lambda event, s=session: self._dragged(s, event.target, event.phase))
        with session.lock:
            session.clients[client.client_id] = (client, frames, gizmo)
            session.marks[client.client_id] = (marks, start)
            self._mark((marks, start), shown, self._shows(session.q))
            self._draw_explanation(client, session)
        if client.client_id not in self.server.get_clients():  # the tab closed while its scene was built
            with session.lock:
                session.clients.pop(client.client_id, None)
                session.marks.pop(client.client_id, None)
                session.drawn.pop(client.client_id, None)

    # -- the explanation (a Visual condition) ------------------------------------------------------
    def explain(self, participant: int, visual: dict | None) -> bool:
        """Show ``visual`` (the view's ``"visual"`` payload; None: nothing) in every tab of the participant's
        scene, and in those opened later; returns whether it changed what the scene shows."""
        session = self.session(participant)
        with session.lock:
            if visual == session.visual:
                return False
            session.visual = visual
            for client, _, _ in list(session.clients.values()):
                self._draw_explanation(client, session)
            return True

    def grabbable(self, participant: int, on: bool) -> None:
        """Show the cup's handles in every tab (``on``: a screen where the cup is dragged) or hide them (the
        robot's request: nothing to drag there, and the handles would hide the start of its trace)."""
        session = self.session(participant)
        with session.lock:
            session.grab = on
            for _, _, gizmo in list(session.clients.values()):
                gizmo.visible = on and not session.playing

    def _draw_explanation(self, client, session: ArmSession) -> None:
        """Draw the session's explanation in one tab's scene, replacing what was drawn there before (the caller
        holds the session's lock): the trace, coloured point by point (:func:`trace_colours`), and the region."""
        for handle in session.drawn.pop(client.client_id, {}).values():
            handle.remove()
        visual = session.visual
        if not visual:
            return
        scene, drawn = client.scene, {}
        trace = visual.get("trace") or {}
        points = np.asarray(trace.get("points") or [], dtype=float).reshape(-1, 3)
        if len(points) >= 2:
            values = np.asarray(trace.get("values") or [], dtype=float)
            colours = (trace_colours(values, trace.get("low"), trace.get("high")) if len(values) == len(points)
                       else np.tile(SCALE[1], (len(points), 1))).astype(np.uint8)
            drawn["trace"] = scene.add_line_segments("/explanation/trace", _segments(points), _segments(colours),
                                                     thickness=TRACE_WIDTH)
            drawn["dots"] = scene.add_point_cloud("/explanation/trace-dots", points, colours,
                                                  point_size=2.5 * TRACE_WIDTH, point_shape="circle")
        drawn.update(self._draw_region(scene, visual.get("region") or {}))
        session.drawn[client.client_id] = drawn

    def _draw_region(self, scene, region: dict) -> dict:
        """The region where the feature counts (:func:`asqrl.explanation.visual_payload`'s ``region``), translucent:
        a distance's cap around its object as the part of the table within it (in the table's plane; a ball for
        a distance in 3D; nothing when uncapped), a height's band as a slab over the table; nothing for a tilt
        (the trace's colours show it)."""
        sc, kind = self.scene, region.get("kind")
        top = sc.table_top + 0.003
        if kind == "distance" and region.get("centre") is not None and region.get("radius"):
            centre, radius = np.asarray(region["centre"], dtype=float), float(region["radius"])
            if not np.isfinite(radius):
                return {}
            if region.get("plane", "xy") != "xy":
                return {"region": scene.add_icosphere("/explanation/region", radius=radius, color=REGION,
                                                      opacity=0.18, position=tuple(centre))}
            angle = np.linspace(0.0, 2 * np.pi, 97)[:-1]
            circle = centre[:2] + radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
            polygon = _clip_to_box(circle, sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2)
            if len(polygon) < 3:
                return {}
            flat = np.column_stack([polygon, np.full(len(polygon), top)])
            middle = np.array([*polygon.mean(axis=0), top])
            n = len(flat)
            faces = np.column_stack([np.full(n, n), np.arange(n), (np.arange(n) + 1) % n])
            ring = np.stack([flat, np.roll(flat, -1, axis=0)], axis=1)
            return {"region": scene.add_mesh_simple("/explanation/region", np.vstack([flat, middle]), faces,
                                                    color=REGION, opacity=0.28, side="double"),
                    "edge": scene.add_line_segments("/explanation/region-edge", ring,
                                                    np.full(ring.shape, REGION, dtype=np.uint8), thickness=0.004)}
        if kind == "height" and region.get("band"):  # the band above the table top ("top") where paths start and end
            low = float(region.get("top", sc.table_top))
            high = min(low + float(region["band"]), sc.table_top + MAX_LIFT)
            return {"region": scene.add_box("/explanation/region", color=REGION, opacity=0.15,
                                            dimensions=(*sc.table_size, high - low),
                                            position=(*sc.table_center, (low + high) / 2))}
        return {}

    def show_pair(self, participant: int) -> None:
        """Play the explanation's counterfactual pair in the participant's scene: "if it mattered", then "if it
        did not", each path drawn as the arm moves along it (its joint path where the payload has one, else
        the cup's points reached by IK, upright), :data:`PAIR_SECONDS` each; the trace and the cup's handles are
        hidden meanwhile and back at the end, with the arm at the start. :meth:`state` says which path is showing."""
        session = self.session(participant)
        with session.lock:
            pair = (session.visual or {}).get("pair") or {}
            paths = [(which, pair[which]) for which in PAIR if isinstance(pair.get(which), dict)]
            if not paths:
                raise AsqError("the robot has no counterfactual pair to show here")
            if session.recording:
                raise AsqError("a take is being recorded: press Stop first")
            if session.playing:
                raise AsqError("wait until the robot has finished showing its trajectory")
            session.playing = True

        def gizmos(visible: bool) -> None:  # nothing to drag while the robot shows it: the cup's handles hide
            for _, _, gizmo in list(session.clients.values()):
                gizmo.visible = visible

        def run() -> None:
            try:
                with session.lock:
                    gizmos(False)
                for which, path in paths:
                    points = np.asarray(path.get("points") or [], dtype=float).reshape(-1, 3)
                    joints = path.get("q")
                    if len(points) < 2:
                        continue
                    q = self.start_q.copy()
                    for k in range(1, len(points) + 1):
                        q = (np.asarray(joints[k - 1], dtype=float) if joints and len(joints) == len(points)
                             else self._ik(q, points[k - 1], UP))
                        with session.lock:
                            session.showing, session.q = which, q
                            self._show(session, q, move_gizmo=True)
                            self._draw_path(session, which, points[:max(k, 2)])
                        time.sleep(PAIR_SECONDS / len(points))
                    time.sleep(0.8)
            finally:
                with session.lock:
                    session.playing, session.showing = False, None
                    session.q = self.start_q.copy()
                    self._show(session, session.q, move_gizmo=True)
                    gizmos(session.grab)
                    for client, _, _ in list(session.clients.values()):
                        self._draw_explanation(client, session)  # the pair's paths go, the trace comes back

        threading.Thread(target=run, daemon=True).start()

    def _draw_path(self, session: ArmSession, which: str, points: np.ndarray) -> None:
        """One path of the counterfactual pair, as far as the arm has come, in every tab (the trace hidden)."""
        words = {"matters": "if it mattered", "ignored": "if it did not matter"}[which]
        for client, _, _ in list(session.clients.values()):
            drawn = session.drawn.setdefault(client.client_id, {})
            for name in ("trace", "dots"):
                if name in drawn:
                    drawn[name].visible = False
            segments = _segments(points)
            colours = np.full(segments.shape, PAIR[which], dtype=np.uint8)
            top = tuple(points[int(np.argmax(points[:, 2]))] + [0.0, 0.0, 0.03])  # its label: over its highest point
            if which in drawn:
                drawn[which].points, drawn[which].colors = segments, colours
                drawn[f"{which}-label"].position = top
            else:
                drawn[which] = client.scene.add_line_segments(f"/explanation/{which}", segments, colours,
                                                              thickness=1.5 * TRACE_WIDTH)
                drawn[f"{which}-label"] = client.scene.add_label(f"/explanation/{which}-label", words, position=top,
                                                                 font_screen_scale=1.3, anchor="bottom-center")

    def _label(self, name: str) -> str:
        """What the robot calls an object: the end of the first feature's description that names it, from its
        last "the" ("distance to the person": "the person"), else the object's name."""
        for feature in self.scene.features:
            if feature.get("object") == name:
                found = re.search(r"\bthe\s+(?!.*\bthe\s).+$", str(feature.get("description", "")))
                if found:
                    return found.group(0).strip()
        return name

    def _add_object(self, scene, name: str, obj) -> None:
        """One object of the scene, labelled with the robot's words for it; a person is a body and a head."""
        size = np.asarray(obj.size, dtype=float)
        base = np.asarray(obj.position, dtype=float)
        color = tuple(int(255 * c) for c in obj.color)
        if obj.shape == "person":  # legs, a shirt with arms, a head: someone standing, shoulders along the wider side
            h, wide = size[2], int(size[1] > size[0])
            across = np.eye(3)[wide]
            legs, torso, head = 0.47 * h, 0.32 * h, 0.065 * h
            shirt = (70, 120, 180)
            scene.add_box(f"/objects/{name}/legs", color=(60, 65, 80), dimensions=tuple(size * [0.55, 0.55, 0.0]
                                                                                        + [0.0, 0.0, legs]),
                          position=tuple(base + [0.0, 0.0, legs / 2]))
            scene.add_box(f"/objects/{name}/torso", color=shirt, dimensions=tuple(size * [0.7, 0.7, 0.0]
                                                                                  + [0.0, 0.0, torso]),
                          position=tuple(base + [0.0, 0.0, legs + torso / 2]))
            arm = np.array([0.07, 0.07, 0.85 * torso])
            for sign in (-1, 1):
                scene.add_box(f"/objects/{name}/arm{sign + 1}", color=shirt, dimensions=tuple(arm),
                              position=tuple(base + sign * (0.35 * size[wide] + 0.045) * across
                                             + [0.0, 0.0, legs + torso - arm[2] / 2]))
            top = legs + torso
            scene.add_icosphere(f"/objects/{name}/head", radius=head, color=color,
                                position=tuple(base + [0.0, 0.0, top + 1.1 * head]))
            label, anchor = base + [0.0, 0.0, top + 2.3 * head], "bottom-center"
        else:
            scene.add_box(f"/objects/{name}", color=color, dimensions=tuple(size),
                          position=tuple(base + [0.0, 0.0, size[2] / 2]))
            label, anchor = base + [0.0, 0.0, size[2] + 0.005], "center-center"  # on it: clear of the targets' letters
        scene.add_label(f"/objects/{name}-label", self._label(name), position=tuple(label), font_screen_scale=1.3,
                        anchor=anchor)

    def _add_marker(self, scene, path: str, xyz: np.ndarray, text: str, color, labelled: bool = True) -> tuple:
        """A place the cup goes: a sphere where the cup's tool point would be, a disc of the target's tolerance on
        the table under it (seen from any view, never hidden under the arm), a stem between them, and a label on
        the table in front of the disc (above the sphere, it would cover the objects' labels)."""
        floor = np.array([xyz[0], xyz[1], 0.002])
        sphere = scene.add_icosphere(path, radius=0.014, color=color, position=tuple(xyz))
        disc = scene.add_cylinder(f"{path}-disc", radius=self.tolerance, height=0.004, color=color, opacity=0.55,
                                  position=tuple(floor))
        scene.add_cylinder(f"{path}-stem", radius=0.002, height=max(xyz[2], 1e-3), color=color,
                           position=tuple((floor + xyz) / 2))
        back = self._view_axes()[0]
        toward = back * [1.0, 1.0, 0.0] / np.linalg.norm(back[:2])  # in the default view, the label hangs below
        label = scene.add_label(f"{path}-label", text, position=tuple(floor + (self.tolerance + 0.005) * toward),
                                font_screen_scale=1.3, anchor="top-center", visible=labelled)
        return sphere, disc, label

    def _shows(self, q: np.ndarray) -> tuple[str | None, bool]:
        """What the markers show with the arm at ``q``: the target the cup is at, and the start's label, shown
        only once the cup's gizmo has left it (until then the gizmo marks the start, and the label would hide it)."""
        return self._at(q), bool(np.linalg.norm((self._tool(q) - self._start_position())[:2]) > GIZMO_SCALE)

    @staticmethod
    def _mark(tab: tuple, was: tuple, now: tuple) -> None:
        """Change one tab's markers from showing ``was`` to ``now`` (see :meth:`_shows`): the target the cup is
        at is green, larger and labelled "At C"."""
        marks, start = tab
        if was[0] in marks and was[0] != now[0]:
            sphere, disc, label = marks[was[0]]
            sphere.color, sphere.scale, disc.color, label.text = BLUE, 1.0, BLUE, was[0]
        if now[0] in marks and was[0] != now[0]:
            sphere, disc, label = marks[now[0]]
            sphere.color, sphere.scale, disc.color, label.text = GREEN, 1.6, GREEN, f"At {now[0]}"
        if was[1] != now[1]:
            start.visible = now[1]

    # -- the camera -----------------------------------------------------------------------------
    def default_camera(self, aspect: float = CAMERA_ASPECT) -> tuple[np.ndarray, np.ndarray]:
        """The study's camera (position, look-at) for a view of width/height ``aspect``: the whole table, every
        target with its label, the start, the objects above the table and the arm in its start pose in view.

        Computed from the scene, not fixed: it looks back along the robot's way to the targets (robot base to the
        targets' centre), turned :data:`CAMERA_SWING` towards the side away from the person (or the objects) and
        :data:`CAMERA_ELEVATION` down, and backs off just far enough that every point fits with
        :data:`CAMERA_MARGIN` to spare, centred.
        """
        back, right, up = self._view_axes()
        points = self._framed()
        ty = np.tan(CAMERA_FOV / 2) * (1 - CAMERA_MARGIN)
        tx = ty * float(np.clip(aspect, 0.5, 4.0))
        centre = (points.min(axis=0) + points.max(axis=0)) / 2
        for _ in range(6):  # back off to fit, then centre the picture; a few rounds settle both
            r = points - centre
            near, x, y = r @ back, r @ right, r @ up
            distance = float(np.max(np.maximum(near + np.abs(x) / tx, near + np.abs(y) / ty)))
            depth = distance - near
            u, v = x / depth, y / depth
            centre = centre + distance * (right * (u.max() + u.min()) / 2 + up * (v.max() + v.min()) / 2)
        return centre + distance * back, centre

    def _view_axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The default camera's axes (see :meth:`default_camera`): from the look-at point towards the camera, the
        screen's right and its up, in the world frame."""
        sc = self.scene
        ahead = self._targets().mean(axis=0)[:2]
        ahead = ahead / np.linalg.norm(ahead) if np.linalg.norm(ahead) > 1e-6 else np.array([1.0, 0.0])
        side = np.array([-ahead[1], ahead[0]])
        people = [o.position[:2] for o in sc.objects.values() if o.shape == "person"]
        crowd = np.mean(people or [o.position[:2] for o in sc.objects.values()] or [sc.table_center - side], axis=0)
        if np.dot(crowd - sc.table_center, side) > 0:
            side = -side
        flat = np.cos(CAMERA_SWING) * ahead + np.sin(CAMERA_SWING) * side
        back = np.array([*(np.cos(CAMERA_ELEVATION) * flat), np.sin(CAMERA_ELEVATION)])
        right = np.cross(-back, UP)
        right /= np.linalg.norm(right)
        return back, right, np.cross(right, -back)

    def _targets(self) -> np.ndarray:
        ends = self.scene.endpoints
        return np.array(list(ends.targets.values()) or [self._start_position()], dtype=float)

    def _framed(self) -> np.ndarray:
        """(n, 3) points the default camera shows: table corners, the targets and the start with room for their
        labels, the objects' boxes above the table top, the arm's links at the start."""
        sc = self.scene
        half = sc.table_size / 2
        corners = [[sc.table_center[0] + i * half[0], sc.table_center[1] + j * half[1], sc.table_top]
                   for i in (-1, 1) for j in (-1, 1)]
        marks = np.vstack([self._targets(), self._start_position()[None]])
        back = self._view_axes()[0]
        labels = marks * [1.0, 1.0, 0.0] + 0.1 * back * [1.0, 1.0, 0.0] / np.linalg.norm(back[:2])
        boxes = []
        for obj in sc.objects.values():
            low, size = np.asarray(obj.position, dtype=float), np.asarray(obj.size, dtype=float)
            for i in (-0.5, 0.5):
                for j in (-0.5, 0.5):
                    for k in (0.0, 1.0):
                        boxes.append([low[0] + i * size[0], low[1] + j * size[1], max(low[2] + k * size[2], sc.table_top)])
        links = self.arm.tool_frames(self.start_q)[0][:, None, :] + np.array([[-1, -1, 0], [1, 1, 0], [-1, 1, 0],
                                                                               [1, -1, 0]]) * 0.08  # their girth
        return np.vstack([corners, marks, marks + [0.0, 0.0, 0.03], labels, boxes, links.reshape(-1, 3)])

    def _aim(self, client) -> None:
        """Point one tab's camera at the default view for its own width and height, and bound its zoom."""
        try:
            width, height = client.camera.image_width, client.camera.image_height
        except AssertionError:  # no camera message from the tab yet
            width = height = 0
        position, look_at = self.default_camera(width / height if width and height else CAMERA_ASPECT)
        distance = float(np.linalg.norm(position - look_at))
        camera = client.camera
        camera.fov = CAMERA_FOV
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.max_orbit_distance = 2.5 * distance  # never so far out that the scene is a speck
        camera.min_orbit_distance = 0.15
        camera.position = tuple(position)
        camera.look_at = tuple(look_at)

    def reset_camera(self, participant: int) -> None:
        """Put every tab of the participant back to the study's default camera (the page's "Reset view")."""
        session = self.session(participant)
        with session.lock:
            clients = [client for client, _, _ in session.clients.values()]
        for client in clients:
            self._aim(client)

    def at_target(self, participant: int) -> str | None:
        """The target the participant's cup is at: the nearest within :attr:`tolerance` of the tool's
        position (straight-line distance, height included), or None."""
        session = self.session(participant)
        with session.lock:
            return self._at(session.q)

    def _at(self, q: np.ndarray) -> str | None:
        targets = self.scene.endpoints.targets
        if not targets:
            return None
        names = list(targets)
        gap = np.linalg.norm(np.array([targets[n] for n in names], dtype=float) - self._tool(q), axis=1)
        nearest = int(np.argmin(gap))
        return names[nearest] if gap[nearest] <= self.tolerance else None

    # -- moving, recording, playing ------------------------------------------------------------
    def _ik(self, q: np.ndarray, position: np.ndarray, up: np.ndarray) -> np.ndarray:
        axis = "xyz".index(self.scene.upright)
        out = q[None]
        for _ in range(IK_ROUNDS):  # a few iterations at a time: small moves stop early, big jumps get more
            out, err = self.chain.inverse_kinematics(position[None], out, link=self.scene.tool, axis=axis,
                                                     direction=up, iterations=IK_ITERATIONS)
            if err[0] < IK_TOLERANCE:
                break
        return out[0]

    def _start_position(self) -> np.ndarray:
        ends = self.scene.endpoints
        return np.asarray(ends.start if ends.start is not None else ends.box.mean(axis=1), dtype=float)

    def _start_configuration(self, candidates: int = 32, steps: int = 20) -> np.ndarray:
        """The arm's pose at the start: of several IK solutions (tool at the start, upright), the one from which
        dragging the cup straight to every target keeps up best (joint limits stop some of them halfway)."""
        from ..envs.arm.pool import reach

        start = self._start_position()
        q, ok = reach(self.chain, self.scene, start[None].repeat(candidates, axis=0), np.random.default_rng(0))
        if not ok.any():
            raise AsqError("the arm cannot reach the scene's start position upright")
        q = q[ok]
        goals = np.array(list(self.scene.endpoints.targets.values()) or [start], dtype=float)
        n, m = len(q), len(goals)
        path_q = np.repeat(q, m, axis=0)
        goal = np.tile(goals, (n, 1))
        axis = "xyz".index(self.scene.upright)
        for s in np.linspace(0, 1, steps + 1)[1:]:
            path_q, err = self.chain.inverse_kinematics(start + s * (goal - start), path_q, link=self.scene.tool,
                                                        axis=axis, direction=UP, iterations=IK_ITERATIONS)
        worst = err.reshape(n, m).max(axis=1)
        return q[int(np.argmin(worst))]

    def _tool(self, q: np.ndarray) -> np.ndarray:
        return self.arm.tool_frames(q)[2]

    def _gizmo_wxyz(self, q: np.ndarray) -> np.ndarray:
        """The gizmo's orientation: its z axis along the cup's up axis, its red and green arrows level and 45
        degrees either side of the default camera's line of sight, so that from the default view both of its
        upright planes, with their squares and tilt rings, are seen half open rather than edge on."""
        back = self._view_axes()[0]
        yaw = np.arctan2(back[1], back[0]) - np.pi / 4
        w1, v1 = np.cos(yaw / 2), np.array([0.0, 0.0, np.sin(yaw / 2)])
        up = self.arm.tool_frames(q)[3][:, "xyz".index(self.scene.upright)]
        axis = np.cross(UP, up)
        s, c = np.linalg.norm(axis), float(np.dot(UP, up))
        if s < 1e-9:
            return np.array([w1, *v1])
        angle = np.arctan2(s, c)
        w0, v0 = np.cos(angle / 2), np.sin(angle / 2) * axis / s  # the tilt, after the yaw
        return np.array([w0 * w1 - v0 @ v1, *(w0 * v1 + w1 * v0 + np.cross(v0, v1))])

    def _show(self, session: ArmSession, q: np.ndarray, move_gizmo: bool = False) -> None:
        poses = self.model.poses(q) if session.clients else []
        for _, frames, gizmo in list(session.clients.values()):
            ArmModel.pose(frames, poses)
            if move_gizmo:
                gizmo.position, gizmo.wxyz = tuple(self._tool(q)), tuple(self._gizmo_wxyz(q))
        shows = self._shows(q)
        if shows != session.shown:  # the cup arrived at a target or left one, or left the start or came back
            for tab in list(session.marks.values()):
                self._mark(tab, session.shown, shows)
            session.shown = shows

    def move(self, participant: int, position, wxyz=None) -> np.ndarray:
        """Move the participant's cup towards ``position`` (and the tilt ``wxyz``); returns the arm's q."""
        session = self.session(participant)
        with session.lock:
            if session.playing:
                return session.q
            axis = "xyz".index(self.scene.upright)
            up = _rotation(wxyz)[:, 2] if wxyz is not None else self.arm.tool_frames(session.q)[3][:, axis]
            q = self._ik(session.q, self._on_table(np.asarray(position, dtype=float)), up)
            session.q = q
            if session.recording:
                now = time.monotonic() - session.t0
                if now > MAX_TAKE_S:
                    self._stop(session)
                else:
                    session.t.append(now)
                    session.samples.append(q.tolist())
            self._show(session, q)
            return q

    def _on_table(self, position: np.ndarray) -> np.ndarray:
        """Where the cup is asked to go, kept over the table and at most :data:`MAX_LIFT` above it: a handle dragged
        at a grazing angle can ask for a point metres away, and the arm would swing off after it."""
        sc = self.scene
        low, high = sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2
        return np.array([*np.clip(position[:2], low, high),
                         np.clip(position[2], sc.table_top, sc.table_top + MAX_LIFT)])

    def _dragged(self, session: ArmSession, gizmo, phase: str = "update") -> None:
        """A drag of the cup's gizmo (``phase``: viser's start, update or end); grabs and releases are events."""
        if phase == "start" and self.on_event is not None:
            self.on_event(session.participant, "grab", "recording" if session.recording else "")
        self.move(session.participant, np.asarray(gizmo.position), np.asarray(gizmo.wxyz))
        if phase == "end":  # the gizmo goes back onto the cup: where the arm took it, if not quite where it was pulled
            with session.lock:
                q = session.q
                gizmo.position, gizmo.wxyz = tuple(self._tool(q)), tuple(self._gizmo_wxyz(q))
                at = self._at(q)
            if self.on_event is not None:
                self.on_event(session.participant, "release", f"at {at}" if at else "")

    def record(self, participant: int, action: str, discard: bool = False) -> dict:
        """``start``, ``stop`` or ``redo`` (forget the take, back to the start) the participant's take.

        A take always starts with the cup at the start (the arm is put back there). Starting while a take is
        held throws that take away, so it needs ``discard`` (the page asks the participant first).
        """
        session = self.session(participant)
        with session.lock:
            if action == "start":
                if session.playing:
                    raise AsqError("wait until the robot has finished showing its trajectory")
                if session.recording:
                    raise AsqError("a take is being recorded already: press Stop first")
                if session.take is not None and not discard:
                    raise AsqError("a recorded take is held: submit it, or confirm that it is to be thrown away")
                session.q = self.start_q.copy()
                self._show(session, session.q, move_gizmo=True)
                session.recording, session.t0, session.take = True, time.monotonic(), None
                session.t, session.samples = [0.0], [session.q.tolist()]
            elif action == "stop":
                if not session.recording:
                    raise AsqError("nothing is being recorded")
                self._stop(session)
            elif action == "redo":
                session.recording, session.take, session.t, session.samples = False, None, [], []
                session.q = self.start_q.copy()
                self._show(session, session.q, move_gizmo=True)
            else:
                raise AsqError("action must be start, stop or redo")
            return self.state(participant)

    def _stop(self, session: ArmSession, interrupted: str | None = None) -> None:
        """End the take being recorded; ``interrupted`` says why, when the participant did not press Stop."""
        session.t.append(time.monotonic() - session.t0)
        session.samples.append(session.q.tolist())
        session.recording = False
        session.take = {"id": secrets.token_urlsafe(12), "t": session.t, "q": session.samples,
                        "interrupted": interrupted}
        session.t, session.samples = [], []
        if interrupted and self.on_event is not None:
            self.on_event(session.participant, "take interrupted", interrupted)

    def state(self, participant: int) -> dict:
        """What the page shows of the take: recording or not, and the take's length."""
        session = self.session(participant)
        with session.lock:
            take = session.take
            return {"recording": session.recording, "playing": session.playing, "showing": session.showing,
                    "views": len(session.clients),
                    "take": None if take is None else {"id": take["id"], "samples": len(take["t"]),
                                                       "duration_s": take["t"][-1] - take["t"][0],
                                                       "interrupted": take.get("interrupted")}}

    def take(self, participant: int) -> dict | None:
        """The recorded take (its id, t and q), if any."""
        session = self.session(participant)
        with session.lock:
            return None if session.take is None else dict(session.take)

    def submitted(self, participant: int) -> None:
        """The take is a demonstration now: forget it and put the arm back at the start."""
        self.record(participant, "redo")

    def play(self, participant: int, t: list[float], q: list[list[float]]) -> None:
        """Play a timed trajectory on the participant's arm (the robot's rollout), then return to the start."""
        session = self.session(participant)
        with session.lock:
            if session.playing or session.recording:
                return
            session.playing = True

        def run() -> None:
            begin = time.monotonic()
            try:
                for ti, qi in zip(t, q):
                    delay = begin + ti - t[0] - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    with session.lock:
                        session.q = np.asarray(qi, dtype=float)
                        self._show(session, session.q, move_gizmo=True)
                time.sleep(0.5)
            finally:
                with session.lock:
                    session.playing = False
                    session.q = self.start_q.copy()
                    self._show(session, session.q, move_gizmo=True)

        threading.Thread(target=run, daemon=True).start()

    def close(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()
