"""The 3D view as a first-timer meets it: a default camera that frames whatever the scene file holds, the robot's
words on the objects, the cup at a target within the tolerance; and in a real browser (Debian's Chromium driven by
Playwright, 1280×800), the cup taken to a target from the default camera with one drag of its gizmo's plane square,
the scene saying so, a camera that cannot be dragged under the table, and Reset view bringing the default back."""

import contextlib
import dataclasses
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")

from browser_helpers import camera_reaches, drag, drag_to, settled, tab  # noqa: E402

from asqrl.errors import AsqError  # noqa: E402
from asqrl.study.arm.camera import CAMERA_FOV  # noqa: E402
from asqrl.study.arm.drag import TARGET_TOLERANCE  # noqa: E402

CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHOTS = os.environ.get("ASQ_SCREENSHOTS")  # a folder: save the default view there
browser = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")
ADMIN = {"X-Admin-Token": "admin-secret"}


@pytest.fixture(scope="module")
def arm_view():
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView

    view = ArmView(get_environment("franka", pairs=60).arm)
    yield view
    view.close()


def in_view(view, aspect):
    """Where the default camera for ``aspect`` draws the points it must show, as fractions of the half-width and
    half-height from the centre (inside the picture: within ±1), and the camera's position."""
    position, look_at = view.default_camera(aspect)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    r = view._framed() - position
    depth = r @ forward
    assert np.all(depth > 0)
    t = np.tan(CAMERA_FOV / 2)
    return np.stack([r @ right / depth / (t * aspect), r @ up / depth / t], axis=1), position


@pytest.mark.parametrize("aspect", [1.3, 1050 / 460, 3.0])
def test_the_default_camera_frames_the_table_targets_objects_and_arm_whatever_the_scene(arm_view, aspect):
    from asqrl.envs.arm.scene import Endpoints

    scene = arm_view.scene
    try:
        where, position = in_view(arm_view, aspect)
        assert np.all(np.abs(where) < 1) and np.isclose(np.abs(where).max(), 1, atol=0.1)  # all in, none wasted
        centre, person = scene.table_center[1], scene.objects["human"].position
        side = np.sign(person[1] - centre)
        assert np.sign(position[1] - centre) == -side  # from the side of the table away from the person
        # the person to the other side, the targets to the side they left (y flipped to suit the scene file's side)
        other = np.array([0.3, -0.7 * side, -0.75])
        moved = {**scene.objects, "human": dataclasses.replace(scene.objects["human"], position=other)}
        targets = {"P": np.array([0.55, 0.45 * side, 0.15]), "Q": np.array([0.2, 0.5 * side, 0.1])}
        arm_view.scene = dataclasses.replace(scene, objects=moved, endpoints=Endpoints(
            start=scene.endpoints.start, targets=targets, jitter=0.0))
        where, position = in_view(arm_view, aspect)
        assert np.all(np.abs(where) < 1)
        assert side * position[1] > -0.7  # the person moved to the other side: the camera is not behind them
    finally:
        arm_view.scene = scene


def test_a_drag_turn_computes_its_poses_forward_kinematics_once_and_the_same_as_the_features_do(arm_view, monkeypatch):
    from asqrl.study.arm.drag import Turn

    participant, calls = 998, []
    real = type(arm_view.chain).tip_pose
    monkeypatch.setattr(type(arm_view.chain), "tip_pose", lambda chain, q: calls.append(1) or real(chain, q))
    session = arm_view.session(participant)
    try:
        start = arm_view._tool(session.q)
        for k in range(1, 6):  # five turns along a short drag: a new pose each
            calls.clear()
            arm_view._drag_turn(Turn(session, None, start + [0.004 * k, 0.003 * k, 0.0], np.array([1.0, 0, 0, 0])))
            assert len(calls) == 1  # the new pose; the last turn's pose (where the cup was) is remembered
        position, rotation = arm_view._tool_pose(session.q)
        # the features' FK (column blocks, for batches): the one pose's plain products agree to rounding
        _, _, exact_position, exact_rotation = arm_view.arm.tool_frames(session.q)
        assert np.allclose(position, exact_position, rtol=0, atol=1e-12)
        assert np.allclose(rotation, exact_rotation, rtol=0, atol=1e-12)
        with pytest.raises(ValueError):
            position[0] = 0.0  # shared between turns and threads: read-only
    finally:
        session.q = arm_view.start_q.copy()


