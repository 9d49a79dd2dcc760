"""One participant through the whole study in a real browser (Debian's Chromium driven by Playwright).

The server runs in this process (uvicorn in a thread), so the test can ask the 3D
view where its camera is and drag the cup's gizmo with the mouse where the browser
draws it. The study file is the paper's, cut to one task with one demonstration per
condition, so that the flow (consent to preference, all three conditions, the
Rollout's playback included) takes about a minute.
"""

import csv
import io
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")
playwright = pytest.importorskip("playwright.sync_api")

from browser_helpers import drag_to  # noqa: E402

CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHOTS = os.environ.get("ASQ_SCREENSHOTS")  # a folder: save the main screens there (docs/screenshots)
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")]


def study_file(folder: Path) -> Path:
    from asqrl.study.protocol import default_protocol

    text = default_protocol().replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
    text = text.replace('[[tasks]]\nname = "familiarisation"\nunderspecified = "coffee"\npractice = true\n\n', "")
    text = text.replace('[[tasks]]\nname = "human"\nunderspecified = "human"\n\n', "")
    path = folder / "study.toml"
    path.write_text(text)
    return path


@pytest.fixture
def live(tmp_path):
    from asqrl.envs import get_environment
    from asqrl.study.arm_view import ArmView
    from asqrl.study.protocol import load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    path = study_file(tmp_path)
    protocol = load_protocol(path)
    assert [t.name for t in protocol.tasks] == ["laptop"] and protocol.demonstrations_per_task == 1
    env = get_environment("franka", pairs=60)
    view = ArmView(env.arm)
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", path.read_text(), env, view)
    app.state.study.prepare()
    with running(app) as url:
        yield url, view, store, env
    view.close()
    store.close()


def drag_cup(page, view, participant, goal):
    """Pull the cup to ``goal`` with the mouse, as a participant would (:func:`browser_helpers.drag_to`)."""
    drag_to(page, view, participant, goal)


def shot(page, name):
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(SHOTS) / f"{name}.png"))


