"""The study behind a reverse proxy with HTTPS at a path prefix (``https://HOST/asq/``).

First without a proxy: ``root_path`` puts the prefix on the URLs the server hands out
(the pages use relative URLs only), forwarded headers count only from the trusted
proxy's address, and ``serve`` warns in one line when it listens beyond this machine
without a proxy's settings. Then with the real thing: the shipped
``docs/deploy/nginx.conf`` (only its ports, certificate and upstream replaced), run
in the foreground by Debian's nginx with its own configuration and a self-signed
certificate made here by ``openssl``, in front of the server; Chromium takes a
participant through one condition at ``https://127.0.0.1:PORT/asq/``.
"""

import json
import os
import pwd
import re
import shutil
import socket
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")
httpx = pytest.importorskip("httpx")

NGINX = Path("/usr/sbin/nginx")
OPENSSL = shutil.which("openssl")
CHROMIUM = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
SHIPPED = Path(__file__).parents[2] / "docs" / "deploy" / "nginx.conf"
ADMIN = {"X-Admin-Token": "admin-secret"}


def needs_nginx(test):
    """Skip ``test`` where Debian's nginx or the openssl command is missing."""
    test = pytest.mark.skipif(not NGINX.exists(), reason=f"no nginx at {NGINX} (Debian: apt-get install nginx-light)")(test)
    return pytest.mark.skipif(OPENSSL is None, reason="no openssl command to make the test's certificate")(test)


@pytest.fixture(scope="module")
def env():
    from asqrl.envs import get_environment

    return get_environment("franka", pairs=60)


@pytest.fixture(scope="module")
def view(env):
    from asqrl.study.arm import ArmView

    view = ArmView(env.arm)
    yield view
    view.close()


@contextmanager
def study_server(folder, env, view, **options):
    """The study (the paper's protocol) served by uvicorn in this process, with ``options`` for :func:`running`."""
    from asqrl.study.protocol import default_protocol, parse_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    import tomllib

    Path(folder).mkdir(parents=True, exist_ok=True)
    store = Store(Path(folder) / "study.sqlite")
    protocol = parse_protocol(tomllib.loads(default_protocol()))
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env, view)
    app.state.study.prepare()
    try:
        with running(app, **options) as url:
            yield url
    finally:
        store.close()


def arm_url(base, headers=None):
    """A new participant's 3D view URL as ``POST /api/arm`` hands it out, asked at ``base`` (``headers`` added)."""
    token = httpx.post(f"{base}/api/admin/participants", headers=ADMIN, verify=False).json()["token"]
    reply = httpx.post(f"{base}/api/arm", headers={"X-Token": token, **(headers or {})}, verify=False)
    assert reply.status_code == 200, reply.text
    return reply.json()["view"]


def test_root_path_puts_the_prefix_on_the_urls_the_server_hands_out(tmp_path, env, view):
    # the proxy strips /asq: the server gets /api/arm and answers with URLs the browser reaches through the proxy
    with study_server(tmp_path, env, view, root_path="/asq/") as url:
        handed = arm_url(url)
        assert re.fullmatch(r"/asq/arm/[A-Za-z0-9_-]+/", handed)
        page = httpx.get(url + handed.removeprefix("/asq"))  # what the proxy forwards: viser's client
        assert page.status_code == 200 and "<title>Viser</title>" in page.text
        assert httpx.get(f"{url}/asq/api/session").status_code == 404  # the prefix is the proxy's to strip
    with study_server(tmp_path / "plain", env, view) as url:  # without it: as before
        assert re.fullmatch(r"/arm/[A-Za-z0-9_-]+/", arm_url(url))