def test_the_fast_setters_send_what_visers_own_setters_send(arm_view, monkeypatch):
    from asqrl.study.arm.model import place, reshape

    scene = arm_view.server.scene
    sent: list = []
    monkeypatch.setattr(scene, "_queue_scene_message", lambda message: sent.append(message))
    ours, theirs = scene.add_frame("/fast/ours", show_axes=False), scene.add_frame("/fast/theirs", show_axes=False)
    zeros = np.zeros((1, 2, 3))
    lines = [scene.add_line_segments(f"/fast/{w}-line", points=zeros, colors=zeros.astype(np.uint8)) for w in "ot"]
    rng = np.random.default_rng(3)
    turns = [tuple((w / np.linalg.norm(w)).tolist()) for w in rng.normal(size=(4, 4))]
    moves = [tuple(p.tolist()) for p in rng.normal(size=(4, 3))]
    plumbs = [rng.normal(size=(1, 2, 3)), rng.normal(size=(2, 2, 3))]  # a new shape too
    sent.clear()

    def messages(name: str) -> list:
        return [(type(m).__name__, {k: v for k, v in m.as_serializable_dict().items() if k != "name"})
                for m in sent if m.name == name]

    for wxyz, position in [(turns[0], None), (None, moves[0]), (turns[1], moves[1]), (turns[1], moves[1]),
                           (turns[2], moves[1]), (turns[3], moves[2]), (turns[3], moves[3])]:  # repeats: nothing
        place(ours, wxyz, position)
        if wxyz is not None:
            theirs.wxyz = wxyz
        if position is not None:
            theirs.position = position
    for points in [plumbs[0], plumbs[0], plumbs[1], plumbs[1] + 0.5]:
        reshape(lines[0], points)
        lines[1].points = points
    assert messages("/fast/ours") == messages("/fast/theirs") and len(messages("/fast/ours")) == 8
    got, want = ([m for m in sent if m.name == f"/fast/{w}-line"] for w in "ot")
    assert len(got) == len(want) == 3
    for mine, reference in zip(got, want):
        assert type(mine) is type(reference) and list(mine.updates) == list(reference.updates) == ["points"]
        assert np.array_equal(mine.updates["points"], reference.updates["points"])
        assert mine.updates["points"].dtype == reference.updates["points"].dtype
    assert np.array_equal(ours.wxyz, theirs.wxyz) and np.array_equal(ours.position, theirs.position)
    ours.remove()
    lines[0].remove()
    sent.clear()
    place(ours, turns[0], moves[0])  # a tab closed meanwhile: nothing sent, nothing raised
    reshape(lines[0], plumbs[0])
    assert [m for m in sent if m.name.startswith("/fast/o")] == []


def test_objects_are_labelled_in_the_robots_words(arm_view):
    assert arm_view._label("human") == "the person"  # "distance to the person"
    assert arm_view._label("laptop") == "the laptop"
    assert arm_view._label("no such object") == "no such object"


def test_the_cup_is_at_a_target_within_the_tolerance_only(arm_view):
    targets = arm_view.scene.endpoints.targets
    participant = 999
    try:
        for name in ("C", "F"):
            arm_view.move(participant, targets[name])
            assert np.linalg.norm(arm_view._tool(arm_view.session(participant).q) - targets[name]) < 0.01
            assert arm_view.at_target(participant) == name
        arm_view.move(participant, targets["F"] + [0.0, 0.0, 1.6 * TARGET_TOLERANCE])
        assert arm_view.at_target(participant) is None
    finally:
        arm_view.session(participant).q = arm_view.start_q.copy()
    assert arm_view.at_target(participant) is None  # back at the start


@pytest.fixture(scope="module")
def live(tmp_path_factory, arm_view):
    """The study server in this process and one participant's 3D view in a page laid out as the study's
    (its stylesheet, its view box): the page, the view, the participant (number, token), the view's box on the
    page and the server's URL."""
    import tomllib

    import httpx

    sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright

    from asqrl.envs import get_environment
    from asqrl.study.protocol import default_protocol, parse_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    folder = tmp_path_factory.mktemp("view")
    env = get_environment("franka", pairs=60)
    view = arm_view
    store = Store(folder / "study.sqlite")
    app = create_app(parse_protocol(tomllib.loads(default_protocol())), store, env.arm, "admin-secret",
                     default_protocol(), env, view)
    with running(app) as url, sync_playwright() as pw:
        person = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
        arm = httpx.post(f"{url}/api/arm", headers={"X-Token": person["token"]}).json()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        # the page is served as from the study's own origin: the 3D view lets only that origin frame it
        layout = (f'<link rel="stylesheet" href="{url}/static/style.css"><main><div id="view-box">'
                  f'<iframe id="view" src="{url}{arm["view"]}"></iframe></div></main>')
        page.route(f"{url}/view-test", lambda route: route.fulfill(body=layout, content_type="text/html"))
        page.goto(f"{url}/view-test")
        tab(view, person["participant"])
        yield SimpleNamespace(page=page, view=view, participant=person["participant"], token=person["token"],
                              box=page.locator("#view").bounding_box(), url=url)
        assert not errors, errors
        browser.close()
    store.close()


