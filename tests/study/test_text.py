"""Text the server cannot store is refused (a lone UTF-16 surrogate is a 422 naming the field, and nothing is
stored); no refusal echoes its input; a path's number out of range is a 422; every file is UTF-8 whatever the
locale; the export neutralises formulas behind invisible characters, cleans its file names, and survives a bad row
that an older server stored."""

import csv
import io
import os
import re
import subprocess
import sys
import unicodedata
import zipfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

import asqrl  # noqa: E402
from asqrl.cli import main  # noqa: E402
from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.export import FORMULA_STARTS, export, neutralised  # noqa: E402
from asqrl.study.protocol import Step, default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402

import tomllib  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
SURROGATE = "\\ud83d"  # as it comes in raw JSON: json.loads makes it a lone surrogate, which UTF-8 cannot encode
ORDER = ("Unguided", "Rollout", "Explanation")


def study_text() -> str:
    """The paper's protocol with Prolific recruitment, one task and one demonstration per condition."""
    text = default_protocol("prolific").replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
    for task in ("familiarisation", "human"):
        block = next(b for b in text.split("[[tasks]]") if f'name = "{task}"' in b)
        text = text.replace("[[tasks]]" + block, "")
    return text


@pytest.fixture(scope="module")
def env():
    return get_environment("franka", pairs=60)


@pytest.fixture
def site(tmp_path, env):
    """A TestClient that shows a 500 as a 500 (rather than raising it), and the store."""
    text = study_text()
    store = Store(tmp_path / "study.sqlite")
    app = create_app(parse_protocol(tomllib.loads(text)), store, env.arm, "admin-secret", text)
    yield TestClient(app, raise_server_exceptions=False), store
    store.close()


def raw_post(client, url, body: str, headers):
    """POST ``body`` as it is: the JSON escapes stay for the server's parser."""
    return client.post(url, content=body.encode("ascii"), headers={**headers, "Content-Type": "application/json"})


def new_participant(client):
    reply = client.post("/api/admin/participants", headers=ADMIN)
    assert reply.status_code == 200
    return reply.json()["participant"], {"X-Token": reply.json()["token"]}


def screen(client, headers):
    return client.get("/api/session", headers=headers).json()


def stored(store):
    """Everything a request may have written: answers, events, participants."""
    return store.rows(), store.events(), store.participants()


def app_routes():
    """Every HTTP route of the app's routers (the app includes them lazily)."""
    from fastapi.routing import APIRoute

    from asqrl.study.server import ROUTERS

    return [route for router in ROUTERS for route in router.routes if isinstance(route, APIRoute)]


def assert_refused(reply, *named):
    """A 422 whose detail is one line of text naming each of ``named``, with no echo of the input."""
    assert reply.status_code == 422, reply.text
    detail = reply.json()["detail"]
    assert isinstance(detail, str) and "\n" not in detail and len(detail) <= 1000, detail
    for name in named:
        assert name in detail, detail
    return detail


def test_a_lone_surrogate_anywhere_in_a_body_is_a_422_naming_it_and_nothing_is_stored(site, tmp_path):
    client, store = site
    number, h = new_participant(client)
    assert client.post("/api/session", headers=h, json={"step": "consent", "answer": {"agree": True}}).status_code \
        == 200
    before = stored(store)
    cases = [  # (url, raw body, headers, what the refusal names)
        ("/api/session", '{"step":"demographics","answer":{"age":30,"gender":"%s","robot_experience":3}}' % SURROGATE,
         h, "answer.gender"),
        ("/api/session", '{"step":"demographics","answer":{"age":30,"gender":"ok%s","robot_experience":3}}'
         % (SURROGATE * 2), h, "answer.gender"),
        ("/api/session", '{"step":"%s","answer":{}}' % SURROGATE, h, "step"),
        ("/api/session", '{"step":"demographics","answer":{"%s":1}}' % SURROGATE, h, "answer."),
        ("/api/session", '{"step":"demographics","answer":{"age":30,"gender":["a","%s"],"robot_experience":3}}'
         % SURROGATE, h, "answer.gender[1]"),
        ("/api/session", '{"step":"demographics","answer":{"a":1},"%s":1}' % SURROGATE, h, "\\ud83d"),
        (f"/api/admin/participants/{number}/demonstration", '{"step":"%s","t":[0],"q":[[0,0,0,0,0,0,0]]}'
         % SURROGATE, ADMIN, "step"),
        ("/api/admin/recruitment", '{"open":"%s"}' % SURROGATE, ADMIN, "open"),
        ("/api/arm/target", '{"target":"%s"}' % SURROGATE, h, "target"),
        ("/api/arm/preview", '{"target":"%s"}' % SURROGATE, h, "target"),
        ("/api/arm/counterfactual", '{"step":"%s"}' % SURROGATE, h, "step"),
        ("/api/arm/record", '{"action":"%s"}' % SURROGATE, h, "action"),
    ]
    for url, body, headers, named in cases:
        detail = assert_refused(raw_post(client, url, body, headers), named)
        assert "cannot be stored" in detail, (url, body, detail)
        detail.encode("utf-8")  # the reply itself is valid UTF-8: nothing of the input was echoed raw
    assert stored(store) == before  # nothing stored, not even an event
    assert screen(client, h)["kind"] == "demographics"
    # the same answer without the surrogate goes through, and the export is whole
    reply = client.post("/api/session", headers=h, json={"step": "demographics",
                                                           "answer": {"age": 30, "gender": "Frau ä ☕",
                                                                      "robot_experience": 3}})
    assert reply.status_code == 200, reply.text
    zipped = client.get("/api/admin/export", headers=ADMIN)
    assert zipped.status_code == 200
    with zipfile.ZipFile(io.BytesIO(zipped.content)) as archive:
        people = list(csv.DictReader(io.StringIO(archive.read("participants.csv").decode("utf-8"))))
    assert people[0]["gender"] == "Frau ä ☕"
    assert main(["study", "export", "--db", str(store.path), "--out", str(tmp_path / "out")]) == 0


