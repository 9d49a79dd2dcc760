"""Headers and secrets: nothing that carries a token is stored by a cache, every page has a Content-Security-Policy
(the study's pages frame-less and without inline code, the 3D view's only its own code by hash, framed by the
study's page alone), the private link's token leaves the address bar, and ``serve`` takes no short admin token and
prints the experimenter's full link when it made the token. In Chromium: the policies hold with everything working
(the experimenter adds a participant and sees the progress, the participant resumes after a reload and the 3D view
draws; test_browser.py drags under the policies) and no page of another origin can frame the study."""

import base64
import hashlib
import html
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")
httpx = pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402
from test_recruitment import study_text  # noqa: E402

from asqrl.study.protocol import TLX_SCALES, parse_protocol  # noqa: E402
from asqrl.study.server import create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402

import tomllib  # noqa: E402

CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHOTS = os.environ.get("ASQ_SCREENSHOTS")  # a folder: save the participant's page with its 3D view there
WEB = Path(__file__).parents[2] / "src" / "asqrl" / "study" / "web"
ADMIN = {"X-Admin-Token": "admin-secret"}
PID = "5f0c3a9e1b2d4c6e8f0a1b2c"


@pytest.fixture(scope="module")
def view():
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView

    view = ArmView(get_environment("franka", pairs=60).arm)
    yield view
    view.close()


@pytest.fixture
def site(tmp_path, view):
    """The study with joining open and the 3D view, through FastAPI's TestClient."""
    text = study_text(short=True)
    store = Store(tmp_path / "study.sqlite")
    yield TestClient(create_app(parse_protocol(tomllib.loads(text)), store, view.arm, "admin-secret", text,
                                arm_view=view))
    store.close()


def policy(reply) -> dict[str, list[str]]:
    """A response's Content-Security-Policy, by directive."""
    parts = (p.split() for p in reply.headers["content-security-policy"].split(";") if p.strip())
    return {name: sources for name, *sources in parts}


def assert_guarded(reply) -> None:
    """The headers every response has: never stored, not sniffed, no referrer, a policy."""
    assert reply.headers["cache-control"] == "no-store", reply.request.url
    assert reply.headers["x-content-type-options"] == "nosniff" and reply.headers["referrer-policy"] == "no-referrer"
    assert "frame-ancestors" in policy(reply)
    for name in ("cache-control", "x-content-type-options", "referrer-policy", "content-security-policy"):
        assert len(reply.headers.get_list(name)) == 1, (name, reply.request.url)


def test_every_reply_that_carries_a_token_and_every_api_reply_is_never_stored(site):
    joined = site.post(f"/api/join?PROLIFIC_PID={PID}&STUDY_ID=s&SESSION_ID=s")
    added = site.post("/api/admin/participants", headers=ADMIN)
    listed = site.get("/api/admin/participants", headers=ADMIN)
    token = added.json()["token"]
    relinked = site.post(f"/api/admin/participants/{added.json()['participant']}/link", headers=ADMIN)
    opened = site.post("/api/arm", headers={"X-Token": relinked.json()["token"], "X-Tab": "t1"})  # a view key
    carrying = [joined, added, listed, relinked, opened]
    assert [r.status_code for r in carrying] == [200] * 5 and "token" in joined.json() and "view" in opened.json()
    assert token in listed.text and relinked.json()["token"] in relinked.text
    for reply in carrying:
        assert_guarded(reply)
    # every route under /api/, asked as a stranger would (mostly a 401, 404 or 422), and the refusals before any
    # route: a body over its limit, an unknown path
    paths = site.get("/openapi.json").json()["paths"]
    assert len(paths) > 15 and all(p.startswith("/api/") for p in paths)
    for path, methods in paths.items():
        for method in methods:
            assert_guarded(site.request(method, re.sub(r"\{[^}]+\}", "1", path)))
    assert_guarded(site.post("/api/session", content=b"x" * 70_000, headers={"Content-Type": "application/json"}))
    assert_guarded(site.get("/api/no-such-thing"))


