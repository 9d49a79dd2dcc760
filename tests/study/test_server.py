"""The study server: its API through FastAPI's TestClient, then a real uvicorn killed with SIGKILL mid-study."""

import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest

fastapi = pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.errors import AsqError  # noqa: E402
from asqrl.study.protocol import default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import MAX_BODY, create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402
from study_helpers import reaching, task_name  # noqa: E402

import tomllib  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}


@pytest.fixture
def app(tmp_path):
    protocol = parse_protocol(tomllib.loads(default_protocol()))
    store = Store(tmp_path / "study.sqlite")
    env = get_environment("franka", pairs=60)
    made = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env)
    made.state.study.prepare()  # as `asq study serve` does before it listens
    client = TestClient(made)
    yield client, store, env.arm
    store.close()


def new_participant(client):
    reply = client.post("/api/admin/participants", headers=ADMIN)
    assert reply.status_code == 200
    return reply.json(), {"X-Token": reply.json()["token"]}


def answer(client, headers, step, body):
    return client.post("/api/session", headers=headers, json={"step": step, "answer": body})


def test_tokens_guard_every_record(app):
    client, store, _ = app
    assert client.get("/api/session").status_code == 401
    assert client.get("/api/session", headers={"X-Token": "guess"}).status_code == 401
    assert client.post("/api/admin/participants").status_code == 401
    assert client.post("/api/admin/participants", headers={"X-Admin-Token": "admin-secre"}).status_code == 401
    assert client.get("/api/admin/participants", headers={"X-Token": "x"}).status_code == 401
    (a, ha), (b, hb) = new_participant(client), new_participant(client)
    assert answer(client, ha, "consent", {"agree": True}).status_code == 200
    # each token sees its own session only
    assert client.get("/api/session", headers=ha).json()["kind"] == "demographics"
    assert client.get("/api/session", headers=hb).json()["kind"] == "consent"
    assert a["order"] == b["order"] == []  # orders are assigned at consent
    assert answer(client, hb, "consent", {"agree": True}).status_code == 200
    orders = [client.get("/api/session", headers=h).json()["order"] for h in (ha, hb)]
    assert orders[0] != orders[1] and all(orders)


def test_bad_answers_are_4xx_and_change_nothing(app):
    client, store, _ = app
    _, h = new_participant(client)
    before = store.rows()
    for step, body, status, message in [
        ("consent", {"agree": "yes"}, 422, "agree = true"),
        ("demographics", {"age": 30, "gender": "f", "robot_experience": 4}, 409, "not the current one"),
        ("nowhere", {}, 422, "no step 'nowhere'"),
    ]:
        reply = answer(client, h, step, body)
        assert reply.status_code == status and message in reply.json()["detail"]
    reply = client.post("/api/session", headers=h, json={"answer": {}})  # no step
    assert reply.status_code == 422
    reply = client.post("/api/session", headers={**h, "Content-Type": "application/json"}, content=b"{not json")
    assert reply.status_code == 422
    reply = client.post("/api/session", headers={**h, "Content-Length": str(MAX_BODY + 1)}, content=b"x")
    assert reply.status_code == 413
    assert store.rows() == before


def test_every_answer_is_typed_and_names_its_field(app, tmp_path):
    client, store, _ = app
    _, h = new_participant(client)
    assert answer(client, h, "consent", {"agree": True}).status_code == 200
    demographics = {"age": 30, "gender": "f", "robot_experience": 4}
    for body, message in [({**demographics, "age": "30"}, "age must be a whole number from 18 to 120, not a text"),
                          ({**demographics, "age": 30.5}, "age must be a whole number"),
                          ({**demographics, "robot_experience": True}, "robot_experience must be a whole number"),
                          ({**demographics, "gender": 3}, "gender must be a text, not a number"),
                          ({**demographics, "note": "x" * 100}, "unexpected field 'note'"),
                          ({"age": 30, "gender": "f"}, "robot_experience is missing")]:
        reply = answer(client, h, "demographics", body)
        assert reply.status_code == 422 and message in reply.json()["detail"], reply.json()
    reply = client.post("/api/session", headers=h, json={"step": "demographics", "answer": demographics,
                                                         "extra": 1})
    assert reply.status_code == 422  # the envelope, too, has only its own keys
    big = client.post("/api/session", headers=h, json={"step": "demographics",
                                                       "answer": {**demographics, "gender": "x" * 70_000}})
    assert big.status_code == 413  # a participant's answer is small: the body is refused before it is read
    assert [r["step"] for r in store.rows()] == ["consent"]
    assert answer(client, h, "demographics", demographics).status_code == 200
    from asqrl.study.export import export

    export(store, tmp_path / "export")  # every stored answer is typed, so the export writes it