def test_a_control_character_in_an_answer_is_a_422_naming_it_and_line_breaks_are_kept(site):
    """A NUL (``\\u0000`` in raw JSON) makes R's ``read.csv`` stop reading the export at it: refused, as other
    control characters are; tab and line breaks, which a free-text answer may hold, are stored."""
    client, store = site
    number, h = new_participant(client)
    assert client.post("/api/session", headers=h, json={"step": "consent", "answer": {"agree": True}}).status_code \
        == 200
    before = stored(store)
    for bad in ("\\u0000", "a\\u001bb", "\\u007f"):
        body = '{"step":"demographics","answer":{"age":30,"gender":"%s","robot_experience":3}}' % bad
        detail = assert_refused(raw_post(client, "/api/session", body, h), "answer.gender")
        assert "control character" in detail, detail
    assert stored(store) == before
    reply = client.post("/api/session", headers=h, json={"step": "demographics",
                                                           "answer": {"age": 30, "gender": "two\nlines\tand\r",
                                                                      "robot_experience": 3}})
    assert reply.status_code == 200, reply.text


def test_the_answer_check_refuses_a_surrogate_whoever_submits_it(site):
    """Not only over HTTP: the protocol's own check (:func:`check_answer`) refuses what cannot be stored, so an
    answer given to :class:`Study` directly is refused too, a demonstration's take id included."""
    from asqrl.errors import AsqError
    from asqrl.study.protocol import check_answer

    protocol = parse_protocol(tomllib.loads(study_text()))
    with pytest.raises(AsqError, match=r"demographics: gender holds a character that cannot be stored"):
        check_answer(protocol, Step("demographics"), {"age": 30, "gender": "\ud83d", "robot_experience": 3})
    with pytest.raises(AsqError, match=r"preference: reason holds"):
        check_answer(protocol, Step("preference"), {"preference": "Rollout", "reason": "fine\udfff"})
    with pytest.raises(AsqError, match=r"demonstration: take holds"):
        check_answer(protocol, Step("demonstration", 1, "Unguided", "laptop", 1), {"take": "\ud800"})
    client, store = site
    number, h = new_participant(client)
    study = client.app.state.study
    study.submit(number, (), "consent", {"agree": True})
    with pytest.raises(AsqError, match="gender"):
        study.submit(number, (), "demographics", {"age": 30, "gender": "\ud83d", "robot_experience": 3})
    assert [r["kind"] for r in store.rows()] == ["consent"]


def test_every_json_body_a_route_takes_is_checked_for_what_cannot_be_stored():
    """Each route's body model is one of :class:`Incoming`'s (so a new route cannot forget the check)."""
    from asqrl.study.routes.models import Incoming

    bodies = {route.path: field.field_info.annotation for route in app_routes()
              for field in route.dependant.body_params}
    assert {"/api/session", "/api/admin/recruitment", "/api/arm/record"} <= set(bodies)
    assert all(isinstance(model, type) and issubclass(model, Incoming) for model in bodies.values()), bodies


