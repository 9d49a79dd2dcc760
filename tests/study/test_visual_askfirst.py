"""The two conditions of issue 24 in a running study: Ask-first's question and the steps that depend on its
answer, Visual's 3D explanation on the task's screens, neither reaching a condition that must not name the
feature, every explanation shown and every answer recorded and exported."""

import csv
import json

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402
from study_helpers import reaching, task_name  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.errors import AsqError  # noqa: E402
from asqrl.study import session as session_module  # noqa: E402
from asqrl.study.export import export  # noqa: E402
from asqrl.study.protocol import TLX_SCALES, default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import create_app  # noqa: E402
from asqrl.study.session import Conflict, Study  # noqa: E402
from asqrl.study.store import Store  # noqa: E402

import tomllib  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
FIVE = ("unguided", "rollout", "explanation", "visual", "askfirst")
TEXT = default_protocol(conditions=FIVE)


@pytest.fixture(scope="module")
def env():
    return get_environment("franka", pairs=60)


@pytest.fixture
def study(tmp_path, env, monkeypatch):
    """A five-condition study whose visual explanation is a stand-in naming the task's feature (so that a leak
    of it into another condition's screen shows)."""
    words = {f.name: f.description for f in env.arm.features}
    calls = []

    def payload(env_, pool, theta, feature):
        calls.append(feature)
        return {"feature": feature, "label": words[feature], "trace": {"points": [[0, 0, 0]], "values": [1.0],
                                                                        "low": 0, "high": 1}}

    monkeypatch.setattr(session_module, "explanation_payload", payload)
    protocol = parse_protocol(tomllib.loads(TEXT))
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", TEXT, env)
    app.state.study.prepare()
    assert sorted(calls) == sorted(t.underspecified for t in protocol.tasks)  # before anyone is served, once each
    yield TestClient(app), app, store, protocol, words
    store.close()


def answer_for(view, no_to=()):
    return {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 3},
            "target": {"target": "C"}, "emphasis": {"emphasised": ["laptop"]}, "tlx": {s: 50 for s in TLX_SCALES},
            "ask": {"matters": task_name(view) not in no_to},
            "preference": {"preference": "Visual", "reason": ""}}.get(view["kind"], {})


def walk(client, token, env, no_to=(), stop_after=None) -> list[dict]:
    """Every screen of one participant's session, each fetched as the page does (GET: the screen is logged)."""
    h = {"X-Token": token}
    screens = []
    while True:
        view = client.get("/api/session", headers=h).json()
        if view["kind"] == "done":
            return screens
        screens.append(view)
        if view["kind"] == "demonstration":
            t, q = reaching(env, view["target"])
            reply = client.post(f"/api/admin/participants/{view['participant']}/demonstration", headers=ADMIN,
                                json={"step": view["key"], "t": t, "q": q})
        else:
            reply = client.post("/api/session", headers=h, json={"step": view["key"], "answer": answer_for(view,
                                                                                                        no_to)})
        assert reply.status_code == 200, reply.json()
        if stop_after is not None and view["key"] == stop_after:
            return screens


def test_five_conditions_end_to_end_without_leaks(study, env, tmp_path):
    client, app, store, protocol, words = study
    token = client.post("/api/admin/participants", headers=ADMIN).json()["token"]
    screens = walk(client, token, env, no_to=("laptop",))
    tasks = {t.name: t.underspecified for t in protocol.tasks}
    # progress: one step after another, the number of steps falling by the six skipped after the "no"
    assert [s["step"] for s in screens] == list(range(len(screens)))
    totals = [s["steps"] for s in screens]
    full = 2 + 5 * (1 + 3 * 6 + 1) + 3 + 1
    assert totals[0] == full and totals[-1] == full - 6 and all(a >= b for a, b in zip(totals, totals[1:]))
    assert len(screens) == full - 6
    asks = [s for s in screens if s["kind"] == "ask"]
    assert [task_name(s) for s in asks] == [t.name for t in protocol.tasks]
    for s in asks:
        expected = f"Does {words[tasks[task_name(s)]]} matter for this task?"
        assert s["question"] == expected and s["said"] == expected and s["condition"] == "Ask-first"
    laptop = [s["kind"] for s in screens if s["condition"] == "Ask-first" and task_name(s) == "laptop"]
    assert laptop == ["ask"]  # "no": the task ends at its question
    human = [s["kind"] for s in screens if s["condition"] == "Ask-first" and task_name(s) == "human"]
    assert human == ["ask", "request", "target", "demonstration", "demonstration", "demonstration", "emphasis"]
    for s in screens:
        feature = tasks.get(task_name(s), "")
        if s.get("condition") in ("Unguided", "Rollout"):
            assert "visual" not in s and "question" not in s
            if s["kind"] != "emphasis":  # the emphasis question lists every feature alike
                assert not feature or words[feature] not in json.dumps(s), s["key"]
        elif s.get("condition") == "Visual" and s["kind"] in ("request", "target", "demonstration"):
            assert s["visual"]["feature"] == feature and s["visual"]["label"] == words[feature]
        else:
            assert "visual" not in s
        if s["kind"] == "demonstration" and s["condition"] in ("Explanation", "Visual", "Ask-first"):
            assert words[feature] in s["said"]  # the robot's words stay beside the arm
    # every explanation shown is an event; the page reports "Show me" played
    study_ = app.state.study
    out = export(store, tmp_path / "out")
    with open(tmp_path / "out" / "explanations.csv", newline="") as handle:
        shown = list(csv.DictReader(handle))
    assert {r["condition"] for r in shown} == {"Explanation", "Visual", "Ask-first"}
    traces = [r for r in shown if r["what"] == "trace"]
    assert {r["condition"] for r in traces} == {"Visual"} and len(traces) == 3 * (2 + 3)  # request, target, 3 demos
    texts = [r for r in shown if r["what"] == "text" and r["condition"] == "Explanation"]
    assert len(texts) == 3 * 4 and all(words[tasks[r["task"]]] in r["detail"] for r in texts)  # request, 3 demos
    assert {r["task"] for r in shown if r["condition"] == "Ask-first"} == {"familiarisation", "human"}
    with open(tmp_path / "out" / "answers.csv", newline="") as handle:
        answers = list(csv.DictReader(handle))
    assert [(r["task"], r["feature"], r["matters"]) for r in answers] == [
        ("familiarisation", "coffee", "yes"), ("human", "human", "yes"), ("laptop", "laptop", "no")]
    assert all(r["condition"] == "Ask-first" and r["time"].endswith("Z") for r in answers)
    assert out["answers"] == 3 and out["explanations"] == len(shown)
    with pytest.raises(AsqError, match="what must be one of text, trace, counterfactual"):
        study_.shown(1, "hologram")


