"""Dragging that always works: the cup follows curved drags around the laptop and past the person to every
target, comes back from wherever the arm could not follow, and is never shown off the table, too high, or tilted
beyond what the gizmo's rings asked for or past its side; the rings really tilt it."""

import numpy as np
import pytest

pytest.importorskip("viser")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from asqrl.study.arm.drag import MAX_LIFT, MAX_TILT, _rotation  # noqa: E402
from asqrl.study.arm.reach import TILT_SLACK  # noqa: E402

STEP = 0.02  # metres between drag updates (a quick drag: 0.6 m/s at 30 Hz)


@pytest.fixture(scope="module")
def view():
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView

    arm_view = ArmView(get_environment("franka", pairs=60).arm)
    yield arm_view
    arm_view.close()


def curve(points, step: float = STEP) -> np.ndarray:
    """A smooth path through ``points`` (a Catmull-Rom spline), sampled about every ``step`` metres."""
    p = np.asarray(points, dtype=float)
    p = np.vstack([p[0], p, p[-1]])
    out = []
    for a, b, c, d in zip(p, p[1:], p[2:], p[3:]):
        n = max(2, int(np.ceil(np.linalg.norm(c - b) / step)))
        t = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
        out.append(0.5 * (2 * b + (c - a) * t + (2 * a - 5 * b + 4 * c - d) * t**2 + (3 * b - a - 3 * c + d) * t**3))
    return np.vstack([*out, p[-1]])


def drag(view, participant: int, path: np.ndarray, wxyz=None) -> list[np.ndarray]:
    """Drag the participant's cup along ``path`` from the start pose, the gizmo upright (as the page sends it)
    unless ``wxyz`` says otherwise (one per point); the cup's position and up axis after each update."""
    session = view.session(participant)
    view.record(participant, "redo")  # back at the start, upright
    seen = []
    for k, point in enumerate(path):
        turn = view._gizmo_wxyz(session.q, np.array([0.0, 0.0, 1.0])) if wxyz is None else wxyz[k]
        q = view.move(participant, point, turn)
        _, _, cup, rot = view.arm.tool_frames(q)
        seen.append((cup, rot[:, 2]))
    return seen


def detours(view, target: np.ndarray) -> dict[str, np.ndarray]:
    """Curved drags from the start to ``target``: around the laptop's far side (out to the table's far corner
    first, beyond the arm's reach: the issue's headless case), around its near side, and past the person."""
    start = view._tool(view.start_q)
    sc = view.scene
    laptop = sc.objects["laptop"].position
    person = sc.objects["human"].position
    low, high = sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2
    edge = low[1] if person[1] < sc.table_center[1] else high[1]  # the table's side by the person
    return {
        "far side of the laptop": curve([start, [0.75, -0.40, 0.12], [high[0] - 0.04, laptop[1], 0.15], target]),
        "near side of the laptop": curve([start, [low[0] + 0.15, laptop[1] - 0.1, 0.15],
                                          [low[0] + 0.2, laptop[1] + 0.2, 0.12], target]),
        "past the person": curve([start, [low[0] + 0.05, edge + np.sign(sc.table_center[1] - edge) * 0.03, 0.1],
                                  [person[0] + 0.25, edge + np.sign(sc.table_center[1] - edge) * 0.03, 0.2], target]),
    }


def test_the_issues_headless_case_start_to_the_far_corner_to_h_ends_at_h(view):
    target = view.scene.endpoints.targets["H"]
    seen = drag(view, 1, curve([view._tool(view.start_q), [0.75, -0.40, 0.12], target]))
    assert np.linalg.norm(seen[-1][0] - target) < view.tolerance  # 0.45 m from H on 7231ea6


def test_curved_drags_around_the_laptop_and_past_the_person_end_at_every_target(view, capsys):
    ends = {}
    for name, target in view.scene.endpoints.targets.items():
        target = np.asarray(target, dtype=float)
        for way, path in detours(view, target).items():
            ends[name, way] = float(np.linalg.norm(drag(view, 2, path)[-1][0] - target))
    with capsys.disabled():
        ways = list(detours(view, np.zeros(3)))
        print("\nend distance to the target (mm): " + ", ".join(ways))
        for name in view.scene.endpoints.targets:
            print(f"  {name}: " + ", ".join(f"{1000 * ends[name, way]:.1f}" for way in ways))
    assert max(ends.values()) < view.tolerance, ends


def test_out_of_reach_the_cup_waits_at_the_edge_with_a_sign_and_comes_back(view):
    participant = 3
    session = view.session(participant)
    drag(view, participant, curve([view._tool(view.start_q), [0.75, -0.55, 0.35]]))
    tool = view._tool(session.q)
    assert np.linalg.norm(tool - [0.75, -0.55, 0.35]) > 0.05 and session.beyond  # beyond the reach: the sign
    back = np.asarray(view.scene.endpoints.targets["C"], dtype=float)
    for point in curve([[0.75, -0.55, 0.35], back])[1:]:
        view.move(participant, point, view._gizmo_wxyz(session.q, np.array([0.0, 0.0, 1.0])))
    assert np.linalg.norm(view._tool(session.q) - back) < 1e-2 and not session.beyond