def default_pose(view, client):
    return view.default_camera(client.camera.image_width / client.camera.image_height)


@pytest.mark.slow
@browser
def test_a_first_timer_takes_the_cup_to_a_target_with_one_drag_and_the_scene_says_so(live):
    page, view, participant = live.page, live.view, live.participant
    client, _ = tab(view, participant)
    position, look_at = default_pose(view, client)
    assert camera_reaches(client, position)  # the default view
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.wait_for_timeout(20_000)  # software WebGL draws the labels' text late
        page.screenshot(path=str(Path(SHOTS) / "view-default.png"))
    targets = view.scene.endpoints.targets
    start = view._tool(view.session(participant).q)
    name = max(targets, key=lambda n: min(abs(targets[n][0] - start[0]), abs(targets[n][1] - start[1])))
    goal = np.asarray(targets[name], dtype=float)
    assert min(abs(goal[:2] - start[:2])) > 0.2  # the cup goes a long way along both of the table's axes
    assert view.at_target(participant) is None
    drags = []
    began = time.monotonic()
    gap = drag_to(page, view, participant, goal, live.box, drags=drags)
    seconds = time.monotonic() - began
    print(f"\none scripted demonstration (start to target {name}): {seconds:.1f} s, drags {drags}")
    assert drags[0][0] == "plane" and drags[0][1] < TARGET_TOLERANCE, drags  # one drag of the square did it
    tool = view._tool(view.session(participant).q)
    assert gap == pytest.approx(np.linalg.norm(tool - goal)) and gap < TARGET_TOLERANCE
    assert view.at_target(participant) == name
    marks, start, _ = next(iter(view.session(participant).marks.values()))
    sphere, disc, label, ring = marks[name]
    assert label.text == f"At {name}" and sphere.scale == 1.6
    assert start.visible  # the start's label, hidden under the gizmo at first, shows where the cup came from
    if SHOTS:
        page.wait_for_timeout(10_000)
        page.screenshot(path=str(Path(SHOTS) / f"view-at-{name}.png"))


@pytest.mark.slow
@browser
def test_the_camera_stays_above_the_table_and_reset_view_brings_the_default_back(live):
    import httpx

    page, view, participant, box = live.page, live.view, live.participant, live.box
    client, _ = tab(view, participant)
    view.reset_camera(participant)
    position, look_at = default_pose(view, client)
    assert camera_reaches(client, position)
    corner = (box["x"] + 30, box["y"] + 30)  # the background: nothing of the scene is drawn there
    for dy in (-400, 400, -400):  # a big vertical drag, up (the camera sinks), down, up again
        drag(page, (corner[0], corner[1] + max(0, -dy)), (corner[0], corner[1] + max(0, dy)), steps=8)
        where = settled(lambda: client.camera.position)
        assert where[2] > 0.05, f"the camera went to z = {where[2]:.3f} m, under the table top (z = 0)"
    lowest = where - np.asarray(client.camera.look_at)
    elevation = np.degrees(np.arctan2(lowest[2], np.linalg.norm(lowest[:2])))
    assert elevation < 15, f"the drag did not turn the camera down (it looks down {elevation:.0f} degrees)"
    assert not np.allclose(where, position, atol=0.05)
    # the page's Reset view: POST /api/arm/view, which calls view.reset_camera
    reply = httpx.post(f"{live.url}/api/arm/view", headers={"X-Token": live.token})
    assert reply.status_code == 200 and reply.json()["views"] == 1
    assert camera_reaches(client, position)
    assert np.allclose(client.camera.look_at, look_at, atol=0.01)


# -- a Visual condition's explanation in the scene ------------------------------------------------------------
class Drawn:
    """A stand-in for one tab's viser scene: what was added to it, by name (each a handle that can be removed)."""

    def __init__(self):
        self.nodes = {}

    def __getattr__(self, method):
        if not method.startswith("add_"):
            raise AttributeError(method)

        def add(name, *args, **kwargs):
            handle = SimpleNamespace(kind=method[4:], args=args, visible=True, **kwargs)
            handle.remove = lambda: self.nodes.pop(name, None)
            self.nodes[name] = handle
            return handle
        return add


