"""A take becomes a demonstration only if it passes the study's checks; one tab drives the arm; a take whose
page goes away is kept, not submitted; what happens is in the events log."""

import asyncio
import csv
import time

import numpy as np
import pytest

from study_helpers import camera_message, key_of, live_study, task_name

from asqrl.errors import AsqError
from asqrl.study.takes import TakeRules, check_take, landmarks, miss_words, nearest_target

TARGETS = {"A": np.array([0.6, -0.3, 0.1]), "B": np.array([0.6, 0.0, 0.1])}
RULES = TakeRules(min_path=0.1, min_seconds=1.0, target_tolerance=0.04)
UPRIGHT = np.tile([0.0, 0.0, 1.0], (11, 1))


def line(a, b, n=11):
    return a + np.linspace(0, 1, n)[:, None] * (np.asarray(b) - a)


def test_each_check_refuses_with_its_reason_and_a_good_take_passes():
    start = np.array([0.3, -0.4, 0.1])
    t = np.linspace(0, 2, 11)
    good = check_take(t, line(start, TARGETS["A"] + [0.02, 0, 0]), UPRIGHT, "A", TARGETS, RULES)
    assert good.ok and good.ended_at == "A" and good.distance_m == pytest.approx(0.02)
    assert good.path_m == pytest.approx(np.linalg.norm(TARGETS["A"] + [0.02, 0, 0] - start))
    still = check_take(t, np.tile(start, (11, 1)), UPRIGHT, "A", TARGETS, RULES)
    assert not still.ok and still.problem.startswith("The cup did not move")
    short = check_take(np.linspace(0, 0.5, 11), line(start, TARGETS["A"]), UPRIGHT, "A", TARGETS, RULES)
    assert "lasted only 0.5 s" in short.problem
    wrong = check_take(t, line(start, TARGETS["B"]), UPRIGHT, "A", TARGETS, RULES)
    assert "ended at target B, not A" in wrong.problem and wrong.ended_at == "B"
    near = check_take(t, line(start, TARGETS["A"] + [0.1, 0, 0]), UPRIGHT, "A", TARGETS, RULES)
    assert "10 cm past target A" in near.problem and near.ended_at is None  # beyond it, on the way from the start
    # the rules' edges: exactly the tolerance passes, just over it does not
    edge = check_take(t, line(start, TARGETS["A"] + [0, 0, 0.04]), UPRIGHT, "A", TARGETS, RULES)
    over = check_take(t, line(start, TARGETS["A"] + [0, 0, 0.0401]), UPRIGHT, "A", TARGETS, RULES)
    assert edge.ok and not over.ok
    assert "4 cm from target A (4 cm too high)" in over.problem  # a miss that is mostly height says which way


def test_a_miss_says_its_distance_and_direction_in_words():
    start, c = np.array([0.3, -0.45, 0.1]), np.array([0.65, -0.14, 0.12])
    marks = {"the person": np.array([0.35, -0.95]), "the laptop": np.array([0.48, -0.05]), "the robot": np.zeros(2)}
    # stopped 3 cm before C on the way from the start, which lies towards the person
    assert miss_words(c + [0.0, -0.03, 0.0], c, "C", start, marks) == "3 cm short of target C, towards the person"
    # nothing lies that way: what it turned from (a plain "5 cm past target C" left a newcomer guessing)
    assert miss_words(c + [0.0, 0.05, 0.0], c, "C", start, marks) == "5 cm past target C, away from the person"
    # the laptop and the robot lie that way: the nearer is said
    assert miss_words(c + [-0.06, 0.0, 0.0], c, "C", start, marks) == "6 cm short of target C, towards the laptop"
    across = 0.04 * np.array([0.31, -0.35, 0.0]) / np.hypot(0.31, 0.35)  # square to the way from the start
    assert miss_words(c + across, c, "C", start, marks) == "4 cm from target C, away from the laptop"
    lone = {"the person": marks["the person"]}  # neither towards nor away from it: no side said
    assert miss_words(c + [0.04, 0.0, 0.0], c, "C", start, lone) == "4 cm past target C"
    assert miss_words(c + [-0.05, -0.045, 0.0], c, "C", [0.65, 0.4, 0.1], marks) == \
        "6.7 cm past target C, towards the person"  # from the other side, the same miss is past it
    assert miss_words(c + [0.01, 0.0, 0.05], c, "C", start, marks) == "5.1 cm from target C (5 cm too high)"
    assert miss_words(c + [0.0, -0.04, 0.0], c, "C", start, {}) == "4 cm short of target C"  # no landmarks: no side
    t = np.linspace(0, 2, 11)
    checked = check_take(t, line(start, c + [0.0, -0.06, 0.0]), UPRIGHT, "C", {"C": c}, RULES, marks)
    assert checked.problem.startswith("The cup ended 6 cm short of target C, towards the person; it must end within")


