"""How long after the scene the 3D view's target letters and the laptop's label appear, on a participant's first
screen with a 3D view, in headless Chromium with swiftshader (a fresh browser each run, so nothing is cached).

viser 1.1.1 rasterises the labels' glyphs into an atlas a few per frame (a 5 ms budget, at least one glyph a
frame) and draws a group of labels only once all its glyphs are in; under swiftshader a frame of the full scene
takes long, so the letters came seconds after the scene (now they are meshes). Measured from the frames Chromium
draws (its screencast, with each frame's time), cropped to the view and compared with the run's last frame: the
scene's first frame is the first with the table and the laptop as in the last frame (viser fades the scene in) and
the arm's links drawn; the letters' the first with their dark ink there; the laptop label's the first with its
white box round where the default camera draws its anchor. A run whose last frame is not the whole scene (the
machine too slow for ``--seconds``) says so and counts for nothing.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/label_delay.py [--runs 5] [--seconds 60]``; prints each run and
the medians. ``ASQ_FRAMES=folder`` saves each run's frames there (each named by its time).
"""

from __future__ import annotations

import argparse
import io
import os
import time
import tomllib
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

CHROMIUM = "/usr/bin/chromium"
ADMIN = {"X-Admin-Token": "admin-secret"}
FRAMES = os.environ.get("ASQ_FRAMES")  # a folder: save each run's frames there


def first_frames(shots: list[tuple[float, np.ndarray]], laptop: tuple[float, float]
                 ) -> tuple[float | None, float | None, float | None]:
    """Seconds from the page's start to the scene's first frame (the table and the laptop drawn as in the final
    frame, after viser's fade-in, and the arm's pale grey links there), to the first with the targets' letters
    (their dark ink with the table either side, where the final frame has it) and to the first with the laptop's label (its white
    box round ``laptop``, the pixel where the view's default camera draws the label's anchor)."""
    final = shots[-1][1].astype(int)
    if FRAMES:
        from PIL import Image

        Path(FRAMES).mkdir(parents=True, exist_ok=True)
        for t, shot in shots:
            Image.fromarray(shot).save(Path(FRAMES) / f"{t:06.2f}.png")
    level, spread = final.mean(axis=-1), np.ptp(final, axis=-1)
    grey = (spread < 8) & (level > 150) & (level < 240)  # the arm (and the labels' grey edges)
    table = (final[..., 0] - final[..., 2] >= 8) & (final[..., 0] > 200) & (final.min(axis=-1) < 245)  # beige
    ink = (level < 100) & (spread < 30) & np.roll(table, 12, axis=1) & np.roll(table, -12, axis=1)
    ink[: int(0.75 * final.shape[0])] = False  # the row of targets' letters, in the view's lowest quarter
    label = np.zeros_like(table)  # white round where the laptop's label is anchored (on the laptop): its box
    x, y = int(round(laptop[0])), int(round(laptop[1]))
    box = slice(max(y - 12, 0), y + 13), slice(max(x - 50, 0), x + 51)
    label[box] = final[box].min(axis=-1) >= 248
    laptop_top = np.abs(final - final[y + 20, x]).max(axis=-1) < 6  # the laptop's top, as dark as the letters' ink
    laptop_top[: max(y - 60, 0)] = laptop_top[y + 60:] = False
    scene_at = letters_at = label_at = None
    for t, shot in shots:
        shot = shot.astype(int)
        close = np.abs(shot - final).max(axis=-1) < 20
        arm = ((np.ptp(shot, axis=-1) < 8) & (shot.mean(axis=-1) > 120) & (shot.mean(axis=-1) < 244))[grey].mean()
        drawn = close[table].mean() > 0.9 and close[laptop_top].mean() > 0.9  # faded in, the dark laptop too
        if scene_at is None and drawn and arm > 0.75:
            scene_at = t
        if letters_at is None and drawn and ink.any() and close[ink].mean() > 0.9:
            letters_at = t
        if label_at is None and drawn and label.any() and close[label].mean() > 0.9:
            label_at = t
    return scene_at, letters_at, label_at


