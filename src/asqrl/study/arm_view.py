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
"""

from __future__ import annotations

import contextlib
import io
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import AsqError

UP = np.array([0.0, 0.0, 1.0])
#: where the page's camera looks from and at (metres, robot base frame): behind and above the robot
CAMERA_POSITION = (-0.45, -0.75, 0.8)
CAMERA_LOOK_AT = (0.4, 0.0, 0.0)
CAMERA_FOV = 0.9  # vertical field of view, radians
GIZMO_SCALE = 0.18
IK_ITERATIONS = 25  # per round, warm-started from the previous configuration
IK_ROUNDS = 6
IK_TOLERANCE = 1e-3  # metres
MAX_TAKE_S = 120.0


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


class ArmView:
    """A viser server with one arm scene per participant; see the module's docstring."""

    def __init__(self, arm) -> None:
        try:
            import viser
            import yourdfpy  # noqa: F401
        except ImportError:
            raise AsqError("the arm in the browser needs viser and yourdfpy: pip install 'asqrl[study]'") from None
        self.arm, self.chain, self.scene = arm, arm.chain, arm.scene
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
                if session.clients.pop(client.client_id, None) is not None and current and session.recording:
                    self._stop(session, interrupted="the page was closed or reloaded")

    def _build(self, participant: int, client) -> None:
        """The scene of one browser tab: the table, the objects, the targets, the arm and the cup's gizmo."""
        session = self.session(participant)
        client.gui.configure_theme(control_layout="floating", control_width="small", show_logo=False,
                                   show_share_button=False)
        client.camera.position = CAMERA_POSITION
        client.camera.look_at = CAMERA_LOOK_AT
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.fov = CAMERA_FOV
        scene, sc = client.scene, self.scene
        scene.add_box("/table", color=(200, 180, 150), dimensions=(*sc.table_size, sc.table_thickness),
                      position=(*sc.table_center, -sc.table_thickness / 2))
        for name, obj in sc.objects.items():
            size = np.asarray(obj.size, dtype=float)
            centre = np.asarray(obj.position, dtype=float) + np.array([0.0, 0.0, size[2] / 2])
            scene.add_box(f"/objects/{name}", color=tuple(int(255 * c) for c in obj.color), dimensions=tuple(size),
                          position=tuple(centre))
            scene.add_label(f"/objects/{name}/label", name, position=(0.0, 0.0, size[2] / 2 + 0.05))
        for name, xyz in sc.endpoints.targets.items():
            scene.add_icosphere(f"/targets/{name}", radius=0.015, color=(40, 120, 220), position=tuple(xyz))
            scene.add_label(f"/targets/{name}/label", name, position=(0.0, 0.0, 0.04))
        scene.add_icosphere("/start", radius=0.012, color=(60, 170, 80), position=tuple(self._start_position()))
        with session.lock:
            q = session.q.copy()
        frames = self.model.add_to(scene, q)
        gizmo = scene.add_transform_controls("/cup", scale=GIZMO_SCALE, position=tuple(self._tool(q)),
                                             wxyz=tuple(self._gizmo_wxyz(q)), disable_sliders=True)
        gizmo.on_update(lambda event, s=session: self._dragged(s, event.target))
        with session.lock:
            session.clients[client.client_id] = (client, frames, gizmo)
        if client.client_id not in self.server.get_clients():  # the tab closed while its scene was built
            with session.lock:
                session.clients.pop(client.client_id, None)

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
        """The gizmo's orientation: world-aligned arrows, its z axis along the cup's up axis."""
        up = self.arm.tool_frames(q)[3][:, "xyz".index(self.scene.upright)]
        axis = np.cross(UP, up)
        s, c = np.linalg.norm(axis), float(np.dot(UP, up))
        if s < 1e-9:
            return np.array([1.0, 0.0, 0.0, 0.0])
        angle = np.arctan2(s, c)
        return np.array([np.cos(angle / 2), *(np.sin(angle / 2) * axis / s)])

    def _show(self, session: ArmSession, q: np.ndarray, move_gizmo: bool = False) -> None:
        poses = self.model.poses(q) if session.clients else []
        for _, frames, gizmo in list(session.clients.values()):
            ArmModel.pose(frames, poses)
            if move_gizmo:
                gizmo.position, gizmo.wxyz = tuple(self._tool(q)), tuple(self._gizmo_wxyz(q))

    def move(self, participant: int, position, wxyz=None) -> np.ndarray:
        """Move the participant's cup towards ``position`` (and the tilt ``wxyz``); returns the arm's q."""
        session = self.session(participant)
        with session.lock:
            if session.playing:
                return session.q
            axis = "xyz".index(self.scene.upright)
            up = _rotation(wxyz)[:, 2] if wxyz is not None else self.arm.tool_frames(session.q)[3][:, axis]
            q = self._ik(session.q, np.asarray(position, dtype=float), up)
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

    def _dragged(self, session: ArmSession, gizmo) -> None:
        self.move(session.participant, np.asarray(gizmo.position), np.asarray(gizmo.wxyz))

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
            return {"recording": session.recording, "playing": session.playing, "views": len(session.clients),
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
