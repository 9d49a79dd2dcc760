"""The server's routers: every route is in /openapi.json, each JSON endpoint with its response model's schema."""

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.routing import APIRoute  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from starlette.routing import WebSocketRoute  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.protocol import default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import ROUTERS, create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402

import tomllib  # noqa: E402

#: the routes that are not part of the JSON API: pages, static files and the 3D view's client page
PAGES = {"/", "/favicon.ico", "/admin", "/static/{name}", "/join", "/arm/{key}/",
         "/information-sheet"}
#: the JSON API, every endpoint (a route lost in a refactor fails here)
API = {("/api/ready", "get"), ("/api/session", "get"), ("/api/session", "post"), ("/api/arm", "post"),
       ("/api/arm/record", "post"), ("/api/arm/target", "post"), ("/api/arm/preview", "post"), ("/api/arm/take", "get"), ("/api/arm/play", "post"),
       ("/api/arm/view", "post"), ("/api/arm/counterfactual", "post"), ("/api/admin/participants", "post"),
       ("/api/admin/participants", "get"),
       ("/api/admin/participants/{number}/recording", "post"), ("/api/admin/participants/{number}/demonstration",
                                                                 "post"),
       ("/api/admin/participants/{number}/link", "post"), ("/api/admin/rollout/{task}", "get"),
       ("/api/admin/export", "get"), ("/api/admin/study", "get"), ("/api/join", "get"), ("/api/join", "post"),
       ("/api/admin/recruitment", "get"), ("/api/admin/recruitment", "post")}
#: the endpoints that return a file, and its media types
FILES = {"/api/admin/export": {"application/zip"},
         "/api/admin/rollout/{task}": {"text/csv", "application/json", "application/octet-stream"}}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("routes") / "study.sqlite")
    yield create_app(parse_protocol(tomllib.loads(default_protocol())), store, get_environment("franka", pairs=60).arm,
                     "admin-secret", default_protocol())
    store.close()


def test_openapi_lists_every_route_with_what_it_returns(app):
    schema = TestClient(app).get("/openapi.json").json()
    components = schema["components"]["schemas"]
    routes = [r for router in ROUTERS for r in router.routes if isinstance(r, APIRoute)]  # what the app includes
    assert {r.path for r in routes if not r.include_in_schema} == PAGES
    api = [(r.path, method.lower()) for r in routes if r.include_in_schema for method in r.methods]
    assert len(api) == len(API) and set(api) == API
    assert {(p, m) for p, ops in schema["paths"].items() for m in ops} == set(api)  # every route, nothing else
    for path, method in api:
        ok = schema["paths"][path][method]["responses"]["200"]
        content = ok["content"]
        if path in FILES:
            assert set(content) == FILES[path], path
            assert all(c["schema"] == {"type": "string", "format": "binary"} for c in content.values()), path
            continue
        assert set(content) == {"application/json"}, path
        body = content["application/json"]["schema"]
        ref = body.get("$ref") or body.get("items", {}).get("$ref")
        assert ref, f"{method.upper()} {path} documents no response model"
        assert components[ref.rsplit("/", 1)[1]]["properties"], path
    for path, method in api:  # who may ask: the token each role needs is a documented header
        headers = {p["name"] for p in schema["paths"][path][method].get("parameters", []) if p["in"] == "header"}
        if path.startswith("/api/admin/"):
            assert "x-admin-token" in headers and "401" in schema["paths"][path][method]["responses"], path
        elif path.startswith(("/api/session", "/api/arm")):
            assert "x-token" in headers and {"401", "503"} <= set(schema["paths"][path][method]["responses"]), path
    sockets = [r for router in ROUTERS for r in router.routes if isinstance(r, WebSocketRoute)]
    assert [r.path for r in sockets] == ["/arm/{key}"]