def test_a_retried_answer_is_recorded_once_and_a_changed_one_refused(app):
    client, store, _ = app
    _, h = new_participant(client)
    assert answer(client, h, "consent", {"agree": True}).status_code == 200
    assert answer(client, h, "consent", {"agree": True}).status_code == 200  # the reply was lost: sent again
    demo = {"age": 30, "gender": "female", "robot_experience": 4}
    assert answer(client, h, "demographics", demo).status_code == 200
    assert answer(client, h, "demographics", {**demo, "age": 31}).status_code == 409
    assert [r["step"] for r in store.rows()] == ["consent", "demographics"]


def test_a_demonstration_is_checked_and_featurised(app):
    client, store, arm = app
    env = get_environment("franka", pairs=60)
    _, h = new_participant(client)
    view = client.get("/api/session", headers=h).json()
    while view["kind"] != "demonstration":
        body = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "f", "robot_experience": 4},
                "target": {"target": "C"}}.get(view["kind"], {})
        view = answer(client, h, view["key"], body).json()
    assert view["target"] == "C"
    q = np.tile([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], (50, 1)) + np.linspace(0, 0.3, 50)[:, None]
    t = np.linspace(0, 2.5, 50)
    bad = q.copy()
    bad[10, 3] = 0.5
    url = f"/api/admin/participants/{view['participant']}/demonstration"

    def demonstrate(t, q, headers=ADMIN, **extra):
        return client.post(url, headers=headers, json={"step": view["key"], "t": t, "q": q, **extra})

    # raw samples come only with the admin token (simulated participants); a participant's page names a take
    assert demonstrate(t.tolist(), q.tolist(), headers=h).status_code == 401
    reply = answer(client, h, view["key"], {"t": t.tolist(), "q": q.tolist(), "source": "bag"})
    assert reply.status_code == 422 and "the id of the take" in reply.json()["detail"]
    reply = demonstrate(t.tolist(), bad.tolist())
    assert reply.status_code == 422 and "outside the joint limits" in reply.json()["detail"]
    reply = demonstrate(t[::-1].tolist(), q.tolist())
    assert reply.status_code == 422 and "not increasing" in reply.json()["detail"]
    for t_bad, q_bad, extra in [([str(v) for v in t], q.tolist(), {}),  # "0.1" is not a number
                                (t.tolist(), [[str(v) for v in row] for row in q], {}),
                                (t.tolist(), q.tolist(), {"source": "bag"})]:  # the server sets the source
        reply = demonstrate(t_bad, q_bad, **extra)
        assert reply.status_code == 422, reply.json()
    # the study's checks (simulated participants' takes pass the same ones as a browser's)
    good_t, good_q = reaching(env, "C")
    still = np.repeat(np.array(good_q[:1]), len(good_t), axis=0)
    for t_try, q_try, message in [(good_t, still.tolist(), "The cup did not move"),
                                  (np.linspace(0, 0.5, len(good_t)).tolist(), good_q, "lasted only 0.5 s"),
                                  (*reaching(env, "F"), "The cup ended at target F, not C")]:
        reply = demonstrate(t_try, q_try)
        assert reply.status_code == 422 and message in reply.json()["detail"], reply.json()
    assert store.rows()[-1]["kind"] == "target"  # nothing refused was stored
    refused = [e for e in store.events() if e["event"] == "refused"]
    assert len(refused) == 3 and "target F" in refused[-1]["detail"] and refused[-1]["task"] == task_name(view)
    assert demonstrate(good_t, good_q).status_code == 200
    stored = store.rows()[-1]["answer"]
    assert stored["duration_s"] == 2.5 and stored["target"] == "C" and stored["source"] == "simulated"
    assert set(stored["features"]) == {"laptop", "table", "human", "coffee"} and len(stored["waypoints"]) == 21


