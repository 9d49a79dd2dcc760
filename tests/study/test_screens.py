"""Every screen of the study at the two small screens labs and participants have (1280×800, 1366×768): its main
button is in the window with nothing scrolled (a Visual request's Show me too), and the ask-first question's answers
are reached with the keyboard. The answers go through the API (the arm is not needed here: the browser test drags
it); the page is reloaded at each step, as a participant resuming would see it. The study has Rollout, Visual and
Ask-first, so that every kind of screen is seen (Ask-first's request is the Explanation's).

The 3D view is a blank frame where the page opens it (``POST /api/arm`` answered by the test), laid out as the
study's, with a take held that passes its checks; the practice's demonstrations are submitted with the page's own
Submit (the test hands its ``{"take"}`` on as a simulated participant's samples), so that the next screen shows
how the last one went, as a participant sees it, and Record stays where it was on the one before."""

import os
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
playwright = pytest.importorskip("playwright.sync_api")
from study_helpers import reaching  # noqa: E402

CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHOTS = os.environ.get("ASQ_SCREENSHOTS")  # a folder: save the practice's second demonstration there
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")]
SIZES = ((1280, 800), (1366, 768))
MAIN = {"demonstration": "#record", "ask": "#yes, #no"}  # the screen's buttons to go on; #next elsewhere