def test_the_pages_use_relative_urls_only(tmp_path, env, view):
    """Under /asq/ an absolute /static/… or /api/… would miss the prefix."""
    with study_server(tmp_path, env, view) as url:
        for page in ("/", "/admin", "/join"):
            html = httpx.get(url + page).text
            assert 'src="static/common.js"' in html and 'href="static/style.css"' in html
            assert not re.findall(r'(?:src|href)="/', html), page
            assert 'rel="icon"' in html  # or the browser asks for /favicon.ico, outside the prefix
        for name in ("app.js", "admin.js", "common.js", "join.js"):
            script = httpx.get(f"{url}/static/{name}").text
            assert not re.findall(r"""["'`]/(?:api|static|arm|admin)\b""", script), name
            assert "location.origin" not in script
        assert "api/session" in httpx.get(f"{url}/static/app.js").text


def probe():
    """An app that says what it was told: the request's scheme, client and root path."""
    from fastapi import FastAPI, Request, WebSocket

    app = FastAPI()

    @app.get("/probe")
    def echo(request: Request) -> dict:
        return {"scheme": request.url.scheme, "client": request.client.host, "root_path": request.scope["root_path"]}

    @app.websocket("/socket")
    async def socket(websocket: WebSocket) -> None:
        await websocket.accept()
        await websocket.send_json({"scheme": websocket.url.scheme, "root_path": websocket.scope["root_path"]})
        await websocket.close()

    return app


def socket_says(url, headers):
    from websockets.sync.client import connect

    with connect(url.replace("http://", "ws://") + "/socket", additional_headers=headers, open_timeout=10) as ws:
        return json.loads(ws.recv(timeout=10))


SPOOFED = {"X-Forwarded-Proto": "https", "X-Forwarded-For": "203.0.113.9", "X-Forwarded-Prefix": "/elsewhere"}


def test_forwarded_headers_count_only_from_the_trusted_proxy(tmp_path, env, view):
    from asqrl.study.server import running

    as_is = {"scheme": "http", "client": "127.0.0.1", "root_path": ""}
    for trusted in ("", "10.1.2.3", "192.168.0.0/16,::1"):  # nobody by default (uvicorn's own default trusts 127.0.0.1)
        with running(probe(), forwarded_allow_ips=trusted) as url:
            assert httpx.get(f"{url}/probe", headers=SPOOFED).json() == as_is, trusted
            assert socket_says(url, SPOOFED) == {"scheme": "ws", "root_path": ""}
    with running(probe(), forwarded_allow_ips="127.0.0.0/8") as url:  # from the proxy: applied
        assert httpx.get(f"{url}/probe", headers=SPOOFED).json() == {"scheme": "https", "client": "203.0.113.9",
                                                                      "root_path": "/elsewhere"}
        assert socket_says(url, SPOOFED) == {"scheme": "wss", "root_path": "/elsewhere"}
        reply = httpx.get(f"{url}/probe", headers={"X-Forwarded-Prefix": "/../admin"})
        assert reply.status_code == 400 and "X-Forwarded-Prefix" in reply.json()["detail"]
        from websockets.exceptions import InvalidStatus

        with pytest.raises(InvalidStatus) as refused:  # a websocket under a bad prefix is refused too
            socket_says(url, {"X-Forwarded-Prefix": "/../admin"})
        assert refused.value.response.status_code == 403
    # on the study's own URLs: a participant cannot move their 3D view elsewhere, the proxy can prefix it
    with study_server(tmp_path / "a", env, view, forwarded_allow_ips="10.1.2.3") as url:
        assert arm_url(url, SPOOFED).startswith("/arm/")
    with study_server(tmp_path / "b", env, view, root_path="/asq", forwarded_allow_ips="127.0.0.1") as url:
        assert arm_url(url, {"X-Forwarded-Prefix": "/lab/asq"}).startswith("/lab/asq/arm/")
        assert arm_url(url).startswith("/asq/arm/")


