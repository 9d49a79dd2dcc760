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
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")
playwright = pytest.importorskip("playwright.sync_api")

from browser_helpers import drag_to, tab, watch_policy  # noqa: E402

CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHOTS = os.environ.get("ASQ_SCREENSHOTS")  # a folder: save the main screens there (docs/screenshots)
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")]


def study_file(folder: Path) -> Path:
    from asqrl.study.protocol import default_protocol

    text = default_protocol().replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
    text = text.replace('[[tasks]]\nname = "familiarisation"\nunderspecified = "coffee"\npractice = true\n\n', "")
    text = text.replace('[[tasks]]\nname = "human"\nunderspecified = "human"\n\n', "")
    # a take must last 3 s here (1 s by default), so that the test's too-short take, stopped as fast as the page
    # answers, is too short even on a busy machine; every take dragged with the mouse lasts longer
    text = text.replace("min_seconds = 1.0", "min_seconds = 3.0")
    assert "min_seconds = 3.0" in text
    path = folder / "study.toml"
    path.write_text(text)
    return path


@pytest.fixture
def live(tmp_path):
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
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


VIEWPORT = {"width": 1280, "height": 800}
MAIN_BUTTON = "#next, #record"  # each screen's button to go on (the demonstration's first is Record)


def in_view(page, selector=MAIN_BUTTON):
    """Is the screen's main button inside the window, with nothing scrolled?"""
    box = page.locator(selector).first.bounding_box()
    return box is not None and page.evaluate("window.scrollY") == 0 and box["y"] + box["height"] <= VIEWPORT["height"]


TITLE = "Teaching a robot to carry a mug of coffee"  # the study file's (every condition shows it alike)


def header_text(page):
    """The tab's title and the header, but for the study's title ("…a mug of coffee" is the study's, not a task's)."""
    return (page.title() + "\n" + page.inner_text("header")).replace(TITLE, "")


def unnamed(page, condition, names=("laptop", "distance to the laptop")):
    """Under a condition that must not name the task's feature, the whole document, its attributes (the body's
    data-step) included, holds neither the task's name nor its feature's words (the 3D view's frame is another
    document: its scene shows the laptop, as it shows every object)."""
    if condition in ("Unguided", "Rollout"):
        html = page.evaluate("document.documentElement.outerHTML")
        assert page.evaluate("document.body.dataset.step").count("/t1/")  # the step by its alias
        for name in names:
            assert name not in html, (condition, name, html[html.find(name) - 200:html.find(name) + 100])


def take_state(page):
    """The page's status and check lines, once the take's state is shown."""
    return page.inner_text("#take-status"), page.inner_text("#take-check")


def record_and_drag(page, view, participant, goal, box, timings=None, replace=False):
    """Record (``replace``: confirm throwing the held take away), drag the cup to ``goal`` with the mouse, Stop:
    one take, as a participant gives it."""
    begun = time.monotonic()
    page.click("#record")
    if replace:
        page.click("#confirm-record")
    page.wait_for_function("() => document.querySelector('#record').classList.contains('on')")
    gap = drag_to(page, view, participant, goal, box=box)
    page.click("#record")  # Stop
    page.wait_for_function("() => document.querySelector('#record').textContent.includes('Record')")
    page.wait_for_function("() => document.querySelector('#take-check').textContent.length > 0")
    if timings is not None:
        timings.append(time.monotonic() - begun)
    return gap