def test_a_resumed_session_has_the_steps_its_answers_made(study, env):
    client, app, store, protocol, words = study
    token = client.post("/api/admin/participants", headers=ADMIN).json()["token"]
    h = {"X-Token": token}
    # consent first, so the order is known, then walk to this participant's Ask-first laptop question
    order = None
    while True:
        view = client.get("/api/session", headers=h).json()
        order = view["order"] or order
        if view["kind"] == "ask" and task_name(view) == "laptop":
            break
        walk(client, token, env, stop_after=view["key"])
    before = view["steps"]
    reply = client.post("/api/session", headers=h, json={"step": view["key"], "answer": {"matters": False}}).json()
    assert reply["steps"] == before - 6 and reply["step"] == view["step"] + 1
    assert reply["kind"] in ("tlx", "ask", "introduction")
    again = client.post("/api/session", headers=h, json={"step": view["key"], "answer": {"matters": False}})
    assert again.status_code == 200 and again.json()["key"] == reply["key"]  # a retry, acknowledged
    other = client.post("/api/session", headers=h, json={"step": view["key"], "answer": {"matters": True}})
    assert other.status_code == 409  # answered: it cannot be changed
    # a fresh server over the same database computes the same steps (no environment needed for that)
    resumed = Study(protocol, store, app.state.study.arm).view(reply["participant"], tuple(reply["order"]))
    assert (resumed["key"], resumed["step"], resumed["steps"]) == (reply["key"], reply["step"], reply["steps"])


def test_show_me_is_recorded_only_where_it_is_shown(study, env):
    client, app, store, protocol, words = study
    s = app.state.study
    token = client.post("/api/admin/participants", headers=ADMIN).json()["token"]
    h = {"X-Token": token}
    seen = set()
    while len(seen) < 2:
        view = client.get("/api/session", headers=h).json()
        if view["kind"] == "request" and view["condition"] in ("Visual", "Unguided") and view["condition"] not in seen:
            seen.add(view["condition"])
            if view["condition"] == "Visual":
                s.shown(view["participant"], "counterfactual", "matters, then ignored")
            else:
                for what in ("counterfactual", "trace", "text"):
                    with pytest.raises(Conflict, match=f"no {what} is shown on this screen"):
                        s.shown(view["participant"], what, "")
        walk(client, token, env, stop_after=view["key"])
    played = [e for e in store.events() if e["event"] == "explanation counterfactual"]
    assert len(played) == 1 and played[0]["condition"] == "Visual" and played[0]["detail"] == "matters, then ignored"


def test_the_visual_view_carries_the_explanations_3d_data(tmp_path, env):
    """Without a stand-in: the core's explanation of the task's feature under its served reward."""
    text = default_protocol(conditions=("visual", "unguided"))
    protocol = parse_protocol(tomllib.loads(text))
    store = Store(tmp_path / "study.sqlite")
    study = Study(protocol, store, env.arm, env)
    study.prepare()
    assert study.ready and set(study._visuals) == {t.name for t in protocol.tasks}
    for task in protocol.tasks:
        shown = study.visual(task.name)
        json.dumps(shown)  # JSON-able, as the view sends it
        assert shown["feature"] == task.underspecified and shown["region"]["feature"] == task.underspecified
        trace = shown["trace"]
        assert len(trace["points"]) == len(trace["values"]) and all(len(p) == 3 for p in trace["points"])
        assert trace["low"] - 1e-6 <= min(trace["values"]) and max(trace["values"]) <= trace["high"] + 1e-6
        served = study.served(task.name)
        pool = study._pool
        assert trace["row"] == int(pool.indices("test")[(pool.phi("test") @ served.theta).argmax()])
        assert shown["pair"]["matters"]["row"] != shown["pair"]["ignored"]["row"]
    store.close()