def test_the_scenes_landmarks_are_its_objects_in_the_robots_words_and_the_robot():
    from asqrl.envs import get_environment

    marks = landmarks(get_environment("franka", pairs=60).arm.scene)
    assert set(marks) == {"the person", "the laptop", "the robot"}
    assert np.allclose(marks["the laptop"], [0.48, -0.05]) and np.allclose(marks["the robot"], [0.0, 0.0])


def test_tilt_is_the_largest_angle_of_the_cups_up_axis_from_vertical():
    up = UPRIGHT.copy()
    up[5] = [np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))]
    start = np.array([0.3, -0.4, 0.1])
    checked = check_take(np.linspace(0, 2, 11), line(start, TARGETS["A"]), up, "A", TARGETS, RULES)
    assert checked.tilt_deg == pytest.approx(30.0)
    assert nearest_target(TARGETS["B"] + 0.01, TARGETS, 0.04) == "B"
    assert nearest_target(TARGETS["B"] + 0.1, TARGETS, 0.04) is None


def test_the_study_file_sets_the_rules_and_bad_ones_are_one_line_errors():
    import tomllib

    from asqrl.study.protocol import default_protocol, parse_protocol

    text = default_protocol()
    assert parse_protocol(tomllib.loads(text)).takes == TakeRules(0.10, 1.0, 0.04)
    changed = text.replace("target_tolerance = 0.04", "target_tolerance = 0.06")
    assert parse_protocol(tomllib.loads(changed)).takes.target_tolerance == 0.06
    for bad in ("target_tolerance = -1", 'target_tolerance = "4 cm"', "target_tolerance = true"):
        with pytest.raises(AsqError, match="demonstrations: target_tolerance must be a positive number"):
            parse_protocol(tomllib.loads(text.replace("target_tolerance = 0.04", bad)))


# -- on the server, with the browser's 3D arm --------------------------------------------------------------
ADMIN = {"X-Admin-Token": "admin-secret"}


@pytest.fixture
def served(tmp_path):
    pytest.importorskip("fastapi")
    pytest.importorskip("viser")
    with live_study(tmp_path) as live:
        yield live


def to_demonstration(http, url, h, target):
    view = http.get(f"{url}/api/session", headers=h).json()
    bodies = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "f", "robot_experience": 4},
              "target": {"target": target}}
    while view["kind"] != "demonstration":
        view = http.post(f"{url}/api/session", headers=h,
                         json={"step": view["key"], "answer": bodies.get(view["kind"], {})}).json()
    return view


def drag(view, number, goal, seconds=1.2):
    start = view._tool(view.session(number).q)
    for s in np.linspace(0, 1, 7)[1:]:
        time.sleep(seconds / 6)
        view.move(number, start + s * (np.asarray(goal) - start))


def test_one_tab_drives_and_a_take_whose_page_goes_away_is_kept_not_submitted(served):
    import httpx
    import websockets

    url, view, store, env = served
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    number, token = info["participant"], info["token"]
    first, second = {"X-Token": token, "X-Tab": "first"}, {"X-Token": token, "X-Tab": "second"}
    screen = to_demonstration(httpx, url, first, "C")
    assert screen["said"] and screen["practice"] and screen["tolerance_m"] == 0.04
    path = httpx.post(f"{url}/api/arm", headers=first).json()["view"]
    assert view.session(number).chosen == "C"  # the 3D view is told the chosen target before its scene is built

    async def tab_records_then_closes():
        async with websockets.connect(url.replace("http://", "ws://") + path.rstrip("/"),
                                      subprotocols=[f"viser-v{__import__('viser').__version__}"]) as ws:
            await ws.send(camera_message())  # what a tab sends first: its camera; viser then builds its scene
            assert await asyncio.to_thread(lambda: wait(lambda: view.session(number).clients, 10))
            httpx.post(f"{url}/api/arm/record", headers=first, json={"action": "start"})
            await asyncio.to_thread(drag, view, number, env.arm.scene.endpoints.targets["C"], 0.6)
        # the tab is gone (closed, reloaded, back): the take ends there
        assert await asyncio.to_thread(lambda: wait(lambda: not view.session(number).recording, 10))

    asyncio.run(tab_records_then_closes())
    state = httpx.post(f"{url}/api/arm", headers=first).json()
    assert not state["recording"] and state["take"]["interrupted"] == "the page was closed or reloaded"
    assert store.answer(number, key_of(screen["key"])) is None  # kept, not submitted
    # a second tab takes the arm over; the first one may no longer record or submit
    httpx.post(f"{url}/api/arm/record", headers=first, json={"action": "start", "discard": True})
    taken = httpx.post(f"{url}/api/arm", headers=second).json()
    assert taken["take"]["interrupted"] == "the study was opened in another tab" and taken["view"] != path
    for body in ({"action": "start", "discard": True}, {"action": "redo"}):
        reply = httpx.post(f"{url}/api/arm/record", headers=first, json=body)
        assert reply.status_code == 409 and "open in another tab" in reply.json()["detail"]
    reply = httpx.post(f"{url}/api/session", headers=first,
                       json={"step": screen["key"], "answer": {"take": taken["take"]["id"]}})
    assert reply.status_code == 409 and "open in another tab" in reply.json()["detail"]
    # the driving tab records a good take, after choosing another target
    moved = httpx.post(f"{url}/api/arm/target", headers=second, json={"target": "E"}).json()
    assert view.session(number).chosen == "E"  # the change itself tells the 3D view
    assert moved["target"] == "E" and httpx.post(f"{url}/api/arm", headers=second).json()["take"] is None
    assert httpx.post(f"{url}/api/arm/target", headers=second, json={"target": "Z"}).status_code == 422
    httpx.post(f"{url}/api/arm/record", headers=second, json={"action": "start"})
    drag(view, number, env.arm.scene.endpoints.targets["E"])
    state = httpx.post(f"{url}/api/arm/record", headers=second, json={"action": "stop"}).json()
    assert state["take"]["check"]["ok"], state
    reply = httpx.post(f"{url}/api/session", headers=second,
                       json={"step": screen["key"], "answer": {"take": state["take"]["id"]}})
    assert reply.status_code == 200 and store.answer(number, key_of(screen["key"]))["target"] == "E"


