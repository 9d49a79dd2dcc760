"""The conditions stay what the paper says: under Unguided and Rollout no text on any screen singles out the
task's underspecified feature; under Explanation the robot's sentence names it, on its request and beside the
arm while demonstrating."""

import json
import re

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402
from study_helpers import reaching, task_name  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.study.protocol import TLX_SCALES, default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402

import tomllib  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
#: the fields of a screen the page shows as text (the rest are step keys, names for the code, trajectories)
SHOWN = ("text", "instructions", "condition", "task_label", "said", "before_rollout", "target")
#: lists the page shows whole, each naming every feature alike (the objectives, the emphasis question)
ALIKE = ("objectives", "features")


def shown_text(view: dict) -> str:
    parts = [str(view[k]) for k in SHOWN if view.get(k)]
    parts += [str(item) for k in ALIKE for item in view.get(k) or []]
    return "\n".join(parts)


def walk(client, token, env) -> list[dict]:
    """Every screen of one participant's session, answered as a participant would."""
    h = {"X-Token": token}
    view = client.get("/api/session", headers=h).json()
    screens = []
    while view["kind"] != "done":
        screens.append(view)
        if view["kind"] == "demonstration":
            t, q = reaching(env, view["target"])
            reply = client.post(f"/api/admin/participants/{view['participant']}/demonstration", headers=ADMIN,
                                json={"step": view["key"], "t": t, "q": q})
        else:
            body = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 3},
                    "target": {"target": "C"}, "emphasis": {"emphasised": ["laptop"]},
                    "tlx": {s: 50 for s in TLX_SCALES},
                    "preference": {"preference": "Explanation", "reason": ""}}.get(view["kind"], {})
            reply = client.post("/api/session", headers=h, json={"step": view["key"], "answer": body})
        assert reply.status_code == 200, reply.json()
        view = reply.json()
    return screens


def test_only_explanation_names_the_tasks_feature_on_any_screen(tmp_path):
    protocol = parse_protocol(tomllib.loads(default_protocol()))
    env = get_environment("franka", pairs=60)
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env)
    app.state.study.prepare()
    client = TestClient(app)
    token = client.post("/api/admin/participants", headers=ADMIN).json()["token"]
    screens = walk(client, token, env)
    store.close()
    words = {f.name: f.description for f in env.arm.features}
    tasks = {t.name: t.underspecified for t in protocol.tasks}
    studied = [t.name for t in protocol.tasks if not t.practice]
    assert len(studied) == 2 and {s["condition"] for s in screens if s.get("condition")} == set(
        protocol.condition_names)
    checked = 0
    for condition in protocol.condition_names:
        by_task = {task: [s for s in screens if s.get("condition") == condition and task_name(s) == task]
                   for task in studied}
        assert len({len(v) for v in by_task.values()}) == 1  # the same screens for every task
        for pair in zip(*by_task.values()):  # the same screen, for each task
            kinds = {s["kind"] for s in pair}
            assert len(kinds) == 1
            kind = kinds.pop()
            for s in pair:
                feature = tasks[task_name(s)]
                text = shown_text(s)
                assert feature not in s["task_label"] and words[feature] not in s["task_label"]
                names_it = words[feature] in text.replace("\n".join(s.get("objectives") or []), "")
                if condition == "Explanation" and kind in ("request", "demonstration"):
                    assert names_it, (condition, kind, text)  # the robot says what it is unsure of
                else:
                    # nothing but the lists that name every feature alike mentions it
                    alone = "\n".join(str(s[k]) for k in SHOWN if s.get(k))
                    assert words[feature] not in alone and f" {feature} " not in f" {alone} ", (condition, kind,
                                                                                                  alone)
                checked += 1
            if condition != "Explanation":  # Unguided and Rollout: every task's screen reads the same
                texts = {shown_text({**s, "task_label": "", "target": ""}) for s in pair}
                assert len(texts) == 1, (condition, kind, texts)
    assert checked == 3 * 2 * (3 + protocol.demonstrations_per_task)  # request, target, demonstrations, emphasis
    # nor does the session's JSON, field names and step keys included (what developer tools show): a screen of a
    # task names neither the task nor its feature, under a condition that must not name it
    hidden = 0
    for s in screens:
        if not task_name(s) or protocol.condition(s["condition"]).names_feature:
            continue
        feature = tasks[task_name(s)]
        # the emphasis lists every feature; the study's title (the experimenter's words, the same on every screen:
        # the default names the practice's mug of coffee) says nothing of which task a screen is
        whole = json.dumps({k: v for k, v in s.items() if k not in ("features", "title")})
        for word in {task_name(s), feature, words[feature]}:
            assert not re.search(rf"\b{re.escape(word)}\b", whole), (word, whole[:300])
        hidden += 1
    assert hidden == 2 * 3 * (3 + protocol.demonstrations_per_task)  # Unguided, Rollout; every task, practice too
