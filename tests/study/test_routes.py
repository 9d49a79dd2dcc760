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
PAGES = {"/", "/favicon.ico", "/admin", "/static/{name}", "/join", "/arm/{key}/"}
#: the JSON API, every endpoint (a route lost in a refactor fails here)
API = {("/api/ready", "get"), ("/api/session", "get"), ("/api/session", "post"), ("/api/arm", "post"),
       ("/api/arm/record", "post"), ("/api/arm/target", "post"), ("/api/arm/take", "get"), ("/api/arm/play", "post"),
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
