"""The mouse in the study's 3D view, for the browser tests: where the browser draws a world point, and dragging the
cup's gizmo to a goal as a participant would (the plane square for the table's plane, the blue arrow for height).

viser's gizmo is drei's ``PivotControls``: its arrows run along its axes, its plane squares sit at
:data:`PLANE_OFFSET` along both axes of their plane; at the end of a drag the view puts it back on the cup.
"""

import time

import numpy as np

from asqrl.study.arm.drag import TARGET_TOLERANCE
from asqrl.study.arm.scene import GIZMO_SCALE

PLANE_OFFSET = 1.7 / 7  # of the gizmo's scale: the centre of a plane square, along each of its two axes
ARROW_GRIP = 0.75  # of the gizmo's scale: where along an arrow's shaft to grab it
STILL = 1e-4  # metres: a camera or a cup that moved less than this between two looks has come to rest


def rotation(wxyz):
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def on_screen(camera, box, xyz):
    """Where the browser draws world point ``xyz``: viser's camera is OpenCV-style (+z forward, +y down)."""
    p = rotation(camera.wxyz).T @ (np.asarray(xyz, dtype=float) - camera.position)
    assert p[2] > 0, "the point is behind the camera"
    f = camera.image_height / 2 / np.tan(camera.fov / 2)
    u = camera.image_width / 2 + f * p[0] / p[2]
    v = camera.image_height / 2 + f * p[1] / p[2]
    return box["x"] + u * box["width"] / camera.image_width, box["y"] + v * box["height"] / camera.image_height


def tab(view, participant, seconds=30):
    """The participant's first browser tab once its scene is built: (viser client, the cup's gizmo)."""
    session = view.session(participant)
    deadline = time.monotonic() + seconds
    while not session.clients:
        assert time.monotonic() < deadline, "the 3D view's scene was never built"
        time.sleep(0.1)
    client, _, gizmo = next(iter(session.clients.values()))
    return client, gizmo


def settled(read, seconds=15, gap=0.3):
    """Wait until ``read()`` (an array) stops changing (the camera's damped glide, the arm's last IK); its value."""
    deadline = time.monotonic() + seconds
    before = np.asarray(read(), dtype=float)
    while True:
        time.sleep(gap)
        now = np.asarray(read(), dtype=float)
        if np.max(np.abs(now - before)) < STILL or time.monotonic() > deadline:
            return now
        before = now


def camera_reaches(client, position, seconds=20, tolerance=0.01):
    """Wait until the tab's camera is at ``position`` (within ``tolerance`` metres) and at rest there; whether
    it got there."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if np.linalg.norm(settled(lambda: client.camera.position, seconds=2) - position) < tolerance:
            return True
    return False


def drag(page, start, end, steps=6, pause_ms=40):
    """Press the left button at ``start`` (page pixels), move to ``end`` in ``steps``, release."""
    page.mouse.move(*start)
    page.mouse.down()
    for i in range(1, steps + 1):
        page.mouse.move(start[0] + (end[0] - start[0]) * i / steps, start[1] + (end[1] - start[1]) * i / steps)
        page.wait_for_timeout(pause_ms)
    page.mouse.up()


def drag_to(page, view, participant, goal, box=None, tries=2, steps=6, drags=None):
    """Move the participant's cup to ``goal`` with the mouse: over the table by the gizmo's plane square (one drag
    along both table axes), in height by its blue arrow, each only if needed; again from where it ended if the
    first try falls short. Returns the cup's distance to ``goal`` (metres) at the end; ``drags``, a list, gets
    each drag's handle ("plane" or "arrow") and the cup's distance to ``goal`` after it.

    ``box`` is the 3D view's ``bounding_box()`` on the page (by default the ``#view`` frame's, looked up: with
    software WebGL busy drawing, that look-up alone can take seconds). A few steps per drag are enough: the gizmo
    follows the pointer's ray, not its path, and every step waits for the browser to draw a frame."""
    client, gizmo = tab(view, participant)
    session = view.session(participant)
    goal = np.asarray(goal, dtype=float)
    box = box or page.locator("#view").bounding_box()
    settled(lambda: client.camera.position)
    for _ in range(tries):
        tool = settled(lambda: view._tool(session.q))
        if np.linalg.norm(goal - tool) < TARGET_TOLERANCE / 3:
            break
        centre, axes = np.asarray(gizmo.position, dtype=float), rotation(gizmo.wxyz)
        move = goal - tool
        if np.linalg.norm(move[:2]) > TARGET_TOLERANCE / 6:  # the square between the red and green arrows
            grip = centre + PLANE_OFFSET * GIZMO_SCALE * (axes[:, 0] + axes[:, 1])
            drag(page, on_screen(client.camera, box, grip),
                 on_screen(client.camera, box, grip + [move[0], move[1], 0.0]), steps)
            after = settled(lambda: view._tool(session.q))
            if drags is not None:
                drags.append(("plane", float(np.linalg.norm(goal - after))))
            centre = np.asarray(settled(lambda: gizmo.position), dtype=float)
        if abs(move[2]) > TARGET_TOLERANCE / 6:  # the blue arrow's shaft
            grip = centre + ARROW_GRIP * GIZMO_SCALE * axes[:, 2]
            drag(page, on_screen(client.camera, box, grip),
                 on_screen(client.camera, box, grip + [0.0, 0.0, move[2]]), max(2, steps // 2))
            if drags is not None:
                drags.append(("arrow", float(np.linalg.norm(goal - settled(lambda: view._tool(session.q))))))
    return float(np.linalg.norm(goal - settled(lambda: view._tool(session.q))))


#: run in every frame of a page, the 3D view's included: a Content-Security-Policy violation said on the console
WATCH_POLICY = """document.addEventListener("securitypolicyviolation", e => console.error(
  `CSP violation: ${e.violatedDirective} ${e.blockedURI} at ${e.sourceFile}:${e.lineNumber}`));"""


def watch_policy(context) -> list[str]:
    """Every Content-Security-Policy violation in a browser context's pages and frames from now on, as the pages'
    ``securitypolicyviolation`` events and Chromium's console report them (a list that fills as they come)."""
    said: list[str] = []
    context.add_init_script(WATCH_POLICY)
    context.on("console", lambda m: said.append(m.text) if m.type == "error" and (
        "Content Security Policy" in m.text or "CSP violation" in m.text) else None)
    return said