def test_the_target_clicked_on_the_choose_screen_is_shown_in_the_3d_view_before_it_is_answered(served):
    """Choosing a target did not show it in the 3D view until the demonstration screen: the page now tells the
    view at each click (nothing is stored until Continue)."""
    import httpx

    url, view, store, env = served
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    number, h = info["participant"], {"X-Token": info["token"], "X-Tab": "one"}
    screen = httpx.get(f"{url}/api/session", headers=h).json()
    bodies = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "f", "robot_experience": 4}}
    while screen["kind"] != "target":
        reply = httpx.post(f"{url}/api/arm/preview", headers=h, json={"target": "F"})
        assert reply.status_code == 409 and "screen that chooses it" in reply.json()["detail"]
        screen = httpx.post(f"{url}/api/session", headers=h,
                            json={"step": screen["key"], "answer": bodies.get(screen["kind"], {})}).json()
    httpx.post(f"{url}/api/arm", headers=h)
    assert view.session(number).chosen is None
    for target in ("F", "B"):
        reply = httpx.post(f"{url}/api/arm/preview", headers=h, json={"target": target})
        assert reply.status_code == 200 and view.session(number).chosen == target
    assert store.answer(number, key_of(screen["key"])) is None  # shown, not answered
    reply = httpx.post(f"{url}/api/arm/preview", headers=h, json={"target": "Z"})
    assert reply.status_code == 422 and "'Z' is not one of A, B" in reply.json()["detail"]
    other = httpx.post(f"{url}/api/arm/preview", headers={**h, "X-Tab": "two"}, json={"target": "C"})
    assert other.status_code == 409 and view.session(number).chosen == "B"  # only the tab that drives the arm


def wait(condition, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return bool(condition())


def test_the_events_log_has_what_happened_and_the_export_writes_it(served, tmp_path):
    import httpx

    from asqrl.study.export import export

    url, view, store, env = served
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    number, h = info["participant"], {"X-Token": info["token"], "X-Tab": "t"}
    screen = to_demonstration(httpx, url, h, "B")
    httpx.post(f"{url}/api/arm", headers=h)
    httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "start"})
    state = httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "stop"}).json()
    assert not state["take"]["check"]["ok"]
    reply = httpx.post(f"{url}/api/session", headers=h, json={"step": screen["key"],
                                                               "answer": {"take": state["take"]["id"]}})
    assert reply.status_code == 422 and "did not move" in reply.json()["detail"]
    httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "start", "discard": True})
    drag(view, number, env.arm.scene.endpoints.targets["B"])
    state = httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "stop"}).json()
    httpx.post(f"{url}/api/session", headers=h, json={"step": screen["key"], "answer": {"take": state["take"]["id"]}})
    assert httpx.post(f"{url}/api/arm/view", headers=h).status_code == 200  # Reset view
    assert httpx.post(f"{url}/api/arm/view").status_code == 401
    httpx.get(f"{url}/api/session", headers=h)
    counts = export(store, tmp_path / "out")
    rows = list(csv.DictReader(open(tmp_path / "out" / "events.csv", encoding="utf-8")))
    assert counts["events"] == len(rows)
    events = [r["event"] for r in rows]
    for expected in ("screen", "record", "stop", "refused", "submitted", "camera reset"):
        assert expected in events, events
    assert events.index("refused") < events.index("submitted")
    stop = next(r for r in rows if r["event"] == "stop")
    assert "refused: The cup did not move" in stop["detail"] and stop["task"] == task_name(screen)
    assert stop["demo"] == "1" and stop["condition"] == screen["condition"]
    assert rows[0]["time"].endswith("Z") and "T" in rows[0]["time"]
    assert {r["participant"] for r in rows} == {str(number)}


