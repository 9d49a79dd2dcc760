"""What every study test shares: no test can open viser's public share tunnel, whatever it sends; an arm's start
pose and reach map are solved once per session."""

import pickle

import pytest


@pytest.fixture(autouse=True)
def share_tunnel_calls(monkeypatch):
    """viser's ``request_share_url`` (a tunnel from viser's public share service to this machine) replaced by
    a stub that records its calls; yields the list of calls."""
    calls: list[tuple] = []
    try:
        import viser
    except ImportError:
        yield calls
        return

    def refuse(self, *args, **kwargs):
        calls.append(args)
        return None

    monkeypatch.setattr(viser.ViserServer, "request_share_url", refuse)
    yield calls


#: what the 3D view solved at its start, by its inputs pickled: (chain, scene, ...) -> the poses
SOLVED: dict[bytes, tuple] = {}


@pytest.fixture(autouse=True)
def arm_poses_solved_once(monkeypatch):
    """Each :class:`asqrl.study.arm.ArmView` solves the arm's start pose and its reach map over the table (2–3 s
    of IK, the most of its start, for each of the twenty views the study tests make): both are deterministic
    functions of the chain and the scene, so they are solved in full the first time, by the real code, and copied
    from then on for the same inputs (pickled, so a changed scene or chain is solved again). The views' worker
    processes (:mod:`asqrl.study.arm.workers`) solve their own."""
    try:
        from asqrl.study.arm import drag, reach
    except ImportError:
        return
    start_configuration, build_map = drag.Drag._start_configuration, reach.ReachMap.__init__

    def start_once(self, *args, **kwargs):
        key = pickle.dumps(("start", self.chain, self.scene, args, kwargs))
        if key not in SOLVED:
            SOLVED[key] = (start_configuration(self, *args, **kwargs),)
        return SOLVED[key][0].copy()

    def map_once(self, *args, **kwargs):
        key = pickle.dumps(("map", args, kwargs))
        if key not in SOLVED:
            build_map(self, *args, **kwargs)
            SOLVED[key] = (self.points, self.poses)
        self.points, self.poses = (a.copy() for a in SOLVED[key])

    monkeypatch.setattr(drag.Drag, "_start_configuration", start_once)
    monkeypatch.setattr(reach.ReachMap, "__init__", map_once)