def test_one_participant_through_the_whole_study_in_chromium(live, tmp_path):
    url, view, store, env = live
    from playwright.sync_api import sync_playwright

    words = {f.name for f in env.arm.features} | {f.description for f in env.arm.features}
    timings = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
        context = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        context.set_default_timeout(120_000)  # software WebGL on a busy machine: the 3D view can take a while
        context.grant_permissions(["clipboard-read", "clipboard-write"], origin=url)
        violations = watch_policy(context)  # the pages' Content-Security-Policy holds, whatever is clicked
        admin = context.new_page()
        admin.goto(f"{url}/admin#token=admin-secret")
        admin.click("#add")
        link = admin.inner_text("#new-participant-link")
        assert link.startswith(f"{url}/#token=")
        admin.wait_for_function("() => document.querySelector('#summary').textContent.startsWith('1 participant,')")
        # the study file's information is still `init`'s placeholder: the page says so
        assert "information for participants ([study] information) is still the placeholder" in admin.inner_text(
            "#study-warnings")
        # Copy: to the clipboard where there is one (this page is on 127.0.0.1), else the link is selected for
        # Ctrl+C (plain HTTP from another machine has no clipboard API), and the table holds still meanwhile
        # the link is a link, in the table too; "Copied the link." moves nothing below it
        assert admin.get_attribute("#new-participant-link", "href") == link
        assert admin.get_attribute("#people a", "href") == link
        table = admin.locator("#people").bounding_box()
        admin.click("#new-link button.copy")
        admin.wait_for_function("() => document.querySelector('#copied').textContent !== ''")
        assert "Copied" in admin.inner_text("#copied") and admin.evaluate("navigator.clipboard.readText()") == link
        assert admin.locator("#people").bounding_box() == table
        admin.evaluate("Object.defineProperty(navigator, 'clipboard', {value: undefined, configurable: true})")
        admin.click("#people button.copy")
        admin.wait_for_function("() => document.querySelector('#copied').textContent.includes('selected')")
        assert admin.evaluate("window.getSelection().toString()") == link
        admin.wait_for_timeout(2500)  # a refresh's time: the selection stays
        assert admin.evaluate("window.getSelection().toString()") == link
        admin.evaluate("window.getSelection().removeAllRanges()")
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.add_init_script("""new MutationObserver(() => {
            const cover = document.getElementById("view-loading");
            if (cover && !cover.hidden) window.asqCoverShown = true;
        }).observe(document, { attributes: true, subtree: true, attributeFilter: ["hidden"] });""")
        page.goto(link)
        shot(page, "1-consent")
        assert in_view(page)
        assert page.inner_text("#title") == TITLE and page.title() == TITLE  # the study file's
        assert page.inner_text("#information").startswith("REPLACE-WITH-the information about this study")
        assert page.locator("#next").is_disabled()  # Start is off until the box is ticked
        page.check("#agree")
        assert page.locator("#next").is_enabled()
        page.click("#next")
        page.fill("#age", "34")
        page.fill("#gender", "woman")
        page.check("input[name=experience][value='5']")
        assert in_view(page)
        page.click("#next")
        order = store.participants()[0]["conditions"]
        participant = store.participants()[0]["participant"]
        targets = {"Unguided": "C", "Rollout": "E", "Explanation": "G"}
        for position, condition in enumerate(order, start=1):
            page.wait_for_selector("text=I am ready")
            assert condition in page.inner_text("h2") and in_view(page)
            if position == 1:
                shot(page, "2-introduction")
            page.click("#next")
            said = page.locator("#robot-says")
            said.wait_for()
            if condition == "Rollout":
                assert said.inner_text() == "This is how I think I should do it"
                before = page.locator("#next").bounding_box()
                page.click("#play")
                page.wait_for_function("() => !document.querySelector('#next').disabled", timeout=60_000)
                asked = "Show me how best to move to the edge of the table."
                assert said.inner_text() == asked
                # the bubble grew and Show me became Show it again: Continue is where the click was aimed
                assert page.locator("#next").bounding_box() == before
                assert page.inner_text("#play") == "Show it again"
            elif condition == "Explanation":
                asked = ("I am uncertain how to handle distance to the laptop. Show me how best to move to the edge of "
                         "the table, focusing on distance to the laptop.")
                shot(page, "3-explanation")
            else:
                asked = "Show me how to move the mug to the edge of the table."
            assert said.inner_text() == asked and in_view(page)
            assert not any(w in header_text(page) for w in words), header_text(page)  # "Task 1", never its name
            unnamed(page, condition)
            page.click("#next")
            page.click(f"[data-target={targets[condition]}]")
            assert in_view(page)
            unnamed(page, condition)
            page.click("#next")
            page.wait_for_selector("#record")
            if position == 1:  # the first 3D view said it was loading until its scene was there, then showed it
                page.wait_for_selector("#view-loading", state="hidden", timeout=60_000)
                assert page.evaluate("window.asqCoverShown === true") and view.session(participant).clients
            unnamed(page, condition)
            # the robot's words stay beside the arm while demonstrating; the header names no feature
            assert page.inner_text("#robot-says") == asked and in_view(page)
            assert not any(w in header_text(page) for w in words), header_text(page)
            goal = env.arm.scene.endpoints.targets[targets[condition]]
            box = page.locator("#view").bounding_box()
            tab(view, participant)  # the scene is built
            frame = page.frame_locator("#view")
            assert frame.locator("canvas").first.is_visible()
            for developer in ('[data-testid="floating-panel"]', "text=Dev Settings", "text=Scene tree",
                              "text=Reset View"):  # viser's own panel: not for participants
                assert frame.locator(developer).count() == 0 or not frame.locator(developer).first.is_visible()
            other = "A" if targets[condition] != "A" else "B"
            # the buttons stay where they are while the take's status, its checks and a question come and go
            buttons = ("#record", "#submit", f"[data-other-target={other}]")
            where = {b: page.locator(b).bounding_box() for b in buttons}
            if position == 1:
                # a take in which the cup never moves: refused, with its reason, and Submit stays off
                page.click("#record")
                page.wait_for_function("() => document.querySelector('#record').classList.contains('on')")
                page.click("#record")
                page.wait_for_function("() => document.querySelector('#take-check').textContent.length > 0")
                assert "The cup did not move" in take_state(page)[1]
                assert page.locator("#submit").is_disabled()
                assert {b: page.locator(b).bounding_box() for b in buttons} == where
                # a new take throws a refused one away without asking; one that moves in a blink is too short (the
                # cup moved as a drag moves it)
                page.click("#record")
                page.wait_for_function("() => document.querySelector('#record').classList.contains('on')")
                assert page.locator("#confirm").is_hidden()
                start = view._tool(view.session(participant).q)
                view.move(participant, start + [0.0, 0.15, 0.0])  # 15 cm at once, stopped at once: the Stop is
                page.evaluate("document.querySelector('#record').click()")  # the page's, without waiting for a frame
                page.wait_for_function("() => document.querySelector('#take-check').textContent.length > 0")
                assert "lasted only" in take_state(page)[1], take_state(page)
                assert page.locator("#submit").is_disabled()
                # one that ends at the wrong target, with the mouse (again no question: that take was refused)
                record_and_drag(page, view, participant, env.arm.scene.endpoints.targets[other], box)
                assert page.locator("#confirm").is_hidden()
                assert f"The cup ended at target {other}, not {targets[condition]}" in take_state(page)[1]
                assert page.locator("#submit").is_disabled()
                reply = page.evaluate("""async () => {  // the server refuses it too, if the page were to submit it
                    const headers = {'X-Token': sessionStorage.getItem('asq-participant'),
                                     'X-Tab': sessionStorage.getItem('asq-tab'), 'Content-Type': 'application/json'};
                    const take = await (await fetch('api/arm/take', {headers})).json();
                    const reply = await fetch('api/session', {method: 'POST', headers, body: JSON.stringify(
                        {step: document.body.dataset.step, answer: {take: take.id}})});
                    return [reply.status, (await reply.json()).detail];
                }""")
                assert reply[0] == 422 and f"at target {other}, not" in reply[1], reply
                page.click("#redo")  # Submit was off already: wait for what the redo changes (no take held)
                page.wait_for_function("() => document.querySelector('#redo').disabled && "
                                       "document.querySelector('#take-check').textContent === ''")
                assert page.locator("#submit").is_disabled()
                assert np.allclose(view.session(participant).q, view.start_q)
                # another target, and back, with real clicks on its buttons (a drop-down list was missed by mouse)
                page.click(f"[data-other-target={other}]")
                page.wait_for_function(f"() => document.querySelector('.goal').textContent.includes('target {other}')")
                assert page.locator(f"[data-other-target={targets[condition]}]").is_visible()
                page.click(f"[data-other-target={targets[condition]}]")
                page.wait_for_function("() => document.querySelector('.goal').textContent.includes("
                                       f"'target {targets[condition]}')")
                changed = [e for e in store.events() if e["event"] == "target changed"]
                assert [e["detail"] for e in changed][-2:] == [f"{targets[condition]} -> {other}",
                                                              f"{other} -> {targets[condition]}"], changed
            gap = record_and_drag(page, view, participant, goal, box, timings)
            assert gap < view.tolerance, f"the cup ended {gap:.3f} m from target {targets[condition]}"
            assert page.inner_text("#take-check").startswith(f"The cup reached target {targets[condition]}")
            if position == 1:
                shot(page, "4-demonstration")
                page.click("#record")  # a take that passes is not thrown away without asking
                assert page.locator("#confirm").is_visible() and "Record again?" in page.inner_text("#confirm")
                assert {b: page.locator(b).bounding_box() for b in buttons} == where
                page.click("#keep")
                assert page.locator("#confirm").is_hidden() and not page.locator("#submit").is_disabled()
            page.click("#submit")
            page.wait_for_selector("input[name=emphasised]")
            assert in_view(page)
            page.check("input[name=emphasised][value=laptop]")
            page.click("#next")
            page.wait_for_selector(".tlx input[type=range]")
            assert in_view(page)
            page.click("#next")  # no scale rated yet: refused on the page, naming them
            assert "Mental demand" in page.inner_text(".error") and "not rated yet" in page.inner_text(".error")
            sliders = page.locator(".tlx input[type=range]").all()
            for i, scale in enumerate(sliders[1:], start=1):
                scale.fill(str(5 * (4 + i + position)))
            page.click("#next")
            error = page.inner_text(".error")
            assert "Mental demand" in error and "Physical" not in error  # the one still untouched
            # a click exactly on the middle (50, where the slider starts) counts once touched
            bounds = sliders[0].bounding_box()
            page.mouse.click(bounds["x"] + bounds["width"] / 2, bounds["y"] + bounds["height"] / 2)
            if position == 1:
                shot(page, "5-tlx")
            page.click("#next")
        page.wait_for_selector("input[name=preference]")
        page.check("input[name=preference][value=Explanation]")
        page.fill("#reason", "It told me what it did not understand.")
        assert in_view(page)
        shot(page, "6-preference")
        page.click("#next")
        page.wait_for_selector("text=Thank you")
        admin.wait_for_selector("td .done", timeout=10_000)
        shot(admin, "7-experimenter")
        with admin.expect_download() as download:
            admin.click("#export")
        archive = zipfile.ZipFile(download.value.path())
        assert not errors, errors
        assert not violations, violations
        browser.close()
    print(f"one scripted demonstration (Record, mouse drags, Stop): {', '.join(f'{t:.1f}' for t in timings)} s")

    def table(name):
        return list(csv.DictReader(io.TextIOWrapper(archive.open(name), encoding="utf-8")))

    people = table("participants.csv")
    assert people[0]["age"] == "34" and people[0]["robot_experience"] == "5"
    assert people[0]["preference"] == "Explanation" and people[0]["order"] == "+".join(order)
    demos = table("demonstrations.csv")
    assert [d["condition"] for d in demos] == list(order)
    assert all(d["source"] == "browser" and d["task"] == "laptop" for d in demos)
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
    assert all(t["mental"] == "50" for t in tlx)  # the click on the middle counted
    events = [e["event"] for e in table("events.csv")]
    assert events.count("submitted") == 3 and {"record", "stop", "grab", "release", "screen"} <= set(events)
    emphasis = table("emphasis.csv")
    assert [e["category"] for e in emphasis] == ["underspecified"] * 3
    if SHOTS:
        shutil.copy(tmp_path / "study.toml", Path(SHOTS) / "study-used-for-the-screenshots.toml")