def serve_until_started(tmp_path, monkeypatch, capsys, *flags):
    """``asq study serve FLAGS`` up to the point where uvicorn would start; its stderr and what it would serve."""
    from asqrl.cli import main
    from asqrl.study import server
    from asqrl.study.protocol import default_protocol

    study = tmp_path / "study.toml"
    study.write_text(default_protocol().replace('arm = "simulated"', 'arm = "real"'))  # no 3D view to start
    served = []
    monkeypatch.setattr(server, "serve", lambda app, *args, **options: served.append(args))
    code = main(["study", "serve", "--study", str(study), "--db", str(tmp_path / "s.sqlite"), "--pairs", "60",
                 "--admin-token", "admin-secret-for-serve", *flags])
    out = capsys.readouterr()
    return code, out.err, served


def test_serving_beyond_this_machine_without_a_proxy_warns_in_one_line(tmp_path, monkeypatch, capsys):
    code, err, served = serve_until_started(tmp_path, monkeypatch, capsys, "--host", "0.0.0.0")
    assert code == 0 and served == [("0.0.0.0", 8000, "", "")]
    said = [line for line in err.splitlines() if line.strip() and "rollouts" not in line]  # no progress bar
    assert len(said) == 1 and said[0].startswith("asq: warning: ") and "unencrypted" in said[0]
    for flags in (["--host", "0.0.0.0", "--forwarded-allow-ips", "10.0.0.5"], ["--host", "0.0.0.0", "--root-path",
                                                                                 "/asq"], ["--host", "127.0.0.1"],
                  ["--host", "::1"], []):
        code, err, served = serve_until_started(tmp_path, monkeypatch, capsys, *flags)
        assert code == 0 and "asq: warning" not in err, flags
    assert served == [("127.0.0.1", 8000, "", "")]


@pytest.mark.parametrize("flags, message", [(["--root-path", "asq"], "a path prefix is like /asq"),
                                            (["--root-path", "/a/../b"], "a path prefix is like /asq"),
                                            (["--forwarded-allow-ips", "proxy.lab"], "not 'proxy.lab'"),
                                            (["--forwarded-allow-ips", "*"], "not '*'")])
def test_a_bad_prefix_or_proxy_address_is_refused_in_one_line(tmp_path, monkeypatch, capsys, flags, message):
    code, err, served = serve_until_started(tmp_path, monkeypatch, capsys, *flags)
    assert code == 2 and err.startswith("asq: error: ") and message in err and err.count("\n") == 1
    assert not served and not (tmp_path / "s.sqlite").exists()


# --- behind nginx -------------------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def shipped_site(https_port: int, http_port: int, upstream_port: int, folder: Path,
                 replace: tuple[tuple[str, str], ...] = ()) -> str:
    """docs/deploy/nginx.conf with only what a test must change: its ports, certificate and upstream (and
    ``replace``: more (old, new) pairs, each found once)."""
    text = SHIPPED.read_text()
    for old, new in [("listen 443 ssl;", f"listen 127.0.0.1:{https_port} ssl;"), ("listen [::]:443 ssl;", ""),
                     ("listen 80;", f"listen 127.0.0.1:{http_port};"), ("listen [::]:80;", ""),
                     ("/etc/letsencrypt/live/lab.example.org/fullchain.pem", str(folder / "cert.pem")),
                     ("/etc/letsencrypt/live/lab.example.org/privkey.pem", str(folder / "key.pem")),
                     ("server 127.0.0.1:8000;", f"server 127.0.0.1:{upstream_port};"), *replace]:
        assert text.count(old) == 1, f"docs/deploy/nginx.conf should have {old!r} once (this test replaces it)"
        text = text.replace(old, new)
    logged = "access_log /var/log/nginx/access.log asq_no_keys;"  # both servers' log, in the key-less format
    assert text.count(logged) == 2, f"docs/deploy/nginx.conf should have {logged!r} twice (this test moves it)"
    text = text.replace("error_log /var/log/nginx/error.log", f"error_log {folder / 'error.log'}")
    return text.replace(logged, f"access_log {folder / 'access.log'} asq_no_keys;")