SERVE_TOKEN = "admin-secret-for-serve"  # `asq study serve` takes no admin token under 16 characters


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(folder, port, *flags):
    """``asq study serve`` in a process of its own (``flags``: more of its options)."""
    env = {**os.environ, "ASQ_STUDY_ADMIN_TOKEN": SERVE_TOKEN}
    return subprocess.Popen([sys.executable, "-m", "asqrl.cli", "study", "serve", "--study", str(folder / "study.toml"),
                             "--db", str(folder / "study.sqlite"), "--port", str(port), "--pairs", "60", *flags], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def wait_up(port, proc, seconds=30):
    deadline = time.time() + seconds
    while time.time() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    raise AssertionError("the server did not start")


@pytest.mark.slow
def test_twelve_simulated_participants_survive_a_sigkill_and_the_export_has_every_row_once(tmp_path):
    from asqrl.cli import main

    assert main(["study", "init", "--out", str(tmp_path / "study.toml")]) == 0
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    no_workers = ("--arm-workers", "0")  # the simulated crowd never opens the 3D view: no worker processes to start
    server = serve(tmp_path, port, *no_workers)
    sim = None
    try:
        wait_up(port, server)
        sim = subprocess.Popen([sys.executable, "-m", "asqrl.cli", "study", "simulate", "--url", url,
                                "--admin-token", SERVE_TOKEN, "--participants", "12", "--pairs", "60"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        db = tmp_path / "study.sqlite"
        deadline = time.time() + 120
        while time.time() < deadline:  # kill the server when about a third of the study is in
            with _Reader(db) as rows:
                if rows >= 12 * 63 // 3:
                    break
            time.sleep(0.2)
        os.killpg(server.pid, signal.SIGKILL)
        server.wait()
        time.sleep(1.0)
        server = serve(tmp_path, port, *no_workers)
        wait_up(port, server)
        out, err = sim.communicate(timeout=300)
        assert sim.returncode == 0, err
        # run again: nobody is duplicated, nobody finishes twice
        again = subprocess.run([sys.executable, "-m", "asqrl.cli", "study", "simulate", "--url", url,
                                "--admin-token", SERVE_TOKEN, "--participants", "12", "--pairs", "60"],
                               capture_output=True, text=True, timeout=300)
        assert again.returncode == 0 and "(0 took part now)" in again.stdout
    finally:
        for proc in (server, sim):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL) if proc is server else proc.kill()
                proc.wait()
    store = Store(tmp_path / "study.sqlite")
    assert store.integrity() == "ok"
    assert main(["study", "export", "--db", str(tmp_path / "study.sqlite"), "--out", str(tmp_path / "export")]) == 0

    def read(name):
        with open(tmp_path / "export" / name) as f:
            return list(csv.DictReader(f))

    people, demos, tlx, emphasis = (read(n) for n in ("participants.csv", "demonstrations.csv", "tlx.csv",
                                                      "emphasis.csv"))
    assert len(people) == 12 and all(p["preference"] for p in people)
    assert set(Counter(p["order"] for p in people).values()) == {2} and len({p["order"] for p in people}) == 6
    assert len(demos) == 12 * 3 * 3 * 3 and len(tlx) == 36 and len(emphasis) == 12 * 3 * 3
    keys = [(d["participant"], d["condition"], d["task"], d["demo"]) for d in demos]
    assert len(set(keys)) == len(keys)  # every demonstration exactly once
    assert all((tmp_path / "export" / d["trajectory"]).is_file() for d in demos[:5])
    assert json.loads(json.dumps(people[0]))["participant"] == "1"


class _Reader:
    """Count the answers in a study database without holding it open."""

    def __init__(self, path):
        self.path = path

    def __enter__(self):
        import sqlite3

        self.db = sqlite3.connect(self.path)
        try:
            return self.db.execute("SELECT COUNT(*) FROM answers").fetchone()[0]
        except sqlite3.OperationalError:
            return 0

    def __exit__(self, *exc):
        self.db.close()


def test_the_commands_refuse_bad_input_in_one_line(tmp_path, capsys):
    from asqrl.cli import main

    assert main(["study", "export", "--db", str(tmp_path / "none.sqlite"), "--out", str(tmp_path / "x")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "study.toml").write_text("[study]\ntitle = 'x'\n")
    assert main(["study", "serve", "--study", str(tmp_path / "study.toml"), "--db", str(tmp_path / "s.sqlite")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("asq: error: ") and err.count("\n") == 1
    assert not (tmp_path / "s.sqlite").exists()


def test_the_server_listens_on_this_machine_by_default():
    from asqrl.cli import build_parser

    args = build_parser().parse_args(["study", "serve", "--study", "s.toml", "--db", "d.sqlite"])
    assert args.host == "127.0.0.1"


def test_the_rollout_condition_shows_the_current_best_trajectory(app):
    client, store, arm = app
    while True:  # the order is assigned at consent: the third to consent starts with Rollout
        info, h = new_participant(client)
        view = answer(client, h, "consent", {"agree": True}).json()
        if view["order"][0] == "Rollout":
            break
    while view["kind"] != "request":
        body = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "f", "robot_experience": 4}}
        view = answer(client, h, view["key"], body.get(view["kind"], {})).json()
    assert view["before_rollout"] == "This is how I think I should do it" and view["rollout"]
    trajectory = view["trajectory"]
    q, t = np.array(trajectory["q"]), np.array(trajectory["t"])
    assert q.shape == (21, 7) and trajectory["target"] in "ABCDEFGH" and t[0] == 0
    assert np.all(np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None] <= 0.5 * arm.chain.velocity + 1e-9)
    again = client.get("/api/session", headers=h).json()["trajectory"]
    assert again == trajectory  # learned once per task, from the study file's fixed initial demonstrations


def test_nothing_slow_runs_in_a_request_or_under_the_stores_lock(tmp_path, monkeypatch):
    import httpx

    from asqrl.study import baseline
    from asqrl.study.server import running

    learn = baseline.served_reward
    held = []

    def slow(protocol, env, pool, task):  # a cold cache: building the pool and learning take a while
        held.append(store.lock._is_owned())
        time.sleep(1.5)
        return learn(protocol, env, pool, task)

    monkeypatch.setattr(baseline, "served_reward", slow)
    protocol = parse_protocol(tomllib.loads(default_protocol()))
    store = Store(tmp_path / "study.sqlite")
    env = get_environment("franka", pairs=60)
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env)
    with running(app) as url, httpx.Client(base_url=url) as http:
        token = {"X-Token": http.post("/api/admin/participants", headers=ADMIN).json()["token"]}
        assert http.get("/api/ready").json()["ready"] is False  # learning the three tasks' rewards, in a thread
        for _ in range(5):  # meanwhile everything answers at once
            start = time.perf_counter()
            assert http.get("/api/admin/participants", headers=ADMIN).status_code == 200
            reply = http.get("/api/session", headers=token)
            assert reply.status_code == 503 and "being prepared" in reply.json()["detail"]
            assert reply.headers["retry-after"]
            assert time.perf_counter() - start < 0.5
        deadline = time.time() + 60
        while not http.get("/api/ready").json()["ready"]:
            assert time.time() < deadline
            time.sleep(0.1)
        assert http.get("/api/session", headers=token).json()["kind"] == "consent"
    assert len(held) == 3 and not any(held)  # once per task, never under the store's lock
    store.close()


def test_the_page_names_tasks_by_number_never_by_their_feature(app):
    client, store, _ = app
    _, h = new_participant(client)
    view = client.get("/api/session", headers=h).json()
    while view["kind"] != "request":
        body = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "f", "robot_experience": 4}}
        view = answer(client, h, view["key"], body.get(view["kind"], {})).json()
    # by its label and an alias of the step, never its name (the practice's, "familiarisation", is the file's first)
    assert "task" not in view and view["task_label"] == "Practice"
    assert view["key"] == f"1/{view['order'][0]}/t1/request" and task_name(view) == "familiarisation"
    study = client.app.state.study
    assert [study.task_label(t) for t in ("familiarisation", "human", "laptop")] == ["Practice", "Task 1", "Task 2"]
    app_js = client.get("/static/app.js").text
    assert "task_label" in app_js and "${s.task}" not in app_js  # the header shows the label, not the name


