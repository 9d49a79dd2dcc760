"""What every study test shares: no test can open viser's public share tunnel, whatever it sends."""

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