def test_the_studys_pages_are_never_framed_and_run_only_the_servers_own_files(site):
    for path in ("/", "/join", "/admin", "/static/app.js", "/static/style.css", "/api/ready"):
        reply = site.get(path)
        assert reply.status_code == 200
        assert_guarded(reply)
        rules = policy(reply)
        assert rules["frame-ancestors"] == ["'none'"] and rules["default-src"] == ["'none'"]
        assert rules["script-src"] == ["'self'"] and rules["style-src"] == ["'self'"], path
        assert rules["frame-src"] == ["'self'"] and rules["base-uri"] == ["'none'"]  # the 3D view only
    # what that policy refuses, the pages must not hold: no inline script or style, no style="" or on…="" attribute
    # in the HTML, none set as an attribute by the scripts (element.style.x = … is allowed)
    for page in WEB.glob("*.html"):
        text = page.read_text()
        assert not re.search(r"<script(?![^>]*\bsrc=)|<style|\sstyle=|\son\w+=", text), page.name
    for script in WEB.glob("*.js"):
        text = script.read_text()
        assert not re.search(r"""\bstyle:|["']style["']\s*[,:]|style=""", text), script.name


A88 = "!#$%()*+,-./0123456789:;=?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_abcdefghijklmnopqrstuvwxyz{|}~"


def viser_bundle(page: str) -> tuple[str, str]:
    """The stylesheet and the module that viser's loader script unpacks and inserts into its client page: base-88
    (5 characters to 4 bytes), then zstd, as the loader does it."""
    import zstandard

    found = re.search(r'data-p="([^"]*)" data-ss="(\d+)" data-cs="(\d+)"', page)
    assert found, "viser's client page has no packed bundle: not viser 1.1.1's page"
    packed, style_bytes, code_bytes = html.unescape(found.group(1)), int(found.group(2)), int(found.group(3))
    digits = np.array([A88.index(c) for c in packed], dtype=np.int64)
    whole, rest = divmod(len(digits), 5)
    values = digits[:whole * 5].reshape(-1, 5) @ (88 ** np.arange(4, -1, -1))
    data = values.astype(">u4").tobytes()
    if rest:
        tail = int(sum(int(d) * 88 ** i for i, d in enumerate(digits[whole * 5:][::-1])))
        data += tail.to_bytes(rest - 1, "big")
    raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=style_bytes + code_bytes)
    return raw[:style_bytes].decode(), raw[style_bytes:].decode()


def source_hash(code: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(code.encode()).digest()).decode() + "'"


def test_the_3d_views_policy_allows_exactly_its_own_inline_code_and_only_the_studys_page_frames_it(site):
    token = site.post("/api/admin/participants", headers=ADMIN).json()["token"]
    handed = site.post("/api/arm", headers={"X-Token": token, "X-Tab": "t1"}).json()["view"]
    reply = site.get(handed)
    assert reply.status_code == 200 and "<title>Viser</title>" in reply.text
    assert_guarded(reply)
    rules = policy(reply)
    assert rules["frame-ancestors"] == ["'self'"] and rules["default-src"] == ["'none'"]
    assert rules["worker-src"] == ["blob:"] and "'unsafe-inline'" not in rules["script-src"]
    # the page as served: its inline scripts (viser's loader, our camera script) and the module the loader
    # inserts, each allowed by its hash, and no other hash in the policy
    inline = re.findall(r"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", reply.text, re.S)
    assert len(inline) == 2 and "asq-camera" in reply.text
    style, module = viser_bundle(reply.text)
    assert "document.currentScript" in inline[1] and len(module) > 1_000_000 and len(style) > 100_000
    hashes = {s for s in rules["script-src"] if s.startswith("'sha256-")}
    assert hashes == {source_hash(code) for code in (*inline, module)}
    assert site.get("/arm/not-a-key/").status_code == 404