@contextmanager
def nginx(folder: Path, upstream: str, replace: tuple[tuple[str, str], ...] = ()):
    """Debian's nginx in the foreground, its own configuration (the shipped site inside, ``replace`` as for
    :func:`shipped_site`), pid, logs and temporary files in ``folder``, in front of ``upstream``; yields (https
    URL, http URL, the access log)."""
    folder.mkdir(parents=True, exist_ok=True)
    subprocess.run([OPENSSL, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                    "-keyout", str(folder / "key.pem"), "-out", str(folder / "cert.pem"), "-days", "1",
                    "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    upstream_port = int(upstream.rsplit(":", 1)[1])
    # as root nginx's workers would run as nobody, who cannot write the temporary folders here: run them as us
    user = f"user {pwd.getpwuid(os.geteuid()).pw_name};" if os.geteuid() == 0 else ""
    for attempt in range(3):  # a free port can be taken between asking and binding: try others
        https_port, http_port = free_port(), free_port()
        (folder / "asq-site.conf").write_text(shipped_site(https_port, http_port, upstream_port, folder, replace))
        temp = "\n".join(f"    {kind}_temp_path {folder / ('temp-' + kind)};"
                         for kind in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
        (folder / "nginx.conf").write_text(f"""{user}
worker_processes 1;
pid {folder / 'nginx.pid'};
error_log {folder / 'error.log'};
events {{ worker_connections 256; }}
http {{
    access_log {folder / 'access.log'};
{temp}
    include {folder / 'asq-site.conf'};
}}
""")
        proc = subprocess.Popen([str(NGINX), "-e", str(folder / "error.log"), "-p", str(folder), "-c",
                                 str(folder / "nginx.conf"), "-g", "daemon off;"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.time() + 15
        while proc.poll() is None and time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", https_port)) == 0:
                    break
            time.sleep(0.05)
        if proc.poll() is None:
            break
        log = proc.stdout.read() + ((folder / "error.log").read_text() if (folder / "error.log").exists() else "")
        if "Address already in use" not in log or attempt == 2:
            raise AssertionError(f"nginx did not start: {log}")
    try:
        yield f"https://127.0.0.1:{https_port}", f"http://127.0.0.1:{http_port}", folder / "access.log"
    finally:
        proc.terminate()  # SIGTERM: nginx's fast shutdown, its workers with it
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def requested(access_log: Path) -> list[tuple[str, str, int]]:
    """(method, path, status) of every request nginx answered."""
    return [(m, p, int(s)) for m, p, s in re.findall(r'"(\w+) (\S+) HTTP/[\d.]+" (\d{3})', access_log.read_text())]


@needs_nginx
def test_the_shipped_nginx_config_forwards_the_prefix_redirects_and_takes_a_bag_upload(tmp_path, env, view):
    # only the forwarded headers here (no --root-path): nginx's X-Forwarded-Prefix is trusted from 127.0.0.1
    with study_server(tmp_path, env, view, forwarded_allow_ips="127.0.0.1") as upstream, \
            nginx(tmp_path / "nginx", upstream) as (https, http, access_log):
        page = httpx.get(f"{https}/asq/", verify=False)
        assert page.status_code == 200 and 'src="static/app.js"' in page.text
        assert page.headers["strict-transport-security"].startswith("max-age=")
        moved = httpx.get(f"{https}/asq", verify=False)
        assert moved.status_code == 301 and moved.headers["location"] == f"{https}/asq/"
        plain = httpx.get(f"{http}/asq/", verify=False)  # port 80's server: to HTTPS, never the study in clear
        assert plain.status_code == 301 and plain.headers["location"] == "https://127.0.0.1/asq/"
        handed = arm_url(f"{https}/asq")
        assert re.fullmatch(r"/asq/arm/[A-Za-z0-9_-]+/", handed)
        assert "<title>Viser</title>" in httpx.get(https + handed, verify=False).text
        # a bag over nginx's default 1 MB body limit reaches the server, which reads it all before it answers
        # (here: participant 1 is not at a demonstration); nginx would have refused it with its own 413
        reply = httpx.post(f"{https}/asq/api/admin/participants/1/recording?kind=mcap", content=b"\0" * 3_000_000,
                           headers={**ADMIN, "Content-Type": "application/octet-stream"}, verify=False, timeout=60)
        assert reply.status_code == 409 and "not at a demonstration" in reply.json()["detail"], reply.text
        assert httpx.get(f"{https}/api/session", verify=False).status_code == 404  # outside /asq/: not the study's
    assert ("POST", "/asq/api/admin/participants/1/recording?kind=mcap", 409) in requested(access_log)


@needs_nginx
def test_the_shipped_nginx_site_closes_slow_heads_and_bounds_bodies_and_rates(tmp_path, env, view):
    """The site's own limits, each found once and tightened for the test: a connection that sends no request
    head is closed after client_header_timeout (1 s here; 10 s shipped); a participant's body over 64 KB is
    nginx's 413 (the experimenter's location takes a bag, above); over the request rate, a 429."""
    tight = (("client_header_timeout 10s;", "client_header_timeout 1s;"), ("rate=30r/s;", "rate=1r/m;"),
             ("burst=300 nodelay;", "burst=3 nodelay;"))
    with study_server(tmp_path, env, view, forwarded_allow_ips="127.0.0.1") as upstream, \
            nginx(tmp_path / "nginx", upstream, tight) as (https, http, access_log):
        host, port = https.removeprefix("https://").split(":")
        with socket.create_connection((host, int(port)), timeout=10) as idle:
            started = time.monotonic()
            assert idle.recv(100) == b""  # closed by nginx, nothing sent
            assert 0.5 < time.monotonic() - started < 5
        big = httpx.post(f"{https}/asq/api/session", content=b"{" + b" " * 100_000 + b"}", verify=False,
                         headers={"X-Token": "t", "Content-Type": "application/json"})
        assert big.status_code == 413 and "nginx" in big.text  # nginx's own answer: the server never saw it
        statuses = [httpx.get(f"{https}/asq/api/ready", verify=False).status_code for _ in range(6)]
        assert statuses[0] == 200 and statuses[-1] == 429, statuses


@needs_nginx
def test_the_shipped_nginx_config_keeps_view_keys_out_of_its_access_log(tmp_path, env, view):
    import ssl

    from websockets.sync.client import connect

    with study_server(tmp_path, env, view, root_path="/asq", forwarded_allow_ips="127.0.0.1") as upstream, \
            nginx(tmp_path / "nginx", upstream) as (https, http, access_log):
        handed = arm_url(f"{https}/asq")
        key = re.fullmatch(r"/asq/arm/([A-Za-z0-9_-]+)/", handed).group(1)
        assert httpx.get(f"{https}{handed}?from=a-test", verify=False).status_code == 200
        assert httpx.get(f"{http}{handed}", verify=False).status_code == 301  # port 80's redirect logs it too
        unverified = ssl.create_default_context()
        unverified.check_hostname, unverified.verify_mode = False, ssl.CERT_NONE
        with connect(f"wss://{https.removeprefix('https://')}{handed.rstrip('/')}", ssl=unverified,
                     subprotocols=["viser-v1.1.1"], open_timeout=30) as socket:
            socket.recv(timeout=30)  # the scene's first frame: the relay and viser behind nginx answered
        assert httpx.get(f"{https}/asq/arm/{key}x/", verify=False).status_code == 404  # a guessed key: not logged
        for odd in (f"/asq/ARM/{key}/", f"/ASQ/arm/{key}/", f"/asq/arm;{key}/"):  # no page asks these: 404s
            assert httpx.get(f"{https}{odd}", verify=False).status_code == 404, odd
    text = access_log.read_text()
    assert key not in text and "?from=a-test" not in text
    assert key not in (access_log.parent / "error.log").read_text()  # nor a file not found that names it
    log = requested(access_log)
    assert ("GET", "/asq/arm/<key>/", 200) in log and ("GET", "/asq/arm/<key>/", 301) in log
    assert ("GET", "/asq/arm/<key>", 101) in log and ("GET", "/asq/arm/<key>/", 404) in log
    assert ("POST", "/asq/api/arm", 200) in log  # the rest is logged as it was asked for


def declared_body(https: str, path: str, length: int) -> int:
    """The status nginx answers a POST to ``path`` that declares a body of ``length`` bytes and sends none of it
    (over the limit, nginx answers 413 from the head alone)."""
    import ssl

    host, port = https.removeprefix("https://").split(":")
    unverified = ssl.create_default_context()
    unverified.check_hostname, unverified.verify_mode = False, ssl.CERT_NONE
    with socket.create_connection((host, int(port)), timeout=10) as raw, \
            unverified.wrap_socket(raw, server_hostname=host) as tls:
        tls.sendall(f"POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Length: {length}\r\n"
                    "Content-Type: application/json\r\n\r\n".encode())
        return int(tls.recv(100).split()[1])


#: the 3D view's path mistyped, a key in it: no page asks for one, but a person or a crawler can
MISTYPED_VIEW_PATHS = ("/asq/ARM/{key}/", "/asq/Arm/{key}", "/ASQ/arm/{key}/", "/ASQ/ARM/{key}/", "/asq/arm;{key}/",
                       "/asq/ARM;{key}/", "/asq/arm%3B{key}/", "/asq/%41RM/{key}/")


@needs_nginx
def test_the_shipped_nginx_config_keeps_view_keys_out_of_its_error_log(tmp_path):
    """nginx's error log writes a failed request's line whole and takes no format: with the study server down, a
    3D view's request (its key in the path) leaves no trace of the key there, mistyped (another case, a ';') or
    not, nor does a body over the limit sent to one, while the API's failures are still logged."""
    with socket.socket() as unused:  # a port nothing listens on: every request to the study fails upstream
        unused.bind(("127.0.0.1", 0))
        down = f"http://127.0.0.1:{unused.getsockname()[1]}"
    key = "k3yOfAParticipant_0123456789abcdef"
    with nginx(tmp_path / "nginx", down) as (https, _, access_log):
        assert httpx.get(f"{https}/asq/arm/{key}/", verify=False).status_code == 502
        assert httpx.get(f"{https}/asq/arm/{key}", verify=False, headers={"Connection": "Upgrade",
                                                                          "Upgrade": "websocket"}).status_code == 502
        assert httpx.get(f"{https}/asq/api/ready", verify=False).status_code == 502
        for odd in (path.format(key=key) for path in MISTYPED_VIEW_PATHS):
            # nginx's own 404 (the study server has no such route): no upstream to fail, so no upstream error
            assert httpx.get(f"{https}{odd}", verify=False).status_code == 404, odd
            for length, status in ((100_000, 404), (2_000_000, 413)):  # over /asq/'s 64 KB; over nginx's 1 MB
                assert declared_body(https, odd, length) == status, (odd, length)
        assert declared_body(https, f"/asq/arm/{key}/", 100_000) == 413  # the view's own location: 64 KB
        assert declared_body(https, "/asq/api/session", 100_000) == 413
    errors = (tmp_path / "nginx" / "error.log").read_text()
    assert "/asq/api/ready" in errors or "/api/ready" in errors  # the API's failure is logged, request and all
    assert "too large body" in errors and "/asq/api/session" in errors  # and so is the API's 413
    assert key not in errors
    assert key not in access_log.read_text()


@pytest.mark.slow
@needs_nginx
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")
def test_a_participant_through_one_condition_in_chromium_via_https_at_a_prefix(tmp_path, env):
    pytest.importorskip("playwright.sync_api")
    from playwright.sync_api import sync_playwright
    from test_browser import drag_cup, study_file

    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    path = study_file(tmp_path)  # one task, one demonstration per condition
    protocol = load_protocol(path)
    view = ArmView(env.arm)
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", path.read_text(), env, view)
    seen, sockets, errors = [], [], []
    try:
        # as docs/deploy/README.md says to run it: --root-path /asq --forwarded-allow-ips 127.0.0.1
        with running(app, root_path="/asq", forwarded_allow_ips="127.0.0.1") as upstream, \
                nginx(tmp_path / "nginx", upstream) as (https, _, access_log), sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
            context = browser.new_context(viewport={"width": 1200, "height": 1000}, ignore_https_errors=True)
            context.set_default_timeout(120_000)  # software WebGL on a busy machine: the 3D view can take a while
            context.on("request", lambda r: seen.append(r.url))
            admin = context.new_page()
            admin.goto(f"{https}/asq/admin#token=admin-secret")
            admin.click("#add")
            link = admin.inner_text("#new-participant-link")
            assert link.startswith(f"{https}/asq/#token=")
            page = context.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("websocket", lambda w: sockets.append(w.url))
            page.goto(link)
            page.check("#agree")
            page.click("#next")
            page.fill("#age", "41")
            page.fill("#gender", "man")
            page.check("input[name=experience][value='3']")
            page.click("#next")
            participant = store.participants()[0]
            condition = participant["conditions"][0]
            page.wait_for_selector("text=I am ready")
            assert condition in page.inner_text("h2")
            page.click("#next")
            page.locator("#robot-says").wait_for()
            if condition == "Rollout":  # the robot's rollout plays on the arm first
                page.click("#play")
                page.wait_for_function("() => !document.querySelector('#next').disabled", timeout=60_000)
            page.click("#next")
            page.click("[data-target=E]")
            session = view.session(participant["participant"])
            deadline = time.time() + 120  # the target's screen loads the 3D view: its websocket comes through nginx
            while not session.clients and time.time() < deadline:
                time.sleep(0.2)
            assert session.clients, "the 3D view's websocket did not connect through the proxy"
            page.click("#next")
            page.wait_for_selector("#record")
            page.click("#record")
            page.wait_for_function("() => document.querySelector('#record').classList.contains('on')")
            goal = env.arm.scene.endpoints.targets["E"]
            before = view._tool(session.q)
            drag_cup(page, view, participant["participant"], goal)
            assert ((view._tool(session.q) - before)[:2] ** 2).sum() ** 0.5 > 0.1
            page.click("#record")  # stop
            page.wait_for_function("() => !document.querySelector('#submit').disabled")
            page.click("#submit")
            page.wait_for_selector("input[name=emphasised]")
            page.check("input[name=emphasised][value=laptop]")
            page.click("#next")
            page.wait_for_selector(".tlx input[type=range]")
            for i, scale in enumerate(page.locator(".tlx input[type=range]").all()):
                scale.fill(str(10 * (i + 1)))
            page.click("#next")
            page.wait_for_selector("text=I am ready")  # the next condition's introduction: this one is done
            assert participant["conditions"][1] in page.inner_text("h2")
            browser.close()
        demos = [r for r in store.rows() if r["kind"] == "demonstration"]
    finally:
        view.close()
        store.close()
    assert not errors, errors
    assert len(demos) == 1 and demos[0]["condition"] == condition and demos[0]["task"] == "laptop"
    assert demos[0]["answer"]["source"] == "browser" and demos[0]["answer"]["target"] == "E"
    # everything went through the proxy under the prefix: the browser asked for nothing else, nginx saw nothing else
    base = f"{https}/asq/"
    assert seen and [u for u in seen if not (u.startswith(base) or u.startswith(("data:", "blob:")))] == []
    key = re.search(r"/asq/arm/([A-Za-z0-9_-]+)/", " ".join(seen)).group(1)
    assert f"wss://127.0.0.1:{https.rsplit(':', 1)[1]}/asq/arm/{key}" in sockets
    log = requested(access_log)
    assert log and [r for r in log if not r[1].startswith("/asq/")] == []
    assert ("GET", "/asq/arm/<key>", 101) in log  # the websocket's upgrade, through nginx, its key not logged
    assert key not in access_log.read_text()
    assert not [r for r in log if r[2] >= 500]