# -- the two conditions of issue 24: Ask-first's question, Visual's explanation in the 3D view -----------------------
def two_condition_file(folder: Path) -> Path:
    """Ask-first and Visual, two tasks (the person, the laptop), one demonstration each."""
    from asqrl.study.protocol import default_protocol

    text = default_protocol(conditions=["visual", "askfirst"])
    text = text.replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
    text = text.replace('[[tasks]]\nname = "familiarisation"\nunderspecified = "coffee"\npractice = true\n\n', "")
    path = folder / "study.toml"
    path.write_text(text)
    return path


@pytest.fixture
def live_two(tmp_path):
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    path = two_condition_file(tmp_path)
    protocol = load_protocol(path)
    assert [t.name for t in protocol.tasks] == ["human", "laptop"]
    env = get_environment("franka", pairs=60)
    view = ArmView(env.arm)
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", path.read_text(), env, view)
    app.state.study.prepare()
    with running(app) as url:
        yield url, view, store, env
    view.close()
    store.close()


def test_ask_first_and_visual_in_chromium_with_the_mouse(live_two, monkeypatch, tmp_path):
    """Ask-first: No for the person's task ends it (the next question follows), Yes for the laptop's leads to
    the Explanation request; Visual: the trace and region in the 3D view with their words, Show me plays the
    counterfactual pair path by path, named in words, and is recorded. At 1280×800, every answer a click."""
    from playwright.sync_api import sync_playwright

    monkeypatch.setattr("asqrl.study.arm.playback.PAIR_SECONDS", 2.5)
    url, view, store, env = live_two
    words = {f.name: f.description for f in env.arm.features}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
        context = browser.new_context(viewport=VIEWPORT)
        context.set_default_timeout(120_000)
        violations = watch_policy(context)  # a Visual explanation's legend and pair included
        number, token = store.add_participant()
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{url}/#token={token}")
        page.click("#agree")
        page.click("#next")
        page.click("#age")
        page.keyboard.type("41")
        page.click("input[name=experience][value='2']")
        page.click("#next")
        order = store.participants()[0]["conditions"]
        assert sorted(order) == ["Ask-first", "Visual"]
        demonstrated = []

        def step():
            return page.evaluate("document.body.dataset.step")

        def demonstrate(target):
            page.click(f"[data-target={target}]")
            page.click("#next")
            page.wait_for_selector("#record")
            box = page.locator("#view").bounding_box()
            gap = record_and_drag(page, view, number, env.arm.scene.endpoints.targets[target], box)
            assert gap < view.tolerance
            page.click("#submit")
            page.wait_for_selector("input[name=emphasised]")
            page.click("input[name=emphasised][value=laptop]")
            page.click("#next")
            demonstrated.append(target)

        def rate():
            page.wait_for_selector(".tlx input[type=range]")
            for slider in page.locator(".tlx input[type=range]").all():
                b = slider.bounding_box()
                page.mouse.click(b["x"] + b["width"] * 0.3, b["y"] + b["height"] / 2)
            page.click("#next")

        for position, condition in enumerate(order, start=1):
            page.wait_for_selector("text=I am ready")
            page.click("#next")
            if condition == "Ask-first":
                page.wait_for_selector("#yes")
                assert step().endswith("/t1/ask")  # the person's task, the file's first, by its place only
                assert page.inner_text("#robot-says") == "Does distance to the person matter for this task?"
                assert in_view(page, "#yes") and in_view(page, "#no")
                assert not any(w in header_text(page) for w in (*words, *words.values())), header_text(page)
                # the two answers look alike: the page suggests neither
                assert page.get_attribute("#yes", "class") == page.get_attribute("#no", "class")
                assert page.locator("#view-box").is_hidden()
                shot(page, "8-ask-first")
                page.click("#no")  # the person's task ends here: the laptop's question follows
                page.wait_for_function("() => document.body.dataset.step.endsWith('/t2/ask')")
                assert page.inner_text("#robot-says") == "Does distance to the laptop matter for this task?"
                page.click("#yes")  # the Explanation request follows
                page.wait_for_function("() => document.body.dataset.step.endsWith('/t2/request')")
                assert "I am uncertain how to handle distance to the laptop" in page.inner_text("#robot-says")
                assert in_view(page)
                page.click("#next")
                demonstrate("D")
            else:
                for place, task in enumerate(("human", "laptop"), start=1):
                    page.wait_for_function(f"() => document.body.dataset.step.endsWith('/t{place}/request')")
                    said = page.inner_text("#robot-says")
                    assert said.startswith(f"I am uncertain how to handle {words[task]}: my path is coloured by it")
                    thing = words[task].removeprefix("distance to ")
                    legend = page.inner_text("#legend")
                    assert f"red: close to {thing}" in legend and f"blue: far from {thing}" in legend, legend
                    assert in_view(page) and in_view(page, "#show-pair")
                    client, _ = tab(view, number)
                    drawn = view.session(number).drawn[client.client_id]
                    assert {"trace", "dots"} <= set(drawn)  # the trace is in the 3D view
                    assert view.session(number).visual["feature"] == task
                    if task == "human":
                        if SHOTS:
                            page.wait_for_timeout(20_000)  # software WebGL draws the labels' text late
                        shot(page, "9-visual")
                        # every sentence the page puts beside the view, in order: the page polls the server, so
                        # when it shows a path's words the server may have moved on; the record is what it showed
                        page.evaluate("""() => { const node = document.querySelector('#showing');
                            window.said = [];
                            new MutationObserver(() => { const t = node.textContent;
                                if (t && window.said[window.said.length - 1] !== t) window.said.push(t); })
                              .observe(node, {childList: true, characterData: true, subtree: true}); }""")
                        page.click("#show-pair")
                        session = view.session(number)

                        def during(which):  # the server plays each path for seconds: look while it shows it
                            deadline = time.monotonic() + 30
                            while time.monotonic() < deadline:
                                with session.lock:
                                    if session.showing == which:
                                        now = session.drawn[client.client_id]
                                        return which in now, now["trace"].visible
                                time.sleep(0.02)
                            raise AssertionError(f"the robot never showed the path {which!r}")

                        assert during("matters") == (True, False)  # the path drawn, the trace hidden
                        assert during("ignored") == (True, False)
                        if SHOTS:
                            page.wait_for_timeout(1_500)  # the second path most of the way along
                        shot(page, "10-show-me")
                        page.wait_for_function("() => !document.querySelector('#show-pair').disabled")
                        assert page.inner_text("#show-pair") == "Show me again"
                        said = page.evaluate("window.said")
                        the = f"the {words[task]}"
                        assert said == [f"If {the} mattered, I would move like this (purple).",
                                        "If it did not matter, I would move like this (teal).",
                                        f"That was how I would move if {the} mattered (purple), then if it did not (teal)."]
                        drawn = view.session(number).drawn[client.client_id]  # drawn again
                        assert drawn["trace"].visible and "ignored" not in drawn  # the trace is back
                    page.click("#next")
                    page.wait_for_selector("[data-target]")
                    assert "red: close to" in page.inner_text("#legend")  # the words stay beside the view
                    demonstrate({"human": "B", "laptop": "G"}[task])
            rate()
        page.wait_for_selector("input[name=preference]")
        page.click("input[name=preference][value=Visual]")
        page.click("#next")
        page.wait_for_selector("text=Thank you")
        assert not errors, errors
        assert not violations, violations
        browser.close()
    from asqrl.study.export import export

    export(store, tmp_path / "export")

    def table(name):
        with open(tmp_path / "export" / name, newline="", encoding="utf-8") as f:
            return list(csv.DictReader(f))

    asked = table("answers.csv")
    assert [(a["task"], a["feature"], a["matters"]) for a in asked] == [("human", "human", "no"),
                                                                      ("laptop", "laptop", "yes")], asked
    demos = table("demonstrations.csv")
    assert sorted((d["condition"], d["task"], d["target"]) for d in demos) == [
        ("Ask-first", "laptop", "D"), ("Visual", "human", "B"), ("Visual", "laptop", "G")]  # none after the No
    shown = table("explanations.csv")
    played = [e for e in shown if e["what"] == "counterfactual"]
    assert [(e["condition"], e["task"]) for e in played] == [("Visual", "human")], shown
    assert {e["task"] for e in shown if e["what"] == "trace" and e["condition"] == "Visual"} == {"human", "laptop"}
    assert not any(e["what"] in ("trace", "counterfactual") for e in shown if e["condition"] == "Ask-first")
