"""Online recruitment: the [recruitment] section, joining by entry link once per external ID, resuming only with the
kept token, re-issued links, closed joining, orders assigned at consent, declining, the completion code and address,
drop-outs, the export's IDs and the schema's migration to version 2."""

import csv
import json
import sqlite3
import threading
import time

import pytest

pytest.importorskip("fastapi")
httpx = pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from study_helpers import reaching  # noqa: E402
from asqrl.errors import AsqError  # noqa: E402
from asqrl.study.protocol import default_protocol, load_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import create_app, running  # noqa: E402
from asqrl.study.store import MIGRATIONS, SCHEMA_VERSION, Store  # noqa: E402

import tomllib  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
LOOPBACK = "http://127.0.0.1:9"  # nothing is fetched from it here: the pages' redirects are checked in Chromium


def study_text(loopback: str = LOOPBACK, short: bool = False, **replace: str) -> str:
    """The paper's protocol with a Prolific [recruitment] section, real-looking codes and a loopback address;
    ``short``: one task with one demonstration per condition (21 steps)."""
    text = default_protocol("prolific").replace("REPLACE-WITH-COMPLETION-CODE", "C0MPLETE1") \
        .replace("REPLACE-WITH-NO-CONSENT-CODE", "N0CONSENT2") \
        .replace("https://app.prolific.com/submissions/complete", f"{loopback}/complete") \
        .replace("redirect_after_seconds = 5", "redirect_after_seconds = 1") \
        .replace('id_format = "prolific"', 'id_format = ""')  # the tests' IDs are names, not Prolific's
    if short:
        text = text.replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
        text = text.replace('[[tasks]]\nname = "familiarisation"\nunderspecified = "coffee"\npractice = true\n\n', "")
        text = text.replace('[[tasks]]\nname = "human"\nunderspecified = "human"\n\n', "")
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.fixture(scope="module")
def arm():
    return get_environment("franka", pairs=60).arm


def make_app(store, arm, text):
    return create_app(parse_protocol(tomllib.loads(text)), store, arm, "admin-secret", text)


@pytest.fixture
def site(tmp_path, arm):
    text = study_text(short=True)
    store = Store(tmp_path / "study.sqlite")
    yield TestClient(make_app(store, arm, text)), store, parse_protocol(tomllib.loads(text))
    store.close()


def join(client, pid, token="", study="60a1b2c3d4e5f6a7b8c9d0e1", session="s-1"):
    query = f"PROLIFIC_PID={pid}" + (f"&STUDY_ID={study}" if study else "") + (f"&SESSION_ID={session}"
                                                                                 if session else "")
    return client.post(f"/api/join?{query}", headers={"X-Token": token} if token else {})


def answer(client, token, step, body):
    return client.post("/api/session", headers={"X-Token": token}, json={"step": step, "answer": body})


def session(client, token):
    return client.get("/api/session", headers={"X-Token": token})


def finish(client, token, until="done"):
    """Answer every screen (a demonstration as raw samples, with the admin token) up to the ``until`` screen; that view."""
    t, q = reaching(get_environment("franka", pairs=60), "C")
    bodies = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 3},
              "target": {"target": "C"}, "demonstration": {"t": t, "q": q},
              "emphasis": {"emphasised": ["laptop"]}, "tlx": {s: 50 for s in ("mental", "physical", "temporal",
                                                                            "performance", "effort", "frustration")},
              "preference": {"preference": "Explanation", "reason": ""}}
    view = session(client, token).json()
    while view["kind"] != until:
        if view["kind"] == "demonstration":  # raw samples, as a simulated participant sends them (admin token)
            reply = client.post(f"/api/admin/participants/{view['participant']}/demonstration",
                                headers={"X-Admin-Token": "admin-secret"},
                                json={"step": view["key"], **bodies["demonstration"]})
        else:
            reply = answer(client, token, view["key"], bodies.get(view["kind"], {}))
        assert reply.status_code == 200, reply.json()
        view = reply.json()
    return view