def serve_until_started(tmp_path, monkeypatch, capsys, *flags, environ=None):
    """``asq study serve FLAGS`` (``environ``: $ASQ_STUDY_ADMIN_TOKEN) up to where uvicorn would start: its exit
    code, what it printed and whether it would have served."""
    from asqrl.cli import main
    from asqrl.study import server
    from asqrl.study.protocol import default_protocol

    study = tmp_path / "study.toml"
    study.write_text(default_protocol().replace('arm = "simulated"', 'arm = "real"'))  # no 3D view to start
    served = []
    monkeypatch.setattr(server, "serve", lambda app, *args, **options: served.append(args))
    if environ is None:
        monkeypatch.delenv("ASQ_STUDY_ADMIN_TOKEN", raising=False)
    else:
        monkeypatch.setenv("ASQ_STUDY_ADMIN_TOKEN", environ)
    code = main(["study", "serve", "--study", str(study), "--db", str(tmp_path / "s.sqlite"), "--pairs", "60",
                 *flags])
    return code, capsys.readouterr(), bool(served)


@pytest.mark.parametrize("flags, environ", [(["--admin-token", "x"], None), (["--admin-token", "fifteen-chars-x"], None),
                                            ([], "short-token")])
def test_serve_refuses_an_admin_token_under_16_characters_in_one_line(tmp_path, monkeypatch, capsys, flags,
                                                                         environ):
    code, said, served = serve_until_started(tmp_path, monkeypatch, capsys, *flags, environ=environ)
    given = flags[-1] if flags else environ
    assert code == 2 and said.err.startswith("asq: error: the admin token") and said.err.count("\n") == 1
    assert f"has {len(given)} characters, fewer than 16" in said.err and given not in said.err + said.out
    assert not served and not (tmp_path / "s.sqlite").exists()


@pytest.mark.parametrize("token", ["a" * 32, "*" * 32, "abababababababababab"])
def test_serve_refuses_a_long_admin_token_of_few_different_characters(tmp_path, monkeypatch, capsys, token):
    code, said, served = serve_until_started(tmp_path, monkeypatch, capsys, "--admin-token", token)
    assert code == 2 and said.err.startswith("asq: error: the admin token") and said.err.count("\n") == 1
    assert "different characters, fewer than 8" in said.err and token not in said.err + said.out
    assert not served and not (tmp_path / "s.sqlite").exists()


@pytest.mark.parametrize("token", ["abcdefgh        ", "lab token with spaces", "tab\tseparated-token-x", "ünïcödé-tökén-1234"])
def test_serve_refuses_an_admin_token_a_browser_cannot_send_as_it_is(tmp_path, monkeypatch, capsys, token):
    """HTTP strips a header's leading and trailing blanks (and sends ASCII): such a token was accepted, and then
    every admin request was a 401."""
    code, said, served = serve_until_started(tmp_path, monkeypatch, capsys, "--admin-token", token)
    assert code == 2 and said.err.startswith("asq: error: the admin token") and said.err.count("\n") == 1
    assert "outside printable ASCII" in said.err and token not in said.err + said.out
    assert not served and not (tmp_path / "s.sqlite").exists()


def test_serve_prints_the_experimenters_link_with_the_token_it_made(tmp_path, monkeypatch, capsys):
    code, said, served = serve_until_started(tmp_path, monkeypatch, capsys)
    assert code == 0 and served
    token = re.search(r"admin token \(give it to the experimenter's page\): (\S+)", said.out).group(1)
    assert len(token) >= 16 and f"the experimenter's page: http://127.0.0.1:8000/admin#token={token}\n" in said.out
    code, said, served = serve_until_started(tmp_path, monkeypatch, capsys, "--root-path", "/asq")
    token = re.search(r"experimenter's page\): (\S+)", said.out).group(1)
    assert code == 0 and f"the experimenter's page: /asq/admin#token={token} on the proxy" in said.out
    for flags, environ in ((["--admin-token", "a-lab-token-of-20-ch"], None), ([], "a-lab-token-of-20-ch")):
        code, said, served = serve_until_started(tmp_path, monkeypatch, capsys, *flags, environ=environ)
        assert code == 0 and served and "a-lab-token-of-20-ch" not in said.out + said.err  # given: never printed
        assert "the experimenter's page: http://127.0.0.1:8000/admin\n" in said.out and "#token=" not in said.out