@pytest.mark.slow
def test_a_stopped_server_leaves_everything_in_the_database_file(tmp_path):
    """SIGTERM (Ctrl-C) ends `serve` cleanly: the WAL is folded back, so study.sqlite alone holds every record."""
    import httpx

    from asqrl.cli import main

    assert main(["study", "init", "--out", str(tmp_path / "study.toml")]) == 0
    port = free_port()
    server = serve(tmp_path, port)
    try:
        wait_up(port, server)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}") as http:
            token = http.post("/api/admin/participants", headers={"X-Admin-Token": SERVE_TOKEN}).json()["token"]
            assert http.post("/api/session", headers={"X-Token": token},
                             json={"step": "consent", "answer": {"agree": True}}).status_code == 200
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
    # it said each stage of its start as it began, with the seconds since (a cold start spends a minute on them)
    said = server.stdout.read().decode()
    stages = ["] starting 'Teaching a robot", "] the 3D arm: 2 worker processes…", "] the trajectory pool (built on a first",
              "] the robot's current reward for task 1 of 3", "] the robot's current reward for task 3 of 3",
              "] the robot's rollouts…", "serving 'Teaching a robot"]
    at = [said.find(stage) for stage in stages]
    assert -1 not in at and at == sorted(at), said
    assert len(re.findall(r"^\[ *[0-9]+\.[0-9] s\] ", said, flags=re.M)) == 7, said
    wal = tmp_path / "study.sqlite-wal"
    assert not wal.exists() or wal.stat().st_size == 0
    import shutil
    import sqlite3

    shutil.copy(tmp_path / "study.sqlite", tmp_path / "copy.sqlite")  # the file alone, as a naive copy takes it
    copy = sqlite3.connect(tmp_path / "copy.sqlite")
    assert copy.execute("SELECT COUNT(*) FROM answers").fetchone()[0] == 1
    copy.close()