def test_init_writes_a_recruitment_section_that_parses(tmp_path, capsys):
    from asqrl.cli import main

    assert main(["study", "init", "--out", str(tmp_path / "study.toml"), "--recruitment", "prolific"]) == 0
    assert "replace the placeholder codes" in capsys.readouterr().out
    r = load_protocol(tmp_path / "study.toml").recruitment
    assert r.open and (r.id_parameter, r.study_parameter, r.session_parameter) == ("PROLIFIC_PID", "STUDY_ID",
                                                                                   "SESSION_ID")
    assert r.placeholders == ["completion_code", "no_consent_code"] and r.dropout_after_minutes == 30
    assert r.ending(True)["url"] == "https://app.prolific.com/submissions/complete?cc=REPLACE-WITH-COMPLETION-CODE"
    assert main(["study", "init", "--out", str(tmp_path / "lab.toml")]) == 0
    assert load_protocol(tmp_path / "lab.toml").recruitment is None
    for old, new, message in [
        ("open = true", "open = 'yes'", "recruitment.open must be true or false"),
        ('id_parameter = "PROLIFIC_PID"', 'id_parameter = "PID/../x"', "recruitment.id_parameter"),
        ('session_parameter = "SESSION_ID"', 'session_parameter = "STUDY_ID"', "must differ"),
        ('completion_code = "C0MPLETE1"', 'completion_code = "a code"', "recruitment.completion_code must be"),
        (f'completion_url = "{LOOPBACK}/complete?cc={{code}}"', 'completion_url = "javascript:alert(1)"',
         "recruitment.completion_url must be an http"),
        ('no_consent_code = "N0CONSENT2"', 'no_consent_code = ""', "no_consent_url fills in {code}"),
        ("dropout_after_minutes = 30", "dropout_after_minutes = -1", "dropout_after_minutes must be a number"),
        ("redirect_after_seconds = 1", "redirect_after_secs = 1", "unknown settings redirect_after_secs"),
    ]:
        with pytest.raises(AsqError, match=message.replace("{", r"\{").replace("}", r"\}")):
            parse_protocol(tomllib.loads(study_text(**{old: new})))


def test_joining_creates_one_participant_and_the_kept_token_resumes_it(site):
    client, store, _ = site
    page = client.get("/join?PROLIFIC_PID=abc")
    assert page.status_code == 200 and "static/join.js" in page.text
    assert client.get("/static/join.js").status_code == 200
    assert client.get("/api/join").json() == {"title": "Teaching a robot to carry a mug of coffee",
                                              "platform": "Prolific", "id_parameter": "PROLIFIC_PID", "open": True}
    first = join(client, "5f0c3a9e1b2d4c6e8f0a1b2c")
    assert first.status_code == 200 and not first.json()["resumed"]
    token = first.json()["token"]
    assert session(client, token).json()["kind"] == "consent"
    again = join(client, "5f0c3a9e1b2d4c6e8f0a1b2c", token, session="s-2")  # the same browser, its token kept
    assert again.status_code == 200 and again.json() == {**first.json(), "resumed": True}
    people = store.participants()
    assert len(people) == 1 and people[0]["external_id"] == "5f0c3a9e1b2d4c6e8f0a1b2c"
    assert (people[0]["study_id"], people[0]["session_id"]) == ("60a1b2c3d4e5f6a7b8c9d0e1", "s-1")  # the first visit's
    listed = client.get("/api/admin/participants", headers=ADMIN).json()
    assert listed[0]["external_id"] == "5f0c3a9e1b2d4c6e8f0a1b2c" and listed[0]["consent"] is None


def test_another_browser_cannot_take_over_a_joined_id(site):
    client, store, _ = site
    mine = join(client, "victim").json()["token"]
    other = join(client, "someone").json()["token"]
    for token in ("", "guessed-token", other, mine[:-1]):
        reply = join(client, "victim", token)
        assert reply.status_code == 409 and "private link" in reply.json()["detail"]
        assert "token" not in reply.json()
    assert len(store.participants()) == 2


def test_bad_entry_links_are_refused_and_make_no_participant(site, tmp_path, arm):
    client, store, _ = site
    for query, message in [("", "needs PROLIFIC_PID once"), ("STUDY_ID=x", "needs PROLIFIC_PID once"),
                           ("PROLIFIC_PID=a&PROLIFIC_PID=b", "needs PROLIFIC_PID once"),
                           ("PROLIFIC_PID=..%2Fetc", "PROLIFIC_PID must be 1 to 64"),
                           ("PROLIFIC_PID=" + "a" * 65, "PROLIFIC_PID must be 1 to 64"),
                           ("PROLIFIC_PID=ok&SESSION_ID=a%20b", "SESSION_ID must be"),
                           ("PROLIFIC_PID=ok&x=" + "y" * 1000, "over 1000 characters")]:
        reply = client.post(f"/api/join?{query}")
        assert reply.status_code == 422 and message in reply.json()["detail"], (query, reply.json())
    assert store.participants() == []
    lab = Store(tmp_path / "lab.sqlite")
    plain = TestClient(make_app(lab, arm, default_protocol()))
    reply = plain.post("/api/join?PROLIFIC_PID=abc")
    assert reply.status_code == 404 and "no [recruitment]" in reply.json()["detail"]
    assert lab.participants() == []
    lab.close()