def test_a_refusal_is_one_line_naming_the_fields_and_never_echoes_the_input(site):
    client, store = site
    number, h = new_participant(client)
    # FastAPI's own handler gave a list that echoed the input: with a surrogate in it, a 500
    reply = raw_post(client, f"/api/admin/participants/{number}/demonstration",
                     '{"step":"%s","t":"x","q":[]}' % ("a" * 300 + SURROGATE), ADMIN)
    assert_refused(reply, "step")
    reply = raw_post(client, "/api/arm/record", '{"action":"dance","discard":"%s"}' % SURROGATE, h)
    assert_refused(reply, "discard")
    detail = assert_refused(client.post("/api/session", headers=h, json={"step": "x" * 300, "answer": {}}),
                            "step", "at most 200 characters")
    assert "xxxx" not in detail  # the input is not echoed
    assert_refused(client.post("/api/session", headers=h, json={"answer": {}}), "step", "required")
    assert_refused(client.post("/api/arm/record", headers=h, json={"action": "dance"}), "action", "pattern")
    assert_refused(raw_post(client, "/api/session", '{"step": "consent", "answer": ', h), "not valid JSON")
    assert_refused(client.post(f"/api/admin/participants/{number}/recording?kind=exe", content=b"x",
                               headers=ADMIN), "query kind")
    many = assert_refused(client.post("/api/session", headers=h, json={"a": 1, "b": 2, "c": 3, "d": 4}),
                          "step", "answer", "(and ")
    assert many.count(";") == 2
    assert store.rows() == []


def test_a_path_number_out_of_range_is_a_422_never_a_500(site):
    """Every route with a number in its path (found from the app, so a new one is checked too): SQLite holds
    integers up to 2**63 - 1, and a larger one was an OverflowError, a 500."""
    client, _ = site
    routes = [(route.path, sorted(route.methods)[0]) for route in app_routes()
              if any(p.field_info.annotation is int for p in route.dependant.path_params)]
    assert {path for path, _ in routes} == {"/api/admin/participants/{number}/link",
                                            "/api/admin/participants/{number}/demonstration",
                                            "/api/admin/participants/{number}/recording"}
    for path, method in routes:
        url = path.replace("{number}", "{}") + ("?kind=zip" if path.endswith("/recording") else "")
        body = {"json": {"step": "x", "t": [0], "q": [[0.0] * 7]}} if path.endswith("/demonstration") else \
            {"content": b"x"}
        for huge in (99999999999999999999999, 2 ** 63, -99999999999999999999, 0):
            reply = client.request(method, url.format(huge), headers=ADMIN, **body)
            assert_refused(reply, "path number")
        reply = client.request(method, url.format(2 ** 63 - 1), headers=ADMIN, **body)
        assert reply.status_code == 404 and "no participant" in reply.json()["detail"], (path, reply.text)


def an_old_database(path):
    """A database as the server before this change could leave it: lone surrogates in answers (JSON keeps
    them as escapes; SQLite itself refuses them in a text column, so no event can hold one), with a
    demonstration."""
    store = Store(path)
    store.set_meta("protocol", default_protocol())
    number, _ = store.add_participant(ORDER)
    store.record(number, Step("demographics"), {"age": 30, "gender": "\ud83d=1", "robot_experience": 2})
    store.record(number, Step("demonstration", 1, "Unguided", "laptop", 1),
                 {"t": [0.0, 1.0], "q": [[0.0] * 7, [0.1] * 7], "source": "browser", "target": "B",
                  "duration_s": 1.0, "features": {"laptop": 1.0}})
    store.record(number, Step("preference"), {"preference": "Rollout", "reason": "\udfff+1"})
    return store


def test_a_bad_row_stored_by_an_older_server_does_not_break_the_export(tmp_path, env):
    """It is written as its escape (``\\ud83d``), the rest exactly; neutralisation still sees the formula
    behind it."""
    store = an_old_database(tmp_path / "study.sqlite")
    export(store, tmp_path / "out")
    with open(tmp_path / "out" / "participants.csv", newline="", encoding="utf-8") as handle:
        person = next(csv.DictReader(handle))
    assert person["gender"] == "\\ud83d=1" and person["preference_reason"] == "\\udfff+1"
    assert main(["study", "export", "--db", str(store.path), "--out", str(tmp_path / "cli")]) == 0
    app = create_app(parse_protocol(tomllib.loads(default_protocol())), store, env.arm, "admin-secret")
    assert TestClient(app, raise_server_exceptions=False).get("/api/admin/export", headers=ADMIN).status_code == 200
    store.close()