def test_every_screens_main_button_is_in_view_at_1280x800_and_1366x768(tmp_path):
    import httpx
    from playwright.sync_api import sync_playwright

    from asqrl.envs import get_environment
    from asqrl.study.protocol import TLX_SCALES, default_protocol, load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    text = default_protocol(conditions=["rollout", "visual", "askfirst"])
    text = text.replace("demonstrations_per_task = 3", "demonstrations_per_task = 2")  # the practice's 2nd: its note
    text = text.replace('[[tasks]]\nname = "human"\nunderspecified = "human"\n\n', "")
    (tmp_path / "study.toml").write_text(text)
    protocol = load_protocol(tmp_path / "study.toml")
    env = get_environment("franka", pairs=60)
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", text, env)
    app.state.study.prepare()
    answers = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 3},
               "target": {"target": "C"}, "emphasis": {"emphasised": ["laptop"]}, "tlx": {s: 50 for s in TLX_SCALES},
               "ask": {"matters": True}, "preference": {"preference": "Visual", "reason": ""}}
    seen, record, now, emphasis, emphases = [], {}, {}, {}, []
    held = {"recording": False, "take": {"id": "take-1", "duration_s": 2.5, "interrupted": None, "check": {"ok": True},
                                         "feedback": "The cup reached target C and stayed upright (it tilted at most 0°)."}}

    def submitted(route):
        """The page's Submit of a practice demonstration ({"take"}): handed on as a simulated participant's."""
        number, view = now["number"], now["view"]
        if route.request.method == "POST" and '"take"' in (route.request.post_data or ""):
            t, q = reaching(env, view["target"])
            reply = httpx.post(f"{url}/api/admin/participants/{number}/demonstration",
                               headers={"X-Admin-Token": "admin-secret"}, json={"step": view["key"], "t": t, "q": q})
            route.fulfill(status=reply.status_code, json=reply.json())
        else:
            route.continue_()

    with running(app) as url, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        for width, height in SIZES:
            page = browser.new_context(viewport={"width": width, "height": height}).new_page()
            number, token = store.add_participant()
            h = {"X-Token": token}
            page.route(f"{url}/api/arm", lambda route: route.fulfill(
                json={"view": "about:blank", **held}) if route.request.method == "POST" else route.continue_())
            page.goto(f"{url}/#token={token}")
            while True:
                view = httpx.get(f"{url}/api/session", headers=h).json()
                if view["kind"] == "done":
                    break
                page.wait_for_function(f"() => document.body.dataset.step === {view['key']!r}")
                page.locator(MAIN.get(view["kind"], "#next")).first.wait_for()
                if view["kind"] == "consent":  # Start looks and is off until the box is ticked
                    assert page.locator("#next").is_disabled()
                    assert float(page.eval_on_selector("#next", "b => getComputedStyle(b).opacity")) < 0.6
                    page.check("#agree")
                    assert page.locator("#next").is_enabled()
                selectors = MAIN.get(view["kind"], "#next").split(", ")
                if view["kind"] == "request" and view.get("visual"):
                    selectors.append("#show-pair")
                for selector in selectors:
                    box = page.locator(selector).bounding_box()
                    assert page.evaluate("window.scrollY") == 0
                    assert box["y"] + box["height"] <= height, (width, height, view["key"], selector, box)
                if view["kind"] == "ask":  # the answers by keyboard too: the first stop is Yes, then No
                    page.keyboard.press("Tab")
                    assert page.evaluate("document.activeElement.id") == "yes"
                    page.keyboard.press("Tab")
                    assert page.evaluate("document.activeElement.id") == "no"
                seen.append((width, view["kind"]))
                if view["kind"] == "demonstration" and view["demo"] > 1 and view.get("practice"):
                    # how the last practice demonstration went is shown, after a reload too, and moves none of the
                    # buttons
                    assert "Practice demonstration 1:" in page.inner_text("#practice-note")
                    page.reload()  # a reload keeps it (the page's memory alone lost it)
                    page.wait_for_function(f"() => document.body.dataset.step === {view['key']!r}")
                    page.locator("#record").wait_for()
                    assert "Practice demonstration 1:" in page.inner_text("#practice-note")
                    note = page.locator("#practice-note").bounding_box()
                    assert note["y"] + note["height"] <= height, (width, height, view["key"], note)
                    if page.locator("#robot-says").count():  # nor does it push the robot's words out of the window
                        said = page.locator("#robot-says").bounding_box()
                        assert said["y"] + said["height"] <= height, (width, height, view["key"], said)
                    if SHOTS:
                        Path(SHOTS).mkdir(parents=True, exist_ok=True)
                        page.screenshot(path=str(Path(SHOTS) / f"practice-note-{width}.png"))
                if view["kind"] == "emphasis":  # after the practice (its note shown) as after a task
                    boxes = page.locator("input[name=emphasised]")
                    where = [boxes.nth(k).bounding_box() for k in range(boxes.count())] + [
                        page.locator("#next").bounding_box()]
                    assert emphasis.setdefault(width, where) == where, (width, view["key"], where, emphasis[width])
                    emphases.append((width, page.locator("#practice-note").count()))
                if view["kind"] == "demonstration":
                    where = {b: page.locator(b).bounding_box() for b in ("#record", "#submit")}
                    assert record.setdefault(width, where) == where, (width, view["key"], where, record[width])
                if view["kind"] == "demonstration" and view.get("practice"):
                    page.wait_for_function("() => !document.querySelector('#submit').disabled")
                    now.update(number=number, view=view)
                    page.route(f"{url}/api/session", submitted)
                    page.click("#submit")
                    page.wait_for_function(f"() => document.body.dataset.step !== {view['key']!r}")
                    page.unroute(f"{url}/api/session")
                    continue  # not reloaded: the next screen as the page's Submit left it, with its practice note
                if view["kind"] == "demonstration":
                    t, q = reaching(env, view["target"])
                    reply = httpx.post(f"{url}/api/admin/participants/{number}/demonstration",
                                       headers={"X-Admin-Token": "admin-secret"},
                                       json={"step": view["key"], "t": t, "q": q})
                else:
                    reply = httpx.post(f"{url}/api/session", headers=h,
                                       json={"step": view["key"], "answer": answers.get(view["kind"], {})})
                assert reply.status_code == 200, reply.json()
                page.reload()
        browser.close()
    store.close()
    kinds = {"consent", "demographics", "introduction", "ask", "request", "target", "demonstration", "emphasis",
             "tlx", "preference"}
    assert {k for w, k in seen if w == 1280} == kinds == {k for w, k in seen if w == 1366}
    # each screen size met an emphasis screen with the practice's note and one without
    assert {(w, n) for w, _ in SIZES for n in (0, 1)} <= set(emphases), emphases