def test_the_same_seed_simulates_the_same_study(tmp_path):
    """Simulated people run concurrently, and the server gives the k-th to consent the k-th condition order;
    they consent in participant order, so the same seed gives the same orders and the same demonstrations."""
    from asqrl.study.export import export
    from asqrl.study.protocol import load_protocol
    from asqrl.study.server import running
    from asqrl.study.simulate import simulate

    env = get_environment("franka", pairs=60)
    studies = []
    for run in ("a", "b"):
        folder = tmp_path / run
        folder.mkdir()
        (folder / "study.toml").write_text(default_protocol())
        store = Store(folder / "study.sqlite")
        app = create_app(load_protocol(folder / "study.toml"), store, env.arm, "admin-secret", default_protocol(), env)
        with running(app) as url:
            simulate(url, "admin-secret", 6, 3, 60, concurrent=6)
        export(store, folder / "export")
        store.close()
        with open(folder / "export" / "demonstrations.csv") as f:
            studies.append([{k: v for k, v in d.items() if k not in ("trajectory", "duration_s")}
                            for d in csv.DictReader(f)])
        with open(folder / "export" / "participants.csv") as f:
            studies[-1].append(sorted((p["participant"], p["order"]) for p in csv.DictReader(f)))
    assert studies[0] == studies[1]
    orders = [order for _, order in studies[0][-1]]
    assert len(set(orders)) == 6  # the six orders of three conditions, one each, in participant order


