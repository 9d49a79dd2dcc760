"""The study's real-arm paths and the arm in the browser, without a browser: bag uploads, the watched folder,
rollout files for the lab's controller, the zipped export, the 3D view's takes, and who may reach them."""

import io
import json
import time
import zipfile

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("rosbags")
from fastapi.testclient import TestClient  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from study_helpers import key_of  # noqa: E402
from test_recordings import motion, write_bag  # noqa: E402

from asqrl.envs import get_environment  # noqa: E402
from asqrl.rollout import read_trajectory  # noqa: E402
from asqrl.study.arm.recording import SAMPLE_RATE  # noqa: E402
from asqrl.study.protocol import default_protocol, parse_protocol  # noqa: E402
from asqrl.study.server import MAX_UPLOAD, create_app  # noqa: E402
from asqrl.study.store import Store  # noqa: E402
from asqrl.study.watch import BagWatcher  # noqa: E402

import tomllib  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}
REAL = default_protocol().replace('arm = "simulated"', 'arm = "real"')


@pytest.fixture(scope="module")
def env():
    return get_environment("franka", pairs=60)


@pytest.fixture
def real(tmp_path, env):
    protocol = parse_protocol(tomllib.loads(REAL))
    assert protocol.arm == "real"
    store = Store(tmp_path / "study.sqlite")
    app = create_app(protocol, store, env.arm, "admin-secret", REAL, env)
    app.state.study.prepare()
    yield TestClient(app), store, app.state.study
    store.close()


def answer_until_demonstration(client, h, target):
    """Answer a participant's screens (choosing ``target``) up to their first demonstration; that screen."""
    view = client.get("/api/session", headers=h).json()
    answers = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "", "robot_experience": 2},
               "target": {"target": target}}
    while view["kind"] != "demonstration":
        view = client.post("/api/session", headers=h, json={"step": view["key"],
                                                             "answer": answers.get(view["kind"], {})}).json()
    return view


def to_first_demonstration(client):
    info = client.post("/api/admin/participants", headers=ADMIN).json()
    h = {"X-Token": info["token"]}
    view = answer_until_demonstration(client, h, "B")
    assert view["arm"] == "real" and view["demonstrations"] == 3
    return info["participant"], h, view


def mcap_bytes(tmp_path, seconds=2.0):
    t, q = motion(seconds=seconds)
    bag = write_bag(tmp_path / f"bag{seconds}", t, q, storage=StoragePlugin.MCAP)
    return next(bag.glob("*.mcap")).read_bytes(), q


def test_an_uploaded_bag_is_the_participants_demonstration(real, tmp_path):
    client, store, _ = real
    number, h, view = to_first_demonstration(client)
    data, q = mcap_bytes(tmp_path)
    url = f"/api/admin/participants/{number}/recording"
    assert client.post(url + "?kind=mcap", content=data).status_code == 401  # admin only
    assert client.post(url + "?kind=mcap", content=data, headers=h).status_code == 401  # a participant is not one
    assert client.post(url + "?kind=exe", content=data, headers=ADMIN).status_code == 422
    assert client.post("/api/admin/participants/99/recording?kind=mcap", content=data,
                       headers=ADMIN).status_code == 404
    bad = client.post(url + "?kind=mcap", content=b"not a bag", headers=ADMIN)
    assert bad.status_code == 422 and "\n" not in bad.json()["detail"]
    assert client.get("/api/session", headers=h).json()["key"] == view["key"]  # nothing changed
    reply = client.post(url + "?kind=mcap", content=data, headers=ADMIN)
    assert reply.status_code == 200, reply.text
    assert reply.json()["demo"] == 2  # the participant's screen moved on
    recorded = store.answer(number, key_of(view["key"]))
    assert recorded["source"] == "bag" and recorded["target"] == "B"
    assert np.array_equal(np.array(recorded["q"]), q) and recorded["t"][0] == 0
    assert recorded["duration_s"] == pytest.approx(2.0)
    # a zipped bag folder; member names are flattened, never paths
    t, q2 = motion(seconds=3.0)
    bag = write_bag(tmp_path / "zipped", t, q2)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in bag.iterdir():
            archive.write(path, f"../../somewhere/{path.name}")
    reply = client.post(url + "?kind=zip", content=buffer.getvalue(), headers=ADMIN)
    assert reply.status_code == 200, reply.text
    assert store.answer(number, key_of(reply.json()["key"]).rsplit("/", 1)[0] + "/2")["duration_s"] == pytest.approx(3.0)
    evil = io.BytesIO()
    with zipfile.ZipFile(evil, "w") as archive:
        archive.writestr("metadata.yaml", "x")
        archive.writestr("run.sh", "rm -rf /")
    reply = client.post(url + "?kind=zip", content=evil.getvalue(), headers=ADMIN)
    assert reply.status_code == 422 and "run.sh" in reply.json()["detail"]
    too_big = client.post(url + "?kind=mcap", content=b"x", headers={**ADMIN, "Content-Length": str(MAX_UPLOAD + 1)})
    assert too_big.status_code == 413