def turn_a_ring(view, participant: int, ring: int, degrees) -> tuple[np.ndarray, np.ndarray]:
    """Take the cup upright to near target D, then turn the gizmo's red (``ring`` 0) or green (1) ring by
    ``degrees`` (one update each, in turn); the arm's q after each update and the point the cup was taken to."""
    session = view.session(participant)
    view.record(participant, "redo")
    centre = np.asarray(view.scene.endpoints.targets["D"], dtype=float) - [0.15, 0.0, 0.0]
    for point in curve([view._tool(view.start_q), centre]):
        view.move(participant, point, view._gizmo_wxyz(session.q, np.array([0.0, 0.0, 1.0])))
    upright = view._gizmo_wxyz(session.q, np.array([0.0, 0.0, 1.0]))
    axis = _rotation(upright)[:, ring]  # the gizmo's own x (red ring) or y (green ring) axis
    seen = []
    for angle in degrees:
        half = np.radians(angle) / 2
        turn = np.array([np.cos(half), *(np.sin(half) * axis)])
        w0, v0, w1, v1 = turn[0], turn[1:], upright[0], upright[1:]
        seen.append(view.move(participant, centre, [w0 * w1 - v0 @ v1, *(w0 * v1 + w1 * v0 + np.cross(v0, v1))]))
    return np.array(seen), centre


def tilt_of(view, q) -> float:
    """Degrees the cup's up axis is from upright with the arm at ``q``."""
    return float(np.degrees(np.arccos(np.clip(view.arm.tool_frames(q)[3][:, 2][2], -1, 1))))


def test_the_rings_tilt_the_cup_as_far_as_they_are_turned(view):
    """Turning the gizmo's red or green ring by some degrees tilts the cup's up axis by as many: the practice task's
    feature (the cup's orientation) can be got wrong with the participant's own controls."""
    for ring in (0, 1):
        seen, centre = turn_a_ring(view, 4, ring, np.arange(0, 31, 2))  # a ring dragged round by 2 degrees an update
        assert tilt_of(view, seen[-1]) == pytest.approx(30.0, abs=1.0)
        assert np.linalg.norm(view._tool(seen[-1]) - centre) < 2e-3  # tilted where it was, not moved


def test_the_rings_tilt_the_cup_onto_its_side_at_most_never_upside_down(view):
    """A ring turned on past 90 degrees leaves the cup on its side (111 degrees was seen), where it stays; it
    comes back up as the ring is turned back."""
    degrees = np.r_[np.arange(0, 181, 3), np.arange(180, -1, -6)]  # round to upside down, and back
    seen, _ = turn_a_ring(view, 4, 0, degrees)
    tilts = np.array([tilt_of(view, q) for q in seen])
    assert tilts.max() <= np.degrees(MAX_TILT) + 2.0, tilts.max()
    assert tilts.max() >= np.degrees(MAX_TILT) - 5.0  # as far as the cap: the practice can still spill
    assert tilts[-1] < 1.0  # upright again


@st.composite
def drags(draw):
    """A drag path: a few waypoints anywhere near the table (off it and too high as well: the gizmo can be pulled
    anywhere) with a tilt asked at each (most upright, some turned by a ring)."""
    n = draw(st.integers(2, 5))
    points = [[draw(st.floats(-0.1, 0.9)), draw(st.floats(-0.8, 0.8)), draw(st.floats(-0.1, 0.6))] for _ in range(n)]
    tilts = [draw(st.sampled_from([0.0, 0.0, 10.0, 25.0, 120.0, 170.0])) for _ in range(n)]  # past the cap too
    turns = [draw(st.floats(0.0, 2 * np.pi)) for _ in range(n)]
    return np.array(points), np.array(tilts), np.array(turns)


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                                   HealthCheck.too_slow])
@given(path=drags())
def test_random_drags_never_take_the_cup_off_the_table_too_high_or_tilted_beyond_what_was_asked(view, path):
    points, tilts, turns = path
    sc = view.scene
    low, high = sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2
    start = view._tool(view.start_q)
    route = curve(np.vstack([start, points]), step=0.02)
    # the tilt asked along the way: a ring turned round from the last waypoint's tilt to the next one's, about a level
    # axis at the next waypoint's turn
    along = np.cumsum(np.r_[0.0, np.linalg.norm(np.diff(np.vstack([start, points]), axis=0), axis=1)])
    gone = np.cumsum(np.r_[0.0, np.linalg.norm(np.diff(route, axis=0), axis=1)])
    at = np.minimum(np.searchsorted(along, gone), len(points))
    tilt, turn = np.radians(np.interp(gone, along, np.r_[0.0, tilts])), np.r_[0.0, turns][at]
    axes = np.stack([np.cos(turn), np.sin(turn), np.zeros_like(turn)], axis=1)
    wxyz = np.column_stack([np.cos(tilt / 2), np.sin(tilt / 2)[:, None] * axes])
    # the most the rings have asked for up to each update, no more than the cap
    asked = np.minimum(np.degrees(np.maximum.accumulate(tilt)), np.degrees(MAX_TILT))
    for k, (cup, up) in enumerate(drag(view, 5, route, wxyz)):
        assert np.all(cup[:2] >= low) and np.all(cup[:2] <= high), cup  # over the table
        assert sc.table_top <= cup[2] <= sc.table_top + MAX_LIFT, cup  # never under it, never above 0.4 m
        assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) <= asked[k] + np.degrees(TILT_SLACK) + 1e-6