def test_the_consent_screen_shows_the_study_files_information_and_its_sheet(tmp_path):
    from asqrl.study.protocol import load_protocol
    from asqrl.study.store import TOKEN_ALPHABET

    text = default_protocol()
    assert parse_protocol(tomllib.loads(text)).placeholders == ["information"]  # `init` writes a placeholder
    (tmp_path / "sheet.pdf").write_bytes(b"%PDF-1.4 the information sheet")
    mine = text.replace(text[text.index('information = "REPLACE-WITH-'):text.index('information_sheet = ""')],
                        'information = """You will teach a robot arm.\n\nIt takes 40 minutes."""\n')
    (tmp_path / "study.toml").write_text(mine.replace('information_sheet = ""', 'information_sheet = "sheet.pdf"'))
    protocol = load_protocol(tmp_path / "study.toml")
    assert protocol.placeholders == [] and protocol.information.startswith("You will teach")
    store = Store(tmp_path / "study.sqlite")
    client = TestClient(create_app(protocol, store, get_environment("franka", pairs=60).arm, "admin-secret", mine))
    _, h = new_participant(client)
    screen = client.get("/api/session", headers=h).json()
    assert screen["kind"] == "consent" and screen["information"] == "You will teach a robot arm.\n\nIt takes 40 minutes."
    assert screen["title"] == protocol.title and screen["information_sheet"] == "information-sheet"
    sheet = client.get("/information-sheet")  # relative to the page: behind a proxy's prefix too
    assert sheet.status_code == 200 and sheet.content == b"%PDF-1.4 the information sheet"
    assert sheet.headers["content-type"] == "application/pdf" and "attachment" in sheet.headers["content-disposition"]
    assert client.get("/api/admin/study", headers=ADMIN).json()["placeholders"] == []
    app_js = client.get("/static/app.js").text
    assert "s.information" in app_js and "information_sheet" in app_js
    store.close()
    # an address is linked as it is; a file that is not there, or a bad address, is a one-line error
    linked = parse_protocol(tomllib.loads(text.replace('information_sheet = ""',
                                                       'information_sheet = "https://lab.example.org/sheet"')))
    assert linked.information_sheet == "https://lab.example.org/sheet"
    (tmp_path / "missing.toml").write_text(text.replace('information_sheet = ""', 'information_sheet = "gone.pdf"'))
    with pytest.raises(AsqError, match="information_sheet 'gone.pdf' is neither an http"):
        load_protocol(tmp_path / "missing.toml")
    with pytest.raises(AsqError, match="information_sheet must be an http"):
        parse_protocol(tomllib.loads(text.replace('information_sheet = ""', 'information_sheet = "https://"')))
    # the experimenter's page is told of the placeholder (and warns, as it does for recruitment codes)
    with TestClient(create_app(parse_protocol(tomllib.loads(text)), Store(tmp_path / "other.sqlite"),
                               get_environment("franka", pairs=60).arm, "admin-secret", text)) as other:
        assert other.get("/api/admin/study", headers=ADMIN).json()["placeholders"] == ["information"]
        assert "study.placeholders" in other.get("/static/admin.js").text
        assert other.get("/information-sheet").status_code == 404
        token = other.post("/api/admin/participants", headers=ADMIN).json()["token"]
    # new tokens have no 0/O/o or 1/l/I/i to misread
    assert len(token) == 39 and set(token) <= set(TOKEN_ALPHABET) and not set(token) & set("0Oo1lIi")


def test_a_token_made_before_the_new_alphabet_still_works(app):
    import secrets
    import sqlite3

    from asqrl.study.store import token_sha256

    client, store, _ = app
    info, _ = new_participant(client)
    old = "O0l1I-" + secrets.token_urlsafe(24)  # the URL-safe base64 of earlier versions, misreadable letters and all
    with sqlite3.connect(store.path) as db:
        db.execute("UPDATE participants SET token = ?, token_sha256 = ? WHERE number = ?",
                   (old, token_sha256(old), info["participant"]))
    assert client.get("/api/session", headers={"X-Token": old}).status_code == 200
    assert client.get("/api/session", headers={"X-Token": info["token"]}).status_code == 401