def test_in_a_real_arm_study_a_participant_cannot_post_a_demonstration(real):
    client, store, _ = real
    number, h, view = to_first_demonstration(client)
    t, q = motion()
    for body in ({"t": t.tolist(), "q": q.tolist()}, {"take": "x"}):
        reply = client.post("/api/session", headers=h, json={"step": view["key"], "answer": body})
        assert reply.status_code == 403 and "experimenter records" in reply.json()["detail"]
    assert store.answer(number, key_of(view["key"])) is None


def test_a_bag_dropped_into_the_folder_is_imported_once(real, tmp_path):
    client, store, study = real
    number, h, view = to_first_demonstration(client)
    folder = tmp_path / "bags"
    watcher = BagWatcher(study, folder)
    (folder / f"participant-{number}").mkdir(parents=True)
    t, q = motion()
    bag = write_bag(folder / f"participant-{number}" / "take1", t, q)
    import os
    import time

    old = time.time() - 10
    for path in [bag, *bag.iterdir()]:
        os.utime(path, (old, old))
    (folder / f"participant-{number}" / "notes.txt").write_text("ignored")
    assert watcher.poll() == [(number, "take1", "imported")]
    assert watcher.poll() == []  # moved away: never imported twice
    assert (folder / f"participant-{number}" / "imported" / "take1" / "metadata.yaml").is_file()
    assert store.answer(number, key_of(view["key"]))["source"] == "bag"
    broken = folder / f"participant-{number}" / "broken.mcap"
    broken.write_bytes(b"garbage")
    os.utime(broken, (old, old))
    assert watcher.poll() == [(number, "broken.mcap", "rejected")]
    reason = (folder / f"participant-{number}" / "rejected" / "broken.mcap.txt").read_text()
    assert "broken.mcap" in reason and "\n" == reason[-1] and reason.count("\n") == 1


def test_the_rollout_file_is_what_asq_rollout_writes(real, tmp_path):
    client, _, study = real
    assert client.get("/api/admin/rollout/laptop").status_code == 401
    assert client.get("/api/admin/rollout/nothing", headers=ADMIN).status_code == 404
    assert client.get("/api/admin/rollout/laptop?format=exe", headers=ADMIN).status_code == 422
    expected = study.rollout("laptop")
    for fmt in ("csv", "json", "mcap"):
        reply = client.get(f"/api/admin/rollout/laptop?format={fmt}", headers=ADMIN)
        assert reply.status_code == 200 and f"rollout-laptop.{fmt}" in reply.headers["content-disposition"]
        path = tmp_path / f"r.{fmt}"
        path.write_bytes(reply.content)
        t, q, names = read_trajectory(path)
        assert np.allclose(q, expected["q"]) and np.allclose(t, expected["t"]) and list(names) == expected[
            "joint_names"]


def test_the_export_comes_as_a_zip_of_the_export_files(real, tmp_path):
    client, _, _ = real
    to_first_demonstration(client)
    assert client.get("/api/admin/export").status_code == 401
    reply = client.get("/api/admin/export", headers=ADMIN)
    assert reply.status_code == 200 and reply.headers["content-type"] == "application/zip"
    names = set(zipfile.ZipFile(io.BytesIO(reply.content)).namelist())
    assert {"participants.csv", "demonstrations.csv", "tlx.csv", "emphasis.csv"} <= names


def test_pages_are_served_and_no_path_comes_from_a_request(real):
    client, _, _ = real
    assert "Teaching a robot" in client.get("/").text
    assert "Experimenter" in client.get("/admin").text
    assert client.get("/static/app.js").headers["content-type"].startswith("text/javascript")
    for name in ("../server.py", "..%2Fserver.py", "server.py", "%2e%2e/%2e%2e/etc/passwd"):
        assert client.get(f"/static/{name}").status_code == 404
    # without an arm in the browser (a real-arm study) its endpoints say so
    h = {"X-Token": client.post("/api/admin/participants", headers=ADMIN).json()["token"]}
    reply = client.post("/api/arm", headers=h)
    assert reply.status_code == 404 and "simulated" in reply.json()["detail"]


# -- the arm in the browser, through its API (the browser test drags it for real) --------------------------------

@pytest.fixture
def simulated(tmp_path, env):
    pytest.importorskip("viser")
    from asqrl.study.arm import ArmView

    protocol = parse_protocol(tomllib.loads(default_protocol()))
    store = Store(tmp_path / "study.sqlite")
    view = ArmView(env.arm)
    app = create_app(protocol, store, env.arm, "admin-secret", default_protocol(), env, view)
    app.state.study.prepare()
    yield TestClient(app), store, view
    view.close()
    store.close()