# -- in Chromium ------------------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")
def test_in_chromium_the_policies_hold_the_token_leaves_the_address_bar_and_nobody_frames_the_study(tmp_path):
    """The experimenter's page and the participant's with its 3D view, under their policies; a reload resumes. The
    drags under the policy are test_browser.py's, which watch for violations too."""
    from browser_helpers import tab, watch_policy
    from playwright.sync_api import sync_playwright
    from study_helpers import live_study

    answers = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 3},
               "target": {"target": "C"}, "tlx": {s: 50 for s in TLX_SCALES}}
    with live_study(tmp_path) as (url, view, store, env), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
        context = browser.new_context(viewport={"width": 1280, "height": 800})
        context.set_default_timeout(120_000)  # software WebGL on a busy machine: the 3D view can take a while
        violations, errors = watch_policy(context), []
        context.on("weberror", lambda e: errors.append(str(e.error)))
        admin = context.new_page()
        admin.goto(f"{url}/admin#token=admin-secret")
        admin.click("#add")
        link = admin.inner_text("#new-participant-link")
        admin.wait_for_selector("tr[data-participant='1']")
        assert admin.url == f"{url}/admin"  # the token read, kept and out of the address bar
        admin.reload()
        admin.wait_for_selector("tr[data-participant='1']")  # still signed in: the token kept in this tab
        assert admin.locator("#login").is_hidden()
        token = link.split("#token=")[1]
        with httpx.Client(base_url=url, headers={"X-Token": token}, timeout=30) as http:
            while (screen := http.get("/api/session").json())["kind"] != "demonstration":
                reply = http.post("/api/session", json={"step": screen["key"],
                                                        "answer": answers.get(screen["kind"], {})})
                assert reply.status_code == 200, reply.text
        bar = "document.querySelector(\"tr[data-participant='1'] .progress > div\").style.width"
        admin.wait_for_function(f"() => {bar} !== '0%'")  # the experimenter's page shows the progress, set as a style
        assert 0 < float(admin.evaluate(bar).removesuffix("%")) < 100
        page = context.new_page()
        page.goto(link)
        page.wait_for_selector("#record")
        assert page.url == f"{url}/" and token not in page.evaluate("String(history.state) + location.href")
        page.reload()  # resumes: the token is kept in the tab
        page.wait_for_selector("#record")
        tab(view, store.participants()[0]["participant"])  # the 3D view's scene is built, in the page's frame
        assert page.frame_locator("#view").locator("canvas").first.is_visible()
        if SHOTS:
            Path(SHOTS).mkdir(parents=True, exist_ok=True)
            page.wait_for_timeout(15_000)  # software WebGL draws the labels' text late
            page.screenshot(path=str(Path(SHOTS) / "csp-demonstration.png"))
        assert not violations, violations
        # nobody else frames the study: a page of another origin with the participant's page and the 3D view
        framed = page.get_attribute("#view", "src")  # the 3D view's URL, as the participant's page frames it
        stranger = context.new_page()
        stranger.set_content(f'<iframe src="{url}/"></iframe><iframe src="{url}{framed}"></iframe>')
        deadline = time.monotonic() + 30
        while len(violations) < 2 and time.monotonic() < deadline:
            stranger.wait_for_timeout(200)
        browser.close()
    assert len(violations) == 2 and all("has been blocked" in s for s in violations), violations
    assert any(f"Framing '{url}/' " in s and "\"frame-ancestors 'none'\"" in s for s in violations), violations
    assert any("\"frame-ancestors 'self'\"" in s for s in violations), violations  # the 3D view
    assert not errors, errors