LOCALE_SCRIPT = r'''
import locale, sys, tomllib
from pathlib import Path
assert locale.getpreferredencoding(False).lower().replace("-", "") not in ("utf8",), locale.getpreferredencoding()
from asqrl.files import atomic_write, read_mapping, write_rows
from asqrl.study.export import export
from asqrl.study.protocol import Step, default_protocol, load_protocol
from asqrl.study.store import Store

out = Path(sys.argv[1])
atomic_write(out / "plain.txt", lambda handle: handle.write("Tässe ☕\n"))
write_rows(out / "rows.csv", [{"name": "Tässe ☕"}])
(out / "study.toml").write_bytes(default_protocol().replace("Teaching a robot", "Tässe ☕: teaching a robot")
                                 .encode("utf-8"))
assert read_mapping(out / "study.toml", "study file")["study"]["title"].startswith("Tässe ☕")
assert load_protocol(out / "study.toml").title.startswith("Tässe ☕")
store = Store(out / "study.sqlite")
store.set_meta("protocol", (out / "study.toml").read_bytes().decode("utf-8"))
number, _ = store.add_participant(("Unguided", "Rollout", "Explanation"))
store.record(number, Step("demographics"), {"age": 30, "gender": "Frau ä ☕", "robot_experience": 2})
export(store, out / "export")
store.close()
'''


def test_every_file_is_utf_8_whatever_the_locale(tmp_path):
    """Under ``LC_ALL=C`` with Python's UTF-8 mode and locale coercion off (a server's bare environment), the
    locale's encoding is ASCII: a file opened without ``encoding=`` could not hold ``ä``."""
    environ = {k: v for k, v in os.environ.items() if not k.startswith(("LC_", "LANG", "PYTHONIOENCODING",
                                                                          "PYTHONUTF8"))}
    environ.update(LC_ALL="C", PYTHONUTF8="0", PYTHONCOERCECLOCALE="0",
                   PYTHONPATH=os.pathsep.join([str(Path(asqrl.__file__).parents[1]), environ.get("PYTHONPATH", "")]))
    script = tmp_path / "script.py"
    script.write_bytes(LOCALE_SCRIPT.encode("utf-8"))  # Python reads its source as UTF-8; argv would be ASCII
    done = subprocess.run([sys.executable, str(script), str(tmp_path)], env=environ, capture_output=True,
                          text=True, encoding="utf-8", errors="replace", timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (tmp_path / "plain.txt").read_bytes() == "Tässe ☕\n".encode("utf-8")
    assert (tmp_path / "rows.csv").read_bytes() == "name\nTässe ☕\n".encode("utf-8")
    with open(tmp_path / "export" / "participants.csv", newline="", encoding="utf-8") as handle:
        assert next(csv.DictReader(handle))["gender"] == "Frau ä ☕"
    assert "Tässe ☕" in (tmp_path / "export" / "study.toml").read_text(encoding="utf-8")


INVISIBLE = [" ", "\t", "\x00", "\ufeff", "\u200b", "\u200c", "\u200d", "\u2060", "\u00a0", "\u3000", "\u00ad",
             "\u200e", "\u202e", "\n", "\u3164", "\u2800", "\u034f", "\u17b4"]


def test_a_formula_behind_whitespace_or_invisible_characters_is_neutralised():
    for lead in INVISIBLE:
        for start in "=+-@":
            text = lead + start + 'HYPERLINK("http://x","y")'
            assert neutralised(text) == "'" + text, repr(text)
            assert neutralised(lead * 3 + start + "1") == "'" + lead * 3 + start + "1", repr(lead)
    for text in ("female", " female", "\u200bnon-binary", "a=b", "", " ", "\ufeff", "x-1", "é=1"):
        assert neutralised(text) == text, repr(text)
    for wide in "\uff1d\uff0b\uff0d\uff20":  # the fullwidth = + - @, which NFKC folds to the formula's own
        for lead in ("", " ", "\u200b"):
            assert neutralised(lead + wide + "1+1") == "'" + lead + wide + "1+1", repr(lead + wide)


@settings(max_examples=300, deadline=None)
@given(lead=st.lists(st.sampled_from(INVISIBLE), max_size=4).map("".join),
       start=st.sampled_from("=+-@"), rest=st.text(max_size=20))
def test_neutralising_any_formula_after_invisible_characters_is_one_quote_in_front(lead, start, rest):
    text = lead + start + rest
    assert neutralised(text) == "'" + text


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=30))
def test_neutralised_text_is_the_original_or_it_with_one_quote_in_front(text):
    out = neutralised(text)
    assert out == text or out == "'" + text
    visible = text[:1] and unicodedata.category(text[0])[0] in "LNPS" and text[0] not in INVISIBLE
    if visible and not text.startswith(FORMULA_STARTS):  # a cell that starts with what anyone sees is as typed
        assert out == text