def visual_for(view):
    """A Visual condition's payload (the contract's ``visual_payload`` shape) on the Franka scene: the trace passes
    over the laptop, the pair's two paths go from the start to targets C and G."""
    laptop = np.asarray(view.scene.objects["laptop"].position, dtype=float)
    start, targets = view._start_position(), view.scene.endpoints.targets
    line = np.linspace(start, targets["E"], 9)
    values = np.minimum(np.linalg.norm(line[:, :2] - laptop[:2], axis=1), 0.5)
    return {"feature": "laptop", "label": "distance to the laptop",
            "trace": {"points": line.tolist(), "values": values.tolist(), "low": 0.0, "high": 0.5},
            "region": {"kind": "distance", "centre": laptop.tolist(), "radius": 0.5, "plane": "xy"},
            "pair": {"matters": {"points": np.linspace(start, targets["G"], 6).tolist(), "label": "if it mattered"},
                     "ignored": {"points": np.linspace(start, targets["C"], 6).tolist(), "label": "if not"},
                     "sentence": "If the distance to the laptop mattered, I would keep further from it."}}


def test_the_trace_is_red_at_the_features_low_end_and_blue_at_its_high_end():
    from asqrl.study.arm.scene import SCALE, trace_colours

    colours = trace_colours([0.0, 0.25, 0.5, 0.9], low=0.0, high=0.5)
    assert np.array_equal(colours[0], SCALE[0]) and np.array_equal(colours[2], SCALE[2])
    assert np.array_equal(colours[1], SCALE[1]) and np.array_equal(colours[3], SCALE[2])  # beyond the end: clipped
    assert np.array_equal(trace_colours([2.0, 2.0]), np.tile(SCALE[1], (2, 1)))  # a flat trace: all pale yellow