def test_a_take_is_recorded_redone_and_submitted(simulated, env):
    client, store, view = simulated
    info = client.post("/api/admin/participants", headers=ADMIN).json()
    h = {"X-Token": info["token"]}
    assert client.post("/api/arm").status_code == 401
    assert client.post("/api/arm/record", json={"action": "start"}).status_code == 401
    assert client.get("/api/arm/take").status_code == 401
    opened = client.post("/api/arm", headers=h).json()
    assert opened["view"].startswith("/arm/") and opened["take"] is None
    assert client.get(opened["view"]).status_code == 200  # viser's client, served by this server
    assert client.get("/arm/not-a-key/").status_code == 404
    other = {"X-Token": client.post("/api/admin/participants", headers=ADMIN).json()["token"]}
    assert client.post("/api/arm", headers=other).json()["view"] != opened["view"]  # a key per participant
    assert client.post("/api/arm/record", headers=h, json={"action": "dance"}).status_code == 422
    assert client.post("/api/arm/record", headers=h, json={"action": "stop"}).status_code == 422
    number = info["participant"]
    start = view._tool(view.start_q)
    assert np.allclose(start, env.arm.scene.endpoints.start, atol=1e-3)
    goal = np.asarray(env.arm.scene.endpoints.targets["D"], dtype=float)
    state = client.post("/api/arm/record", headers=h, json={"action": "start"}).json()
    assert state["recording"]
    for s in np.linspace(0, 1, 12)[1:]:  # what the gizmo's updates do: IK towards each pose
        view.move(number, start + s * (goal - start), np.array([1.0, 0, 0, 0]))
    state = client.post("/api/arm/record", headers=h, json={"action": "stop"}).json()
    take = client.get("/api/arm/take", headers=h).json()
    q, t = np.array(take["q"]), np.array(take["t"])
    assert not state["recording"] and state["take"]["samples"] == len(t) == len(q) and q.shape[1] == 7
    assert np.allclose(t[:-1], np.arange(len(t) - 1) / SAMPLE_RATE) and t[-1] >= t[-2]  # its grid, then the end
    tool, rot = env.arm.tool_frames(q)[2:]
    assert np.linalg.norm(tool[-1] - goal) < 0.01 and np.all(rot[:, 2, 2] > 0.99)  # reached, upright
    assert client.get("/api/arm/take", headers=other).status_code == 404  # one participant's take is theirs
    client.post("/api/arm/record", headers=h, json={"action": "redo"})
    assert client.get("/api/arm/take", headers=h).status_code == 404
    assert np.allclose(view.session(number).q, view.start_q)
    client.post("/api/arm/record", headers=h, json={"action": "start"})
    view.move(number, goal)  # one jump, stopped at once: too short to be a demonstration
    client.post("/api/arm/record", headers=h, json={"action": "stop"})
    screen = answer_until_demonstration(client, h, "D")
    state = client.post("/api/arm", headers=h).json()
    assert not state["take"]["check"]["ok"] and "lasted only" in state["take"]["check"]["problem"]
    short = client.get("/api/arm/take", headers=h).json()
    reply = client.post("/api/session", headers=h, json={"step": screen["key"], "answer": {"take": short["id"]}})
    assert reply.status_code == 422 and "lasted only" in reply.json()["detail"]
    assert store.answer(number, key_of(screen["key"])) is None  # refused: nothing stored, the take still held
    reply = client.post("/api/arm/record", headers=h, json={"action": "start"})
    assert reply.status_code == 422 and "throw" in reply.json()["detail"]  # a held take is not lost by accident
    client.post("/api/arm/record", headers=h, json={"action": "start", "discard": True})
    assert np.allclose(view.session(number).q, view.start_q)  # a take starts at the start
    for s in np.linspace(0, 1, 6)[1:]:
        time.sleep(0.25)
        view.move(number, start + s * (goal - start))
    state = client.post("/api/arm/record", headers=h, json={"action": "stop"}).json()
    assert state["take"]["check"]["ok"] and state["take"]["check"]["distance_m"] < 0.01, state
    take = client.get("/api/arm/take", headers=h).json()
    for forged, status, message in [  # the page names the take; it never sends samples or their source
        ({"t": take["t"], "q": take["q"]}, 422, "submit {\"take\": ID}"),
        ({"take": take["id"], "source": "bag"}, 422, "submit {\"take\": ID}"),
        ({"take": "an-old-take"}, 409, "no longer held"),
    ]:
        reply = client.post("/api/session", headers=h, json={"step": screen["key"], "answer": forged})
        assert reply.status_code == status and message in reply.json()["detail"], reply.json()
    assert store.answer(number, key_of(screen["key"])) is None
    reply = client.post("/api/session", headers=h, json={"step": screen["key"], "answer": {"take": take["id"]}})
    assert reply.status_code == 200 and reply.json()["demo"] == 2
    again = client.post("/api/session", headers=h, json={"step": screen["key"], "answer": {"take": take["id"]}})
    assert again.status_code == 200 and again.json()["demo"] == 2  # a retry after a lost reply: acknowledged
    recorded = store.answer(number, key_of(screen["key"]))
    assert recorded["source"] == "browser" and recorded["q"] == take["q"] and recorded["target"] == "D"
    assert client.get("/api/arm/take", headers=h).status_code == 404  # submitted: the arm is back at the start
    json.dumps(recorded)
