"""Simulated participants who drag: ``asq study simulate --arm --drag`` records each demonstration as a take, the
cup dragged at 30 Hz over the 3D view's websocket, and submits it as the page does."""

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("viser")
pytest.importorskip("websockets")

from study_helpers import live_study  # noqa: E402

from asqrl.study.protocol import default_protocol  # noqa: E402

# one demonstration per task, half a second each (the take's rules allow it): a small, fast study
SHORT = (default_protocol().replace("demonstrations_per_task = 3", "demonstrations_per_task = 1")
         .replace("min_seconds = 1.0", "min_seconds = 0.3") + "\n[simulation]\nseconds = 0.5\n")


def test_a_dragged_simulated_study_completes_with_the_dragged_takes(tmp_path, capsys):
    from asqrl.cli import main

    with live_study(tmp_path, SHORT) as (url, view, store, env):
        status = main(["study", "simulate", "--url", url, "--admin-token", "admin-secret", "--participants", "2",
                       "--pairs", "60", "--concurrency", "2", "--arm", "--drag"])
        printed = capsys.readouterr().out
        rows = store.rows()
        events = store.events()
    assert status == 0, printed
    assert "2 participants (2 took part now)" in printed
    demonstrations = [r["answer"] for r in rows if r["kind"] == "demonstration"]
    assert len(demonstrations) == 2 * 3 * 3  # every demonstration of both, each one dragged take
    assert {d["source"] for d in demonstrations} == {"browser"}
    assert all(isinstance(d.get("take"), str) for d in demonstrations)
    # the take holds the arm as the drag moved it: one sample per update (about 15 in 0.5 s), not raw samples
    samples = np.array([len(d["t"]) for d in demonstrations])
    assert (samples >= 8).all() and (samples <= 40).all(), samples
    assert all(0.3 <= d["duration_s"] < 3.0 for d in demonstrations)
    grabs = [e for e in events if e["event"] == "grab"]
    assert len(grabs) >= len(demonstrations)  # each take began with a drag start
    sent = int(printed.split("dragged takes: ")[1].split()[0])
    assert sent >= 2 * 3 * 3 * 14


def test_drag_needs_the_3d_view():
    from asqrl.errors import AsqError
    from asqrl.study.simulate import simulate

    with pytest.raises(AsqError, match="--drag drags the cup in the 3D view: give --arm too"):
        simulate("http://127.0.0.1:9", "x", 1, drag=True)


def test_the_gizmo_orientation_turns_z_onto_the_cups_up_axis():
    from asqrl.study.simulate import upright_wxyz

    up = np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 0.9], [1.0, 0.0, 0.2]])
    wxyz = upright_wxyz(up)
    assert np.allclose(np.linalg.norm(wxyz, axis=1), 1.0)
    w, u, z = wxyz[:, :1], wxyz[:, 1:], np.array([0.0, 0.0, 1.0])
    turned = z + 2 * w * np.cross(u, z) + 2 * np.cross(u, np.cross(u, z))  # the quaternion applied to z
    assert np.allclose(turned, up / np.linalg.norm(up, axis=1, keepdims=True))


# the last update's poses may still be on their way when the tab closes: viser warns that they are not delivered
@pytest.mark.filterwarnings("ignore:Queued a Set.*on a closed connection")
def test_a_tab_times_its_drag_echo_from_its_own_scene(tmp_path):
    """The benchmark's bystander: its tab reads the cup's owner from the scene viser sends, and one gizmo update
    is answered by a frame that moves its arm (the drag's echo), which the tab times; another participant's
    scene sees none of it."""
    import httpx

    from asqrl.study.simulate import _ArmTab, _Client

    with live_study(tmp_path) as (url, view, store, env):
        tokens = [httpx.post(f"{url}/api/admin/participants", headers={"X-Admin-Token": "admin-secret"}).json()
                  ["token"] for _ in range(2)]
        http = _Client(url, patience=30)
        mine, other = (_ArmTab(http, {"X-Token": t}) for t in tokens)
        try:
            assert mine.wait_ready(30) and other.wait_ready(30)
            assert isinstance(mine.owner, str) and mine.ready is not None and mine.ready > 0
            start = np.asarray(view._start_position())
            others_moves = other.moves
            echoes = [mine.echo(start + [0.03 * np.cos(a), 0.03 * np.sin(a), 0.0], (1.0, 0.0, 0.0, 0.0), 10.0)
                      for a in np.linspace(0, np.pi, 4)]
            assert all(0 < e < 10.0 for e in echoes), echoes
            assert mine.moves >= 4 and mine.updates == 4
            assert other.moves == others_moves  # only the dragging participant's own scene moved
        finally:
            mine.close()
            other.close()