def run_once(url: str, pw, seconds: float, view) -> tuple[float | None, float | None, float | None]:
    """One participant's first screen with a 3D view: the frames Chromium draws (its screencast, each frame with
    the time it was drawn), cropped to the view; the seconds from the page's start to the scene, to the letters and
    to the laptop's label (:func:`first_frames`)."""
    import base64

    import httpx
    from PIL import Image

    person = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    arm = httpx.post(f"{url}/api/arm", headers={"X-Token": person["token"]}).json()
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--use-angle=swiftshader",
                                                                 "--enable-unsafe-swiftshader", "--no-sandbox"])
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    layout = (f'<link rel="stylesheet" href="{url}/static/style.css"><body class="with-arm"><main><div id="view-box">'
              f'<iframe id="view" src="{url}{arm["view"]}"></iframe></div></main></body>')
    page.route(f"{url}/view-test", lambda route: route.fulfill(body=layout, content_type="text/html"))
    cdp = page.context.new_cdp_session(page)
    frames = []

    def frame(event) -> None:
        frames.append((event["metadata"]["timestamp"], event["data"]))
        cdp.send("Page.screencastFrameAck", {"sessionId": event["sessionId"]})

    cdp.on("Page.screencastFrame", frame)
    cdp.send("Page.startScreencast", {"format": "png", "everyNthFrame": 1})
    begin = time.time()
    page.goto(f"{url}/view-test", wait_until="commit")
    while time.time() - begin < seconds:
        page.wait_for_timeout(200)
    box = page.locator("#view").bounding_box()
    cdp.send("Page.stopScreencast")
    browser.close()
    shots = []
    for stamp, data in frames:
        image = np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"))
        shots.append((stamp - begin, image[int(box["y"]) + 2:int(box["y"] + box["height"]) - 2,
                                           int(box["x"]) + 2:int(box["x"] + box["width"]) - 2]))
    from asqrl.study.arm.camera import CAMERA_FOV

    height, width = shots[-1][1].shape[:2]
    position, look_at = view.default_camera(width / height)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    obj = view.scene.objects["laptop"]
    r = np.asarray(obj.position, dtype=float) + [0.0, 0.0, obj.size[2] + 0.005] - position
    focal = (height / 2) / np.tan(CAMERA_FOV / 2)
    laptop = (width / 2 + focal * (r @ right) / (r @ forward), height / 2 - focal * (r @ up) / (r @ forward))
    return first_frames(shots, laptop)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=60.0, help="how long each run records frames")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import default_protocol, parse_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    env = get_environment("franka", pairs=60)
    view = ArmView(env.arm)
    with TemporaryDirectory() as folder:
        store = Store(Path(folder) / "study.sqlite")
        app = create_app(parse_protocol(tomllib.loads(default_protocol())), store, env.arm, "admin-secret",
                         default_protocol(), env, view)
        delays = []
        with running(app) as url, sync_playwright() as pw:
            for k in range(args.runs):
                scene, letters, label = run_once(url, pw, args.seconds, view)
                if scene is None or letters is None or label is None:
                    print(f"run {k + 1}: not all drawn in {args.seconds} s (scene {scene}, letters {letters}, "
                          f"label {label})", flush=True)
                    continue
                delays.append((letters - scene, label - scene))
                print(f"run {k + 1}: the scene at {scene:.2f} s, the letters {letters - scene:+.2f} s after it, "
                      f"the laptop's label {label - scene:+.2f} s", flush=True)
        store.close()
    view.close()
    if delays:
        letters, label = np.median(np.array(delays), axis=0)
        print(f"medians over {len(delays)} runs: the letters {letters:+.2f} s after the scene, the laptop's label "
              f"{label:+.2f} s")


if __name__ == "__main__":
    main()