def test_one_participant_through_the_whole_study_in_chromium(live, tmp_path):
    url, view, store, env = live
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
        context = browser.new_context(viewport={"width": 1200, "height": 1000}, accept_downloads=True)
        admin = context.new_page()
        admin.goto(f"{url}/admin#token=admin-secret")
        admin.click("#add")
        link = admin.inner_text("#new-participant-link")
        assert link.startswith(f"{url}/#token=")
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(link)
        shot(page, "1-consent")
        page.click("#next")  # without the box ticked: refused on the page
        assert "tick the box" in page.inner_text(".error")
        page.check("#agree")
        page.click("#next")
        page.fill("#age", "34")
        page.fill("#gender", "woman")
        page.check("input[name=experience][value='5']")
        page.click("#next")
        order = store.participants()[0]["conditions"]
        targets = {"Unguided": "C", "Rollout": "E", "Explanation": "G"}
        for position, condition in enumerate(order, start=1):
            page.wait_for_selector("text=I am ready")
            assert condition in page.inner_text("h2")
            if position == 1:
                shot(page, "2-introduction")
            page.click("#next")
            said = page.locator("#robot-says")
            said.wait_for()
            if condition == "Rollout":
                assert said.inner_text() == "This is how I think I should do it"
                page.click("#play")
                page.wait_for_function("!document.querySelector('#next').disabled", timeout=60_000)
                assert said.inner_text() == "Show me how best to move to the edge of the table."
            elif condition == "Explanation":
                assert said.inner_text() == ("I am uncertain how to handle distance to the laptop. Show me how best to "
                                             "move to the edge of the table, focusing on distance to the laptop.")
                shot(page, "3-explanation")
            else:
                assert said.inner_text() == "Show me how to move the mug to the edge of the table."
            page.click("#next")
            page.click(f"[data-target={targets[condition]}]")
            page.click("#next")
            page.wait_for_selector("#record")
            participant = store.participants()[0]["participant"]
            page.click("#record")
            page.wait_for_function("document.querySelector('#record').classList.contains('on')")
            goal = env.arm.scene.endpoints.targets[targets[condition]]
            before = view._tool(view.session(participant).q)
            drag_cup(page, view, participant, goal)
            moved = np.linalg.norm(view._tool(view.session(participant).q)[:2] - before[:2])
            assert moved > 0.1, f"the dragged cup moved only {moved:.3f} m"
            frame = page.frame_locator("#view")
            assert frame.locator("canvas").first.is_visible()
            for developer in ('[data-testid="floating-panel"]', "text=Dev Settings", "text=Scene tree",
                              "text=Reset View"):  # viser's own panel: not for participants
                assert frame.locator(developer).count() == 0 or not frame.locator(developer).first.is_visible()
            if position == 1:
                shot(page, "4-demonstration")
                page.click("#record")  # stop, then redo: the first take is thrown away
                page.click("#redo")
                page.wait_for_function("document.querySelector('#submit').disabled")
                assert np.allclose(view.session(participant).q, view.start_q)
                page.click("#record")
                drag_cup(page, view, participant, goal)
            page.click("#record")  # stop
            page.wait_for_function("!document.querySelector('#submit').disabled")
            page.click("#submit")
            page.wait_for_selector("input[name=emphasised]")
            page.check("input[name=emphasised][value=laptop]")
            page.click("#next")
            page.wait_for_selector(".tlx input[type=range]")
            page.click("#next")  # no scale rated yet: refused on the page
            assert "rate every scale" in page.inner_text(".error")
            for i, scale in enumerate(page.locator(".tlx input[type=range]").all()):
                scale.fill(str(5 * (4 + i + position)))
            if position == 1:
                shot(page, "5-tlx")
            page.click("#next")
        page.wait_for_selector("input[name=preference]")
        page.check("input[name=preference][value=Explanation]")
        page.fill("#reason", "It told me what it did not understand.")
        shot(page, "6-preference")
        page.click("#next")
        page.wait_for_selector("text=Thank you")
        admin.wait_for_selector("td .done", timeout=10_000)
        shot(admin, "7-experimenter")
        with admin.expect_download() as download:
            admin.click("#export")
        archive = zipfile.ZipFile(download.value.path())
        assert not errors, errors
        browser.close()

    def table(name):
        return list(csv.DictReader(io.TextIOWrapper(archive.open(name), encoding="utf-8")))

    people = table("participants.csv")
    assert people[0]["age"] == "34" and people[0]["robot_experience"] == "5"
    assert people[0]["preference"] == "Explanation" and people[0]["order"] == "+".join(order)
    demos = table("demonstrations.csv")
    assert [d["condition"] for d in demos] == list(order)
    assert all(d["source"] == "sim" and d["task"] == "laptop" for d in demos)
    assert [d["target"] for d in demos] == [targets[c] for c in order]
    assert all(float(d["duration_s"]) > 1.0 for d in demos)
    for d in demos:  # the raw samples: a real drag, from the start towards the chosen target
        samples = list(csv.reader(io.TextIOWrapper(archive.open(d["trajectory"]), encoding="utf-8")))
        q = np.array(samples[1:], dtype=float)[:, 1:]
        assert len(q) > 10
        tool = env.arm.tool_frames(q)[2]
        goal = env.arm.scene.endpoints.targets[d["target"]]
        assert np.linalg.norm(tool[-1, :2] - goal[:2]) < np.linalg.norm(tool[0, :2] - goal[:2]) - 0.1
    tlx = table("tlx.csv")
    assert len(tlx) == 3 and [int(t["position"]) for t in tlx] == [1, 2, 3]
    emphasis = table("emphasis.csv")
    assert [e["category"] for e in emphasis] == ["underspecified"] * 3
    if SHOTS:
        shutil.copy(tmp_path / "study.toml", Path(SHOTS) / "study-used-for-the-screenshots.toml")
