"""The 3D view as a first-timer meets it: a default camera that frames whatever the scene file holds, the robot's
words on the objects, the cup at a target within the tolerance; and in a real browser (Debian's Chromium driven by
Playwright, 1280×800), the cup taken to a target from the default camera with one drag of its gizmo's plane square,
the scene saying so, a camera that cannot be dragged under the table, and Reset view bringing the default back."""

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

from asqrl.study.arm_view import CAMERA_FOV, TARGET_TOLERANCE  # noqa: E402

CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHOTS = os.environ.get("ASQ_SCREENSHOTS")  # a folder: save the default view there
browser = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")
ADMIN = {"X-Admin-Token": "admin-secret"}


@pytest.fixture(scope="module")
def arm_view():
    from asqrl.envs import get_environment
    from asqrl.study.arm_view import ArmView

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
        page.set_content(f'<link rel="stylesheet" href="{url}/static/style.css"><main><div id="view-box">'
                         f'<iframe id="view" src="{url}{arm["view"]}"></iframe></div></main>')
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
    marks, start = next(iter(view.session(participant).marks.values()))
    sphere, disc, label = marks[name]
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