def test_a_reissued_link_works_and_the_old_one_does_not(site):
    client, store, _ = site
    old = join(client, "p1").json()
    assert answer(client, old["token"], "consent", {"agree": True}).status_code == 200
    url = f"/api/admin/participants/{old['participant']}/link"
    assert client.post(url).status_code == 401
    assert client.post(url, headers={"X-Token": old["token"]}).status_code == 401
    assert client.post("/api/admin/participants/99/link", headers=ADMIN).status_code == 404
    new = client.post(url, headers=ADMIN).json()
    assert new["participant"] == old["participant"] and new["token"] != old["token"]
    assert session(client, old["token"]).status_code == 401
    assert session(client, new["token"]).json()["kind"] == "demographics"  # the same session, with the new link
    assert join(client, "p1", old["token"]).status_code == 409  # the token the joining browser kept is void too
    assert join(client, "p1", new["token"]).json()["participant"] == old["participant"]
    assert len(store.participants()) == 1


def test_closed_joining_refuses_newcomers_survives_a_restart_and_lets_the_joined_resume(site, arm):
    client, store, _ = site
    token = join(client, "early").json()["token"]
    assert client.post("/api/admin/recruitment", json={"open": False}).status_code == 401
    assert client.post("/api/admin/recruitment", headers=ADMIN, json={"open": False}).json() == {"open": False}
    restarted = TestClient(make_app(store, arm, study_text(short=True)))  # the switch is kept in the database
    for c in (client, restarted):
        reply = join(c, "late")
        assert reply.status_code == 403 and "closed" in reply.json()["detail"]
        assert c.get("/api/join").json()["open"] is False
        assert join(c, "early", token).status_code == 200
    assert [p["external_id"] for p in store.participants()] == ["early"]
    assert client.post("/api/admin/recruitment", headers=ADMIN, json={"open": True}).status_code == 200
    assert join(client, "late").status_code == 200
    state = client.get("/api/admin/recruitment", headers=ADMIN).json()
    assert state["open"] and state["link"] == ("/join?PROLIFIC_PID={{%PROLIFIC_PID%}}&STUDY_ID={{%STUDY_ID%}}"
                                               "&SESSION_ID={{%SESSION_ID%}}")


def test_a_study_file_can_start_with_joining_closed(tmp_path, arm):
    store = Store(tmp_path / "study.sqlite")
    client = TestClient(make_app(store, arm, study_text(**{"open = true": "open = false"})))
    assert join(client, "x").status_code == 403
    client.post("/api/admin/recruitment", headers=ADMIN, json={"open": True})
    assert join(client, "x").status_code == 200
    store.close()