def test_a_take_refused_at_stop_is_an_event_and_the_practice_says_how_upright_the_cup_stayed(served):
    """A refusal at Stop is a ``refused`` event of its own (the page never submits such a take), and at the
    practice (its feature the cup's tilt) the page is told whether the cup stayed upright: a ring's tilt is seen."""
    import httpx

    url, view, store, env = served
    info = httpx.post(f"{url}/api/admin/participants", headers=ADMIN).json()
    number, h = info["participant"], {"X-Token": info["token"], "X-Tab": "t"}
    screen = to_demonstration(httpx, url, h, "B")
    assert screen["practice"] and task_name(screen) == "familiarisation"
    httpx.post(f"{url}/api/arm", headers=h)
    httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "start"})
    state = httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "stop"}).json()
    assert not state["take"]["check"]["ok"] and state["take"]["feedback"] == state["take"]["check"]["problem"]
    refused = [e for e in store.events() if e["event"] == "refused"]
    assert len(refused) == 1 and refused[0]["detail"].startswith("The cup did not move"), refused
    assert refused[0]["task"] == "familiarisation" and refused[0]["demo"] == 1
    goal = np.asarray(env.arm.scene.endpoints.targets["B"], dtype=float)
    said = {}
    for tilt in (0, 30):  # upright, then with the cup turned 30° about x all the way, as a ring turns it
        httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "start", "discard": True})
        wxyz = np.array([np.cos(np.radians(tilt) / 2), np.sin(np.radians(tilt) / 2), 0.0, 0.0])
        start = view._tool(view.session(number).q)
        for s in np.linspace(0, 1, 7)[1:]:
            time.sleep(0.2)
            for _ in range(3):  # a few IK turns each, as the drag queue settles a pose
                view.move(number, start + s * (goal - start), wxyz)
        state = httpx.post(f"{url}/api/arm/record", headers=h, json={"action": "stop"}).json()
        assert state["take"]["check"]["ok"], state
        said[tilt] = state["take"]["feedback"]
    assert said[0].startswith("The cup reached target B and stayed upright (it tilted at most 0°)"), said
    assert "but it tilted up to 30°: a full mug spills beyond 15°" in said[30], said
    assert [e["event"] for e in store.events()].count("refused") == 1  # the good takes are not refused


def test_each_playback_of_the_robots_rollout_is_an_event(served, monkeypatch):
    import httpx

    url, view, store, env = served
    number, token = store.add_participant(("Rollout", "Unguided", "Explanation"))
    h = {"X-Token": token, "X-Tab": "t"}
    screen = httpx.get(f"{url}/api/session", headers=h).json()
    bodies = {"consent": {"agree": True}, "demographics": {"age": 30, "gender": "f", "robot_experience": 4}}
    while screen["kind"] != "request":
        screen = httpx.post(f"{url}/api/session", headers=h,
                            json={"step": screen["key"], "answer": bodies.get(screen["kind"], {})}).json()
    assert screen["rollout"] and "theta" not in screen["trajectory"]  # the reward's weights would name the feature
    played_at = type(view).play
    # played ten times as fast (it lasts 6 s at least): what is recorded is the same
    monkeypatch.setattr(view, "play", lambda who, t, q: played_at(view, who, [ti / 10 for ti in t], q))
    httpx.post(f"{url}/api/arm", headers=h)
    for _ in range(2):  # "Show me", then "Show it again" once it has ended
        assert httpx.post(f"{url}/api/arm/play", headers=h).status_code == 200
        assert httpx.post(f"{url}/api/arm/play", headers=h).status_code == 409  # not while it plays
        assert wait(lambda: not httpx.post(f"{url}/api/arm", headers=h).json()["playing"], 30)
    played = [e for e in store.events() if e["event"] == "rollout played"]
    assert len(played) == 1 and played[0]["count"] == 2, played  # a repeat adds to its row, as every event's
    assert played[0]["condition"] == "Rollout" and played[0]["detail"].startswith("target ")