def test_a_screen_keeps_the_fields_of_its_kind_and_a_reply_only_what_the_route_returned(app):
    client = TestClient(app)
    app.state.study.prepare()
    admin = {"X-Admin-Token": "admin-secret"}
    token = client.post("/api/admin/participants", headers=admin).json()["token"]
    screen = client.get("/api/session", headers={"X-Token": token}).json()
    assert list(screen)[:5] == ["participant", "step", "steps", "order", "kind"]
    assert screen["kind"] == "consent" and screen["key"] and screen["text"]  # beyond the declared fields
    number, order = app.state.study.store.participant_by_token(token)
    assert screen == app.state.study.view(number, order)  # the model passes the screen on as the session made it
    recruitment = client.get("/api/admin/recruitment", headers=admin).json()
    assert recruitment["configured"] is False and "link" not in recruitment and "platform" not in recruitment
    assert client.get("/api/ready").json() == {"ready": True, "rollout_tasks": 0, "error": None}


def test_show_me_plays_the_current_visual_screens_pair_and_refuses_what_does_not_fit(tmp_path, monkeypatch):
    """POST /api/arm/counterfactual: the participant's token, the current screen's key, a Visual screen with a
    pair; then the pair plays on the arm and is recorded as shown (explanations.csv)."""
    import time

    from study_helpers import reaching

    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import TLX_SCALES

    monkeypatch.setattr("asqrl.study.arm.playback.PAIR_SECONDS", 0.5)
    text = default_protocol(conditions=["unguided", "visual"]).replace("demonstrations_per_task = 3",
                                                                      "demonstrations_per_task = 1")
    env = get_environment("franka", pairs=60)
    view = ArmView(env.arm)
    store = Store(tmp_path / "study.sqlite")
    try:
        app = create_app(parse_protocol(tomllib.loads(text)), store, env.arm, "admin-secret", text, env, view)
        app.state.study.prepare()
        client = TestClient(app)
        number, token = store.add_participant()
        h = {"X-Token": token}
        answers = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 3},
                   "target": {"target": "C"}, "emphasis": {"emphasised": []}, "tlx": {s: 50 for s in TLX_SCALES}}
        refused_elsewhere = False
        while True:
            screen = client.get("/api/session", headers=h).json()
            if screen["kind"] == "request" and screen["condition"] == "Visual":
                break
            if screen["kind"] == "request":  # Unguided: no explanation, nothing to show
                reply = client.post("/api/arm/counterfactual", headers=h, json={"step": screen["key"]})
                assert reply.status_code == 409 and "Visual" in reply.json()["detail"]
                refused_elsewhere = True
            if screen["kind"] == "demonstration":
                t, q = reaching(env, screen["target"])
                client.post(f"/api/admin/participants/{number}/demonstration", headers={"X-Admin-Token": "admin-secret"},
                            json={"step": screen["key"], "t": t, "q": q})
                continue
            assert client.post("/api/session", headers=h, json={"step": screen["key"], "answer": answers.get(
                screen["kind"], {})}).status_code == 200
        assert screen["visual"]["pair"] and (refused_elsewhere or screen["position"] == 1)
        assert client.post("/api/arm/counterfactual", json={"step": screen["key"]}).status_code == 401
        for body in ({}, {"step": screen["key"], "extra": 1}, {"step": 3}):
            assert client.post("/api/arm/counterfactual", headers=h, json=body).status_code == 422, body
        reply = client.post("/api/arm/counterfactual", headers=h, json={"step": "1/Visual/laptop/target"})
        assert reply.status_code == 409 and "not the current one" in reply.json()["detail"]
        client.post("/api/arm", headers=h)  # the page opens the arm: the explanation is drawn for it
        assert view.session(number).visual == screen["visual"]
        reply = client.post("/api/arm/counterfactual", headers=h, json={"step": screen["key"]})
        assert reply.status_code == 200 and reply.json()["playing"]
        again = client.post("/api/arm/counterfactual", headers=h, json={"step": screen["key"]})
        assert again.status_code == 409 and "already" in again.json()["detail"]
        deadline = time.monotonic() + 20
        while view.state(number)["playing"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not view.state(number)["playing"]
        shown = [e for e in store.events() if e["event"] == "explanation counterfactual"]
        assert len(shown) == 1 and shown[0]["detail"] == screen["visual"]["pair"]["sentence"]
    finally:
        view.close()
        store.close()