def test_two_tabs_joining_with_the_same_id_at_once_make_one_participant(tmp_path, arm):
    store = Store(tmp_path / "study.sqlite")
    ids = [f"5f{i:022x}" for i in range(6)]
    results, barrier = [], threading.Barrier(2 * len(ids))

    def tab(pid):
        with httpx.Client(base_url=url, timeout=30) as c:
            barrier.wait()
            reply = c.post(f"/api/join?PROLIFIC_PID={pid}&STUDY_ID=s&SESSION_ID=t")
            results.append((pid, reply.status_code, reply.json()))

    # twelve joins at once from one address: over the 10 a minute an address may make (the tabs race here, not that)
    text = study_text(**{"joins_per_minute_per_address = 10": "joins_per_minute_per_address = 20"})
    with running(make_app(store, arm, text)) as url:
        threads = [threading.Thread(target=tab, args=(pid,)) for pid in ids for _ in range(2)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
    assert len(results) == 2 * len(ids)
    for pid in ids:
        statuses = sorted(status for p, status, _ in results if p == pid)
        assert statuses == [200, 409], (pid, statuses)
    people = store.participants()
    assert sorted(p["external_id"] for p in people) == ids and len(people) == len(ids)
    store.close()


def test_orders_are_assigned_at_consent_so_refusals_and_no_shows_leave_them_balanced(site):
    client, store, protocol = site
    tokens = [join(client, f"person{i}").json()["token"] for i in range(9)]
    no_show = client.post("/api/admin/participants", headers=ADMIN).json()  # added by the experimenter, never comes
    assert no_show["order"] == []
    # 9 join: 2 decline, 1 never answers, 6 consent, in this order
    decisions = [(3, True), (1, False), (0, True), (8, True), (5, False), (2, True), (7, True), (4, True)]
    consented = []
    for i, agree in decisions:
        view = answer(client, tokens[i], "consent", {"agree": agree}).json()
        if agree:
            consented.append(i)
            assert view["kind"] == "demographics" and tuple(view["order"]) == protocol.order_for(len(consented) - 1)
        else:
            assert view["kind"] == "declined" and view["order"] == []
    orders = [tuple(session(client, tokens[i]).json()["order"]) for i in consented]
    assert sorted(orders) == sorted(protocol.orders())  # the six who consented have the six orders
    assert session(client, tokens[6]).json()["order"] == [] and session(client, no_show["token"]).json()["order"] == []
    # whoever consents next gets the seventh order: the first again
    assert answer(client, no_show["token"], "consent", {"agree": True}).json()["order"] == list(protocol.order_for(6))


def test_declining_consent_ends_the_session_with_the_no_consent_code(site):
    client, store, _ = site
    token = join(client, "nope").json()["token"]
    view = answer(client, token, "consent", {"agree": False}).json()
    assert view["kind"] == "declined" and view["ending"] == {"code": "N0CONSENT2", "platform": "Prolific",
                                                             "url": f"{LOOPBACK}/complete?cc=N0CONSENT2",
                                                             "after_seconds": 1.0}
    assert session(client, token).json()["kind"] == "declined"
    assert answer(client, token, "consent", {"agree": False}).status_code == 200  # the refusal, retried
    for step, body in [("consent", {"agree": True}), ("demographics", {"age": 30, "gender": "",
                                                                        "robot_experience": 2})]:
        reply = answer(client, token, step, body)
        assert reply.status_code == 409 and "declined" in reply.json()["detail"]
    assert store.rows() == [] and store.participants()[0]["consent"] == "declined"
    agreed = join(client, "yes").json()["token"]
    answer(client, agreed, "consent", {"agree": True})
    assert answer(client, agreed, "consent", {"agree": False}).status_code == 409  # too late to decline
    lab = client.post("/api/admin/participants", headers=ADMIN).json()["token"]
    view = answer(client, lab, "consent", {"agree": False}).json()
    assert view["kind"] == "declined" and "ending" not in view  # no platform to send them back to


def test_the_done_view_gives_the_completion_code_and_address(site):
    client, store, _ = site
    joined = join(client, "finisher").json()["token"]
    before = finish(client, joined, until="preference")
    assert "ending" not in before  # the code only once the study is finished
    done = finish(client, joined)
    assert done["ending"] == {"code": "C0MPLETE1", "url": f"{LOOPBACK}/complete?cc=C0MPLETE1", "after_seconds": 1.0,
                              "platform": "Prolific"}
    lab = client.post("/api/admin/participants", headers=ADMIN).json()["token"]
    assert "ending" not in finish(client, lab)  # a participant the experimenter added is not sent anywhere


def test_the_experimenter_sees_consent_and_drop_outs(site):
    client, store, _ = site
    tokens = {name: join(client, name).json()["token"] for name in ("gone", "recent", "waiting", "declined")}
    for name in ("gone", "recent"):
        answer(client, tokens[name], "consent", {"agree": True})
    answer(client, tokens["declined"], "consent", {"agree": False})
    with store.transaction() as db:  # "gone" answered 31 minutes ago, nothing since
        db.execute("UPDATE answers SET created = created - 31 * 60 WHERE participant = 1")
    assert client.get("/api/admin/recruitment").status_code == 401
    state = client.get("/api/admin/recruitment", headers=ADMIN).json()
    assert [d["participant"] for d in state["dropouts"]] == [1] and state["dropouts"][0]["idle_minutes"] >= 31
    assert state["placeholders"] == [] and state["dropout_after_minutes"] == 30
    consent = {p["external_id"]: p["consent"] for p in client.get("/api/admin/participants", headers=ADMIN).json()}
    assert consent == {"gone": "agreed", "recent": "agreed", "waiting": None, "declined": "declined"}


def test_the_export_carries_the_external_ids_and_consent(site, tmp_path):
    from asqrl.study.export import export

    client, store, _ = site
    answer(client, join(client, "5f0c3a9e1b2d4c6e8f0a1b2c", study="STUDY9", session="SESSION9").json()["token"],
           "consent", {"agree": True})
    answer(client, join(client, "declines", study="", session="").json()["token"], "consent", {"agree": False})
    client.post("/api/admin/participants", headers=ADMIN)
    export(store, tmp_path / "out")
    with open(tmp_path / "out" / "participants.csv") as f:
        people = list(csv.DictReader(f))
    assert [(p["external_id"], p["study_id"], p["session_id"], p["consent"], p["order"]) for p in people] == [
        ("5f0c3a9e1b2d4c6e8f0a1b2c", "STUDY9", "SESSION9", "agreed", "Unguided+Rollout+Explanation"),
        ("declines", "", "", "declined", ""), ("", "", "", "", "")]


def test_a_version_1_database_with_data_migrates_to_version_2(tmp_path, arm):
    path = tmp_path / "study.sqlite"
    protocol = parse_protocol(tomllib.loads(study_text()))
    db = sqlite3.connect(path)
    for statement in MIGRATIONS[1]:
        db.execute(statement)
    for number, order in ((1, protocol.order_for(0)), (2, protocol.order_for(1))):  # version 1: order when added
        db.execute("INSERT INTO participants VALUES (?, ?, ?, ?)", (number, f"token{number}", json.dumps(order),
                                                                     float(number)))
    db.execute("INSERT INTO answers VALUES (1, 'consent', 'consent', 0, '', '', 0, '{\"agree\": true}', 5.0)")
    db.execute("INSERT INTO answers VALUES (1, 'demographics', 'demographics', 0, '', '', 0, "
               "'{\"age\": 40, \"gender\": \"\", \"robot_experience\": 1}', 6.0)")
    db.execute("INSERT INTO meta VALUES ('protocol', 'the study file')")
    db.execute("PRAGMA user_version=1")
    db.commit()
    db.close()
    store = Store(path)
    assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION >= 2
    people = store.participants()
    assert [(p["token"], tuple(p["conditions"]), p["consent"], p["external_id"]) for p in people] == [
        ("token1", protocol.order_for(0), "agreed", None), ("token2", protocol.order_for(1), None, None)]
    assert store.person(1)["consent_time"] == 5.0 and [r["step"] for r in store.rows()] == ["consent", "demographics"]
    assert store.meta("protocol") == "the study file" and store.integrity() == "ok"
    backup = sqlite3.connect(tmp_path / "study.sqlite.v1.bak")
    assert backup.execute("PRAGMA user_version").fetchone()[0] == 1
    assert backup.execute("SELECT COUNT(*) FROM answers").fetchone()[0] == 2
    backup.close()
    client = TestClient(make_app(store, arm, study_text()))
    assert answer(client, "token2", "consent", {"agree": True}).json()["order"] == list(protocol.order_for(1))
    newcomer = join(client, "after-the-upgrade").json()["token"]  # the orders go on where version 1 left them
    assert answer(client, newcomer, "consent", {"agree": True}).json()["order"] == list(protocol.order_for(2))
    store.close()
    assert Store(path).participants()[2]["external_id"] == "after-the-upgrade"  # opens again: no second migration


def test_the_schema_refuses_a_second_participant_with_the_same_external_id(tmp_path):
    store = Store(tmp_path / "study.sqlite")
    store.join("same", "", "", "", True)
    with pytest.raises(sqlite3.IntegrityError):
        with store.transaction() as db:  # even a write that skipped Store.join's check
            db.execute("INSERT INTO participants (token, conditions, created, external_id) VALUES "
                       "('t', '[]', ?, 'same')", (time.time(),))
    assert len(store.participants()) == 1
    store.close()


@pytest.mark.slow
def test_in_chromium_joining_declining_finishing_and_the_experimenters_page(tmp_path, arm):
    """Join by the entry link, resume in the same browser, be refused in another, decline and land on the
    no-consent address; join again, finish and land on the completion address (a loopback server here); on the
    experimenter's page see the external IDs and consent, close joining, re-issue a link and open it elsewhere."""
    import http.server
    import os
    from pathlib import Path

    playwright = pytest.importorskip("playwright.sync_api")
    chromium = os.environ.get("ASQ_CHROMIUM", "/usr/bin/chromium")
    if not Path(chromium).exists():
        pytest.skip(f"no Chromium at {chromium}")

    arrived = []

    class Platform(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            arrived.append(self.path)
            body = b"<!doctype html><title>platform</title><p id='platform'>back on the platform</p>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    platform = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Platform)
    threading.Thread(target=platform.serve_forever, daemon=True).start()
    back = f"http://127.0.0.1:{platform.server_address[1]}"
    store = Store(tmp_path / "study.sqlite")
    try:
        with running(make_app(store, arm, study_text(loopback=back, short=True))) as url, \
                playwright.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=[
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
            mine, elsewhere = browser.new_context(), browser.new_context()
            errors = []
            page = mine.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            link = f"{url}/join?PROLIFIC_PID=5f0c3a9e1b2d4c6e8f0a1b2c&STUDY_ID=study1&SESSION_ID=session1"
            page.goto(link)
            page.wait_for_selector("#agree")
            kept = page.evaluate("JSON.parse(localStorage.getItem('asq-joined'))")
            assert list(kept) == ["5f0c3a9e1b2d4c6e8f0a1b2c"]  # the participant page, its token read and kept:
            assert page.url == f"{url}/"  # out of the address bar
            assert page.evaluate("sessionStorage.getItem('asq-participant')") == kept["5f0c3a9e1b2d4c6e8f0a1b2c"]
            again = mine.new_page()  # the entry link again in this browser: the same participant
            again.goto(link)
            again.wait_for_selector("#agree")
            assert again.url == page.url and len(store.participants()) == 1
            again.close()
            other = elsewhere.new_page()
            other.goto(link)
            other.wait_for_selector("#join-message")
            assert "Already joined elsewhere" in other.inner_text("#join-message")
            assert "private link" in other.inner_text("#join-message")
            page.click("#decline")
            page.click("#decline-confirm")
            assert page.inner_text("#ending-code") == "N0CONSENT2"
            page.wait_for_url(f"{back}/complete?cc=N0CONSENT2", timeout=10_000)
            assert page.inner_text("#platform") == "back on the platform"

            page.goto(f"{url}/join?PROLIFIC_PID=second&STUDY_ID=study1&SESSION_ID=session2")
            page.check("#agree")
            page.click("#next")
            page.wait_for_selector("#age")
            token = page.evaluate("sessionStorage.getItem('asq-participant')")
            with httpx.Client(base_url=url, timeout=30) as http:
                finish(http, token, until="preference")
            page.reload()
            page.check("input[name=preference][value=Explanation]")
            page.click("#next")
            assert page.inner_text("#ending-code") == "C0MPLETE1"
            page.wait_for_url(f"{back}/complete?cc=C0MPLETE1", timeout=10_000)
            assert [p for p in arrived if p != "/favicon.ico"] == ["/complete?cc=N0CONSENT2", "/complete?cc=C0MPLETE1"]

            admin = mine.new_page()
            admin.on("dialog", lambda dialog: dialog.accept())
            admin.goto(f"{url}/admin#token=admin-secret")
            admin.wait_for_selector("tr[data-participant='2'] td.consent")
            assert admin.inner_text("tr[data-participant='1'] td.external") == "5f0c3a9e1b2d4c6e8f0a1b2c"
            assert admin.inner_text("tr[data-participant='1'] td.consent") == "declined"
            assert admin.inner_text("tr[data-participant='2'] td.consent") == "consented"
            assert "/join?PROLIFIC_PID={{%PROLIFIC_PID%}}" in admin.inner_text("#entry-link")
            admin.click("#joining")
            admin.wait_for_selector("text=Joining is closed.")
            other.goto(f"{url}/join?PROLIFIC_PID=latecomer")
            other.wait_for_selector("#join-message")
            assert "Joining is closed" in other.inner_text("#join-message")
            third = store.add_participant()[1]  # consents, then loses their link: the experimenter re-issues it
            with httpx.Client(base_url=url, timeout=30) as http:
                http.post("/api/session", headers={"X-Token": third},
                          json={"step": "consent", "answer": {"agree": True}})
            admin.click("tr[data-participant='3'] button.reissue")
            fresh = admin.inner_text("#reissued-link")
            assert fresh.startswith(f"{url}/#token=") and third not in fresh
            other.goto(fresh)
            other.wait_for_selector("#age")  # their session, in the other browser
            assert not errors, errors
            browser.close()
    finally:
        platform.shutdown()
        store.close()
