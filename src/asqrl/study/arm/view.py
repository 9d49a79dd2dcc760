"""The study's arm in the browser: a 3D scene per participant (viser), dragged by its cup, recorded on buttons.

An :class:`ArmView` runs a viser server on 127.0.0.1 only; the study server
reaches it for the participant's page through :mod:`asqrl.study.server` (which
serves viser's client and relays its websocket behind a per-participant key,
:mod:`asqrl.study.arm.relay`), so the 3D view needs no second open port and no
unauthenticated connection.

Every participant has one :class:`~asqrl.study.arm.model.ArmSession`: the arm's
configuration, the take being recorded and the viser clients (browser tabs) that
show it. Dragging the cup's gizmo (position and tilt) moves the arm through the
chain's damped least squares IK (:meth:`asqrl.robots.Chain.inverse_kinematics`,
the cup's up axis towards the gizmo's); while recording, every configuration
reached is a sample (time since the start, joint angles). A take is kept until it
is submitted or redone; the page submits it by its id, and the server records the
take it holds (never samples the page sends) through the same checks and
featurisation as any other recording.

In a Visual condition the scene also shows the robot's explanation
(:meth:`ArmView.explain`, the view's ``"visual"`` payload from
:func:`asqrl.explanation.visual_payload`): its current best trajectory as a trace
coloured by the uncertain feature's value (:func:`~asqrl.study.arm.scene.trace_colours`:
red at the feature's low end, blue at its high end), the region where the feature
counts drawn translucent, and on "Show me" (:meth:`ArmView.show_pair`) the
counterfactual pair, one path after the other, the arm moving along each as it is drawn.

:class:`ArmView` is its jobs put together, one module each: admitting connections
and tabs (:mod:`~asqrl.study.arm.admission`), drawing the scene
(:mod:`~asqrl.study.arm.scene`), the camera (:mod:`~asqrl.study.arm.camera`),
dragging the cup and the IK (:mod:`~asqrl.study.arm.drag`), recording takes
(:mod:`~asqrl.study.arm.recording`) and playback (:mod:`~asqrl.study.arm.playback`).
"""

from __future__ import annotations

import contextlib
import io
import threading

from ...errors import AsqError
from .admission import Admission, SceneQueue
from .relay import Intake
from .camera import Camera
from .drag import TARGET_TOLERANCE, Drag, DragQueue
from .model import ArmModel, ArmSession
from .playback import Playback
from .reach import Reach
from .recording import Recording
from .scene import Scene


class ArmView(Admission, Scene, Camera, Drag, Recording, Playback):
    """A viser server with one arm scene per participant; see the module's docstring."""

    def __init__(self, arm, tolerance: float = TARGET_TOLERANCE) -> None:
        try:
            import viser
            import yourdfpy  # noqa: F401
        except ImportError:
            raise AsqError("the arm in the browser needs viser and yourdfpy: pip install 'asqrl[study]'") from None
        self.arm, self.chain, self.scene = arm, arm.chain, arm.scene
        self.tolerance = tolerance  # metres: how near a target the cup shows "At C" (the study's target tolerance)
        self._tool_poses: dict[bytes, tuple] = {}  # the tool poses of configurations met: see Drag._tool_pose
        self.start_q = self._start_configuration()
        #: the drag's IK in tiers, with its map of the poses over the table (computed here, about 0.3 s)
        self.reach = Reach(self.chain, *self._reach_bounds(), self.start_q, self.scene.tool,
                           "xyz".index(self.scene.upright))
        self.model = ArmModel(self.scene.urdf)  # loaded once, shared by every tab
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its own address, which no one should open
            self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.port = self.server.get_port()
        self._keys: dict[str, int] = {}
        self._sessions: dict[int, ArmSession] = {}
        self._lock = threading.RLock()
        self._admitted: dict[str, tuple[int, str]] = {}  # relay secret -> (participant, view key), used once
        self._client_keys: dict[int, str] = {}  # viser client id -> the view key its tab came with
        #: participant -> {ticket: (view key, stop)}: their websockets being relayed now (see :meth:`enter`)
        self._sockets: dict[int, dict] = {}
        self._inbound: dict[int, dict] = {}  # participant -> the relay's budgets (see Sockets.inbound)
        self.intake = Intake()  # what the relay reads from all tabs together (see Sockets)
        #: called with (participant, event, detail) for what the events log keeps (grabs, interrupted takes)
        self.on_event = None
        self.scenes = SceneQueue(self._build_queued)  # the tabs' scenes, built one at a time, newcomers first
        self.scene_seconds: list[float] = []  # how long each tab waited for its scene (benchmarks read it)
        #: the cup's drags, solved on threads of our own, latest target only, participants in turn
        self.drags = DragQueue(self._drag_turn)
        self._connecting: dict[int, int] = {}  # viser client id -> its participant, until its scene is built
        # right after the handshake (viser's websocket server, not yet its client, which waits for a camera
        # message): a connection without a secret is closed
        self.server._websock_server.on_client_connect(self._on_handshake)
        self.server._websock_server.on_client_disconnect(self._on_hangup)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def open_screen(self, participant: int, tab: str | None, visual: dict | None, grabbable: bool,
                    target: str | None, keep_rollout: bool) -> tuple[str, dict, dict | None]:
        """A tab opens the participant's 3D view on their screen: it drives the arm from now on (:meth:`claim`),
        and the screen's explanation, handles, chosen target and (unless ``keep_rollout``) no rollout's path are
        shown; returns the view key, the state and the take held. One call, so that a worker process is asked
        once, not seven times, while fifty people open their views."""
        key = self.claim(participant, tab)
        self.explain(participant, visual)
        self.grabbable(participant, grabbable)
        if not keep_rollout:
            self.forget_rollout(participant)
        self.choose(participant, target)
        return key, self.state(participant), self.take(participant)

    def close(self) -> None:
        """Stop the 3D view at once: waiting drags are dropped, and so is work queued on viser's thread pool
        (viser 1.1.1 shuts its pool down without cancelling it, and Python's exit would then run it all)."""
        self.drags.close()
        self.scenes.close()
        pool = self.server._thread_executor
        _cancel_queued(pool)  # before stop(): its teardown still hands the tabs' disconnects to this pool
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()
        pool.shutdown(wait=False, cancel_futures=True)


def _cancel_queued(pool) -> None:
    """Cancel the work waiting in a ``ThreadPoolExecutor``'s queue (what ``shutdown(cancel_futures=True)`` does)
    and leave the pool open for what comes next."""
    import queue

    while True:
        try:
            item = pool._work_queue.get_nowait()
        except queue.Empty:
            return
        if item is not None:
            item.future.cancel()