def test_the_export_neutralises_typed_formulas_behind_invisible_characters(tmp_path):
    store = Store(tmp_path / "study.sqlite")
    store.set_meta("protocol", default_protocol())
    reasons = [" =1+1", "\ufeff@SUM(A1)", "\u200b-2+3", "\x00=cmd", "\u00a0+1", "fine"]
    for reason in reasons:
        number, _ = store.add_participant(ORDER)
        store.record(number, Step("demographics"), {"age": 30, "gender": "\u2060=1", "robot_experience": 2})
        store.record(number, Step("preference"), {"preference": "Rollout", "reason": reason})
    export(store, tmp_path / "out")
    with open(tmp_path / "out" / "participants.csv", newline="", encoding="utf-8") as handle:
        people = list(csv.DictReader(handle))
    assert [p["preference_reason"] for p in people] == ["'" + r for r in reasons[:-1]] + ["fine"]
    assert {p["gender"] for p in people} == {"'\u2060=1"}
    store.close()


HOSTILE = ["../../escaped", "a/b", "a\\b", "..", ".hidden", "new\nline", "nul\x00", "Laptop", "laptop", "x" * 300,
           "Tässe ☕", "", "a b", "/etc/passwd"]
SAFE = re.compile(r"[A-Za-z0-9_]([A-Za-z0-9._-]*[A-Za-z0-9_])?")


def test_export_file_names_from_hostile_condition_and_task_names_are_safe_and_distinct(tmp_path):
    store = Store(tmp_path / "study.sqlite")
    store.set_meta("protocol", default_protocol())
    number, _ = store.add_participant(ORDER)
    t, q = [0.0, 1.0], [[0.0] * 7, [0.1] * 7]
    for i, name in enumerate(HOSTILE):
        for condition, task in ((name, "laptop"), ("Unguided", name)):
            store.record(number, Step("demonstration", 1 + i % 3, condition, task, i + 1),
                         {"t": t, "q": q, "source": "browser", "target": "B", "duration_s": 1.0,
                          "features": {"laptop": 1.0}})
    export(store, tmp_path / "out")
    with open(tmp_path / "out" / "demonstrations.csv", newline="", encoding="utf-8") as handle:
        demos = list(csv.DictReader(handle))
    assert len(demos) == 2 * len(HOSTILE)
    files = [d["trajectory"] for d in demos]
    assert len({f.casefold() for f in files}) == len(files)  # distinct even where case does not count
    written = sorted(p.relative_to(tmp_path / "out").as_posix() for p in (tmp_path / "out").rglob("*.csv")
                     if p.parent.name == "trajectories")
    assert written == sorted(files)  # each file where its row says, and nowhere else (nothing escaped the folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "study.sqlite", "study.sqlite-shm",
                                                          "study.sqlite-wal"]
    for name in files:
        base = name.removeprefix("trajectories/")
        assert SAFE.fullmatch(base) and ".." not in base and len(base) < 150, name
    assert f"p{number}_1_Unguided_" in "".join(files)  # a name that is safe already is kept
    store.close()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.text(max_size=60), max_size=8, unique=True))
def test_file_names_are_safe_bounded_and_distinct_for_any_names(names):
    from asqrl.study.export import MAX_NAME, file_names

    parts = file_names(names)
    assert set(parts) == set(names)
    assert len({p.casefold() for p in parts.values()}) == len(names)
    for name, part in parts.items():
        assert SAFE.fullmatch(part) and ".." not in part and len(part) <= MAX_NAME + 11, (name, part)
    safe = all(SAFE.fullmatch(n) and ".." not in n and len(n) <= MAX_NAME for n in names)
    if safe and len({n.casefold() for n in names}) == len(names):  # names that are safe already are kept
        assert parts == {n: n for n in names}


def test_the_join_query_cannot_carry_what_cannot_be_stored(site):
    """A query's percent-escapes of a lone surrogate (``%ED%A0%BD``) are decoded with replacement characters,
    and the entry link's format refuses them: a 422, no participant."""
    client, store = site
    reply = client.post("/api/join?PROLIFIC_PID=%ED%A0%BD&STUDY_ID=s&SESSION_ID=x")
    assert_refused(reply, "PROLIFIC_PID")
    assert store.participants() == []