def test_a_region_is_cut_to_the_table():
    from asqrl.study.arm.scene import _clip_to_box

    angle = np.linspace(0, 2 * np.pi, 200)[:-1]
    circle = np.stack([np.cos(angle), np.sin(angle)], axis=1) * 0.5 + [0.9, 0.0]  # half off the box's right edge
    cut = _clip_to_box(circle, np.array([0.0, -1.0]), np.array([1.0, 1.0]))
    assert cut[:, 0].max() == pytest.approx(1.0) and cut[:, 0].min() == pytest.approx(0.4, abs=1e-3)
    x, y = cut[:, 0], cut[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    segment = 0.25 * np.arccos(0.1 / 0.5) - 0.1 * np.sqrt(0.25 - 0.01)  # the circle's part past x = 1
    assert area == pytest.approx(np.pi * 0.25 - segment, rel=1e-3)
    assert len(_clip_to_box(circle + [5.0, 0.0], np.array([0.0, -1.0]), np.array([1.0, 1.0]))) < 3  # apart


def test_the_explanation_is_drawn_in_every_tab_and_show_me_plays_the_pair_one_path_after_the_other(arm_view,
                                                                                                  monkeypatch):
    monkeypatch.setattr("asqrl.study.arm.playback.PAIR_SECONDS", 1.5)
    visual = visual_for(arm_view)
    participant = 998
    tabs = [SimpleNamespace(client_id=9981, scene=Drawn(), atomic=contextlib.nullcontext), SimpleNamespace(client_id=9982, scene=Drawn(), atomic=contextlib.nullcontext)]
    session = arm_view.session(participant)
    session.clients[tabs[0].client_id] = (tabs[0], [], SimpleNamespace(position=None, wxyz=None))
    try:
        assert arm_view.explain(participant, visual) and not arm_view.explain(participant, dict(visual))
        nodes = tabs[0].scene.nodes
        assert {"/explanation/trace", "/explanation/trace-dots", "/explanation/region",
                "/explanation/region-edge"} <= set(nodes)
        colours = nodes["/explanation/trace"].args[1]
        values = np.asarray(visual["trace"]["values"])
        redness = np.r_[colours[:, 0, 0], colours[-1, 1, 0]].astype(int) - np.r_[colours[:, 0, 2], colours[-1, 1, 2]]
        assert colours.shape == (8, 2, 3) and np.argmax(redness) == np.argmin(values)  # reddest nearest the laptop
        assert np.argmin(redness) == np.argmax(values)
        region = nodes["/explanation/region"].args[0]
        half = arm_view.scene.table_size / 2
        assert np.all(np.abs(region[:, :2] - arm_view.scene.table_center) <= half + 1e-9)  # on the table only
        # a tab opened later gets it too (its scene is built with it)
        session.clients[tabs[1].client_id] = (tabs[1], [], SimpleNamespace(position=None, wxyz=None))
        arm_view._draw_explanation(tabs[1], session)
        assert set(tabs[1].scene.nodes) == set(nodes)
        seen = []
        arm_view.show_pair(participant)
        with pytest.raises(AsqError, match="wait until"):  # once at a time
            arm_view.show_pair(participant)
        deadline = time.monotonic() + 30
        while arm_view.state(participant)["playing"] and time.monotonic() < deadline:
            showing = arm_view.state(participant)["showing"]
            if showing and showing not in seen:
                seen.append(showing)
                assert not nodes["/explanation/trace"].visible  # the trace is hidden while the pair plays
                time.sleep(0.2)
                assert f"/explanation/{showing}" in nodes and f"/explanation/{showing}-label" in nodes
            time.sleep(0.05)
        assert seen == ["matters", "ignored"]
        state = arm_view.state(participant)
        assert not state["playing"] and state["showing"] is None
        assert np.allclose(session.q, arm_view.start_q)  # back at the start
        nodes = tabs[0].scene.nodes
        assert nodes["/explanation/trace"].visible and "/explanation/matters" not in nodes  # the trace is back
        assert arm_view.explain(participant, None) and not tabs[0].scene.nodes  # another screen: nothing drawn
        with pytest.raises(AsqError, match="no counterfactual pair"):
            arm_view.show_pair(participant)
    finally:
        session.clients.clear()
        session.drawn.clear()
        arm_view.explain(participant, None)


def test_the_cups_handles_hide_where_there_is_nothing_to_drag(arm_view):
    participant = 997
    gizmo = SimpleNamespace(visible=True, position=None, wxyz=None)
    session = arm_view.session(participant)
    session.clients[1] = (SimpleNamespace(client_id=1, scene=Drawn(), atomic=contextlib.nullcontext), [], gizmo)
    try:
        arm_view.grabbable(participant, False)
        assert not gizmo.visible and not session.grab
        arm_view.grabbable(participant, True)
        assert gizmo.visible
    finally:
        session.clients.clear()


class Built(Drawn):
    """:class:`Drawn` for building a whole tab's scene: handles keep what they were added with (visible too), can be
    removed, and the gizmo takes a drag callback."""

    def __getattr__(self, method):
        if not method.startswith("add_"):
            raise AttributeError(method)

        def add(name, *args, **kwargs):
            handle = SimpleNamespace(kind=method[4:], args=args, **{"visible": True, **kwargs},
                                     on_update=lambda callback: None)
            # what the view's fast setters (asqrl.study.arm.model.place, reshape) reach into: viser keeps a node's
            # values and its removal in the handle's _impl, and sends through its scene's message queue
            handle.position = np.array(kwargs.get("position", (0.0, 0.0, 0.0)), dtype=float)
            handle.wxyz = np.array(kwargs.get("wxyz", (1.0, 0.0, 0.0, 0.0)), dtype=float)
            handle._impl = handle.props = handle
            handle.name, handle.removed = name, False
            handle.api = SimpleNamespace(_queue_scene_message=lambda message: None)

            def remove() -> None:
                handle.removed = True
                self.nodes.pop(name, None)
            handle.remove = remove
            self.nodes[name] = handle
            return handle
        return add


def the_only_tab(view, monkeypatch, client_id: int) -> SimpleNamespace:
    """A browser tab as viser hands it to a scene's build (its scene a :class:`Built`), the view's only client."""
    client = SimpleNamespace(client_id=client_id, scene=Built(), gui=SimpleNamespace(configure_theme=lambda **_: None),
                             camera=SimpleNamespace(image_width=836, image_height=660), atomic=contextlib.nullcontext)
    monkeypatch.setattr(view.server, "get_clients", lambda: {client.client_id: client})
    return client


def test_the_chosen_target_is_gold_and_ringed_from_a_tabs_first_frame(arm_view, monkeypatch):
    from asqrl.study.arm.scene import BLUE, GOLD, GREEN

    participant = 996
    session = arm_view.session(participant)
    client = the_only_tab(arm_view, monkeypatch, 9961)
    scene = client.scene
    try:
        arm_view.choose(participant, "C")  # the page opened the arm at a demonstration of target C
        arm_view._build(participant, client)
        nodes = scene.nodes
        # drawn so as they are added, not restyled after: the first frame shows it
        assert nodes["/targets/C"].color == GOLD and nodes["/targets/C-ring"].visible
        assert nodes["/targets/C"].scale > 1 and nodes["/targets/C-label"].args == ("C",)
        assert all(nodes[f"/targets/{n}"].color == BLUE and not nodes[f"/targets/{n}-ring"].visible
                   for n in arm_view.scene.endpoints.targets if n != "C")
        arm_view.choose(participant, "E")  # another target chosen: every tab follows
        assert nodes["/targets/C"].color == BLUE and not nodes["/targets/C-ring"].visible
        assert nodes["/targets/E"].color == GOLD and nodes["/targets/E-ring"].visible
        arm_view.move(participant, arm_view.scene.endpoints.targets["E"])  # the cup at it: green, still ringed
        assert nodes["/targets/E"].color == GREEN and nodes["/targets/E-label"].text == "At E"
        assert nodes["/targets/E-ring"].visible
        arm_view.choose(participant, None)  # not demonstrating: no target is the chosen one
        assert not any(nodes[f"/targets/{n}-ring"].visible for n in arm_view.scene.endpoints.targets)
    finally:
        for held in (session.clients, session.marks, session.signs):
            held.clear()
        session.q = arm_view.start_q.copy()


def test_a_plumb_line_and_a_shadow_show_where_the_cup_is_under_its_raised_gizmo_and_follow_it(arm_view, monkeypatch):
    """The gizmo floats GIZMO_LIFT above the cup: aimed at a target's disc by the gizmo alone, the cup landed 10 cm
    short. A line from the gizmo's centre down through the cup to the table, and the cup's shadow on the table,
    show where the cup is, after a drag too; the line hides with the handles. From the default camera the cup hides
    the line's lower part and most of the shadow (4 cm misses with the line on the disc): a ring on the table round
    the point under the cup follows it too (test_target_seen checks what the camera sees of it)."""
    from asqrl.study.arm.drag import GIZMO_LIFT, Turn

    participant = 995
    session = arm_view.session(participant)
    client = the_only_tab(arm_view, monkeypatch, 9951)
    scene = client.scene
    top = arm_view.scene.table_top

    def where(nodes, cup):
        plumb, shadow = nodes["/cup-plumb"], nodes["/cup-shadow"]
        assert np.allclose(plumb.points, [[cup + [0.0, 0.0, GIZMO_LIFT], [cup[0], cup[1], top]]])
        assert np.allclose(shadow.position[:2], cup[:2]) and top < shadow.position[2] < top + 0.01
        assert shadow.radius < arm_view.tolerance  # inside a target's disc when the cup is at the target
        ring = nodes["/cup-footprint"]  # round the point under the cup, on the table, twice a target's disc
        assert np.allclose(ring.position[:2], cup[:2]) and top < ring.position[2] < top + 0.01
        assert np.allclose(np.linalg.norm(ring.points[..., :2], axis=-1), 2 * arm_view.tolerance)

    try:
        arm_view._build(participant, client)
        nodes = scene.nodes
        where(nodes, arm_view._tool(session.q))
        gizmo = nodes["/cup"]
        goal = np.asarray(arm_view.scene.endpoints.targets["C"], dtype=float)
        for k in range(1, 31):  # a drag of the gizmo towards C, released there
            arm_view._drag_turn(Turn(session, gizmo, arm_view._start_position() + k / 30 * (goal - arm_view._start_position()),
                                     np.asarray(gizmo.wxyz, dtype=float), began=k == 1, ended=k == 30))
        cup = arm_view._tool(session.q)
        assert np.linalg.norm(cup - goal) < TARGET_TOLERANCE
        where(nodes, cup)
        assert np.allclose(gizmo.position, nodes["/cup-plumb"].points[0, 0])  # the line's top is the gizmo's centre
        arm_view.grabbable(participant, False)  # nothing to drag: the line hides with the gizmo, the shadow stays
        assert not nodes["/cup-plumb"].visible and not gizmo.visible and nodes["/cup-shadow"].visible
        arm_view.grabbable(participant, True)
        assert nodes["/cup-plumb"].visible and gizmo.visible
    finally:
        for held in (session.clients, session.marks, session.signs):
            held.clear()
        session.q = arm_view.start_q.copy()


def test_the_rollout_holds_its_end_and_leaves_its_path_drawn_until_the_next_screen(arm_view, monkeypatch):
    """The robot's rollout was hard to read: the arm jumped back to the start 0.5 s after its end. Its end pose is
    held, and the cup's path, drawn as the arm goes, stays drawn after the arm is back, until the next screen."""
    monkeypatch.setattr("asqrl.study.arm.playback.ROLLOUT_HOLD", 0.8)
    participant = 994
    tabs = SimpleNamespace(client_id=9941, scene=Drawn(), atomic=contextlib.nullcontext)
    session = arm_view.session(participant)
    session.clients[tabs.client_id] = (tabs, [], SimpleNamespace(position=None, wxyz=None, visible=False))
    try:
        start, goal = arm_view._tool(arm_view.start_q), np.asarray(arm_view.scene.endpoints.targets["C"], dtype=float)
        q = []
        for point in np.linspace(start, goal, 12):  # the rollout: the arm's poses along a line to C
            q.append(arm_view.move(participant, point).copy())
        session.q = arm_view.start_q.copy()
        q = np.array(q)
        t = np.linspace(0.0, 0.6, len(q))
        cups = arm_view.arm.tool_frames(q)[2]
        arm_view.play(participant, t.tolist(), q.tolist())
        nodes, lengths, held = tabs.scene.nodes, [], 0.0
        deadline = time.monotonic() + 20
        while arm_view.state(participant)["playing"] and time.monotonic() < deadline:
            if "/rollout/path" in nodes:
                lengths.append(len(getattr(nodes["/rollout/path"], "points", nodes["/rollout/path"].args[0])))
            if np.allclose(session.q, q[-1]):
                held += 0.02
            time.sleep(0.02)
        assert lengths and lengths[0] < len(q) - 1 and max(lengths) == len(q) - 1  # drawn as the arm goes
        assert held >= 0.5  # the end pose is held (0.8 s here), not left at once
        assert np.allclose(session.q, arm_view.start_q)  # then the arm is back at the start
        segments = getattr(nodes["/rollout/path"], "points", nodes["/rollout/path"].args[0])  # the latest drawn
        assert np.allclose(segments[:, 0], cups[:-1]) and np.allclose(segments[-1, 1], cups[-1])  # still drawn, all
        arm_view.forget_rollout(participant)  # the next screen
        assert "/rollout/path" not in nodes
    finally:
        session.clients.clear()
        session.drawn.clear()
        session.q = arm_view.start_q.copy()


def test_the_participants_own_path_is_drawn_as_they_record_and_stays_after_stop_until_redo(arm_view, monkeypatch):
    """After Stop only the robot's rollout path was drawn, so a participant could not check which side of the
    laptop their take went. Their cup's path is drawn as they record, stays after Stop (in a tab opened again
    too), and goes with Redo and with the next take."""
    from asqrl.study.arm.drag import Turn
    from asqrl.study.arm.recording import TRAIL_STEP

    participant = 993
    session = arm_view.session(participant)
    client = the_only_tab(arm_view, monkeypatch, 9931)
    nodes = client.scene.nodes
    try:
        arm_view._build(participant, client)
        gizmo = nodes["/cup"]
        start, goal = arm_view._start_position(), np.asarray(arm_view.scene.endpoints.targets["C"], dtype=float)
        laptop = np.asarray(arm_view.scene.objects["laptop"].position, dtype=float)
        middle = (start + goal) / 2
        side = laptop[:2] + 1.6 * (middle[:2] - laptop[:2])  # a detour on the far side of the middle from the laptop

        def drag(points):
            for k, point in enumerate(points):
                arm_view._drag_turn(Turn(session, gizmo, point, np.asarray(gizmo.wxyz, dtype=float),
                                         began=k == 0, ended=k == len(points) - 1))

        arm_view.record(participant, "start")
        assert "/take/path" not in nodes  # nothing drawn before the cup has moved
        way = np.vstack([np.linspace(start, [*side, start[2]], 15), np.linspace([*side, start[2]], goal, 15)[1:]])
        drag(way[:15])
        during = np.asarray(nodes["/take/path"].args[0] if not hasattr(nodes["/take/path"], "points")
                            else nodes["/take/path"].points)
        drag(way[15:])
        arm_view.record(participant, "stop")
        path = nodes["/take/path"]
        segments = np.asarray(getattr(path, "points", path.args[0]))
        assert len(segments) > len(during) >= 3  # drawn as the take went, and grown to its end
        assert np.allclose(segments[1:, 0], segments[:-1, 1])  # one line
        assert np.allclose(segments[0, 0], arm_view._tool(arm_view.start_q))
        assert np.allclose(segments[-1, 1], arm_view._tool(session.q))  # ends where the cup is at Stop
        assert np.all(np.linalg.norm(segments[:-1, 1] - segments[:-1, 0], axis=1) >= TRAIL_STEP - 1e-9)
        # the detour shows: the path passes the side it went round, not the straight line
        reach = np.linalg.norm(segments[:, 1, :2] - laptop[:2], axis=1).max()
        assert reach > np.linalg.norm(middle[:2] - laptop[:2]) + 0.05
        assert np.all(np.asarray(path.colors if hasattr(path, "colors") else path.args[1]) < 60)  # dark
        again = the_only_tab(arm_view, monkeypatch, 9932)  # the page reloaded: the new tab shows the held take's path
        arm_view._build(participant, again)
        assert np.allclose(again.scene.nodes["/take/path"].args[0], segments)
        monkeypatch.setattr(arm_view.server, "get_clients", lambda: {client.client_id: client,
                                                                     again.client_id: again})
        arm_view.record(participant, "redo")
        assert "/take/path" not in nodes and "/take/path" not in again.scene.nodes
        arm_view.record(participant, "start")
        drag(way[:10])
        arm_view.record(participant, "stop")
        assert "/take/path" in nodes
        arm_view.record(participant, "start", discard=True)  # the next take: the last one's path goes
        assert "/take/path" not in nodes
        arm_view.record(participant, "stop")
    finally:
        arm_view.record(participant, "redo")
        for held in (session.clients, session.marks, session.signs, session.trails):
            held.clear()
        session.q = arm_view.start_q.copy()


def test_the_drawn_path_keeps_at_most_so_many_points_however_long_the_cup_is_shaken(arm_view, monkeypatch):
    """Each move of 1 cm adds a point and sends the whole path again: a cup shaken back and forth for a whole take
    would make that thousands of points an update. Past :data:`TRAIL_POINTS` the path is thinned, its ends kept."""
    from asqrl.study.arm.drag import Turn
    from asqrl.study.arm.recording import TRAIL_POINTS

    participant = 994
    session = arm_view.session(participant)
    client = the_only_tab(arm_view, monkeypatch, 9941)
    try:
        arm_view._build(participant, client)
        gizmo = client.scene.nodes["/cup"]
        start = arm_view._start_position()
        arm_view.record(participant, "start")
        for k in range(2 * TRAIL_POINTS + 50):  # 2 cm either way, each move a new point
            point = start + [0.0, 0.02 if k % 2 else -0.02, 0.0]
            arm_view._drag_turn(Turn(session, gizmo, point, np.asarray(gizmo.wxyz, dtype=float), began=k == 0,
                                     ended=False))
        assert TRAIL_POINTS // 2 <= len(session.trail) <= TRAIL_POINTS
        assert np.allclose(session.trail[0], arm_view._tool(arm_view.start_q))
        assert np.allclose(session.trail[-1], arm_view._tool(session.q))
        drawn = client.scene.nodes["/take/path"]
        assert len(np.asarray(getattr(drawn, "points", drawn.args[0]))) <= TRAIL_POINTS
    finally:
        arm_view.record(participant, "stop")
        arm_view.record(participant, "redo")
        for held in (session.clients, session.marks, session.signs, session.trails):
            held.clear()
        session.q = arm_view.start_q.copy()


def test_the_targets_letters_are_meshes_drawn_with_the_scene_not_labels_waiting_for_an_atlas(arm_view, monkeypatch):
    """viser rasterises a label's glyphs a few per frame and draws a group of labels only once all are in: under
    swiftshader the letters came 4-8 s after the scene. Each letter is a mesh of its glyph on a white box; "At C"
    stays a label, in an atlas bucket apart from the objects' labels, so its glyphs never hold those back."""
    from asqrl.study.arm.scene import AT_SCALE, GLYPHS, LETTER_HEIGHT, letter_mesh

    cell = LETTER_HEIGHT / 9
    for letter, rows in GLYPHS.items():  # the mesh's squares are the glyph's inked cells
        vertices, faces = letter_mesh(letter)
        centres = vertices[faces].mean(axis=1)[:, :2]
        col, row = np.floor(centres[:, 0] / cell + 2.5).astype(int), np.floor(3.5 - centres[:, 1] / cell).astype(int)
        drawn = np.zeros((7, 5), dtype=bool)
        drawn[row, col] = True
        assert np.array_equal(drawn, [[c == "#" for c in r] for r in rows]), letter
        assert np.all(np.cross(*(vertices[faces[:, 1:]] - vertices[faces[:, :1]]).transpose(1, 0, 2))[:, 2] > 0)
    participant = 992
    session = arm_view.session(participant)
    client = the_only_tab(arm_view, monkeypatch, 9921)
    nodes = client.scene.nodes
    targets = arm_view.scene.endpoints.targets
    try:
        arm_view._build(participant, client)
        for name in targets:
            assert nodes[f"/targets/{name}-letter"].visible and f"/targets/{name}-letter/ink" in nodes
            assert not nodes[f"/targets/{name}-label"].visible
            assert nodes[f"/targets/{name}-label"].font_screen_scale == AT_SCALE
        objects = [n for n in nodes.values() if n.kind == "label" and n.visible]
        assert objects and all(2 ** np.ceil(np.log2(12 * n.font_screen_scale)) < 2 ** np.ceil(np.log2(12 * AT_SCALE))
                               for n in objects)  # another bucket
        arm_view.move(participant, targets["E"])  # at E: the label says so, the letter's mesh gives way to it
        assert nodes["/targets/E-label"].visible and nodes["/targets/E-label"].text == "At E"
        assert not nodes["/targets/E-letter"].visible
        arm_view.move(participant, arm_view._start_position())
        assert nodes["/targets/E-letter"].visible and not nodes["/targets/E-label"].visible
    finally:
        for held in (session.clients, session.marks, session.signs):
            held.clear()
        session.q = arm_view.start_q.copy()
