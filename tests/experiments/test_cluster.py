"""`asq reproduce` on a real multi-process Ray cluster started here: the same bytes as the local executor, a
driver killed midway resumes, and the cluster is stopped whatever happens."""

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow


def asq(*args, env=None, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "asqrl.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kwargs)


@pytest.fixture
def cluster(tmp_path, monkeypatch):
    """A Ray head with 2 CPUs on 127.0.0.1, in its own temporary folder. Its workers get a cache folder that
    cannot be created, so a task that reached for the driver's cache (or any cache) would fail. Ray (2.61 and
    later) authenticates by token unless told otherwise: the cluster and its drivers share one, as a lab's
    would (``RAY_AUTH_TOKEN_PATH``)."""
    import secrets

    temp = Path(tempfile.mkdtemp(prefix="asqray", dir="/tmp"))  # Ray's socket paths must stay short
    blocker = temp / "not-a-folder"
    blocker.write_text("")
    token = temp / "auth_token"
    token.write_text(secrets.token_hex(32))  # Ray's own tokens: 256 random bits, in hex
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))  # for the head below and every driver the test starts
    env = {**os.environ, "ASQ_CACHE_DIR": str(blocker / "cache"), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    ray_cli = [sys.executable, "-c", "from ray.scripts.scripts import main; main()"]
    try:
        started = subprocess.run([*ray_cli, "start", "--head", "--port", "0", "--num-cpus", "2",
                                  "--node-ip-address", "127.0.0.1", "--temp-dir", str(temp),
                                  "--include-dashboard", "false", "--disable-usage-stats"],
                                 env=env, capture_output=True, text=True, timeout=180)
        assert started.returncode == 0, started.stderr[-2000:]
        found = re.search(r"--address='([^']+)'", started.stdout + started.stderr)
        assert found, started.stdout[-2000:]
        yield found.group(1)
    finally:
        subprocess.run([*ray_cli, "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


def test_reproduce_on_a_ray_cluster_matches_local_and_resumes_after_the_driver_dies(quick_reproduction, cluster,
                                                                                      tmp_path):
    """The local run to match is the session's (``asq reproduce --quick --jobs 2`` from nothing, in-process)."""
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "OPENAI_BASE_URL", "ASQ_LLM_MODEL")}
    expected = quick_reproduction.results

    folder = tmp_path / "cluster"
    args = ["reproduce", "--quick", "--out", str(folder), "--quiet", "--executor", "ray", "--ray-address", cluster,
            "--jobs", "7"]
    driver = asq(*args, env=env)
    episodes = folder / "jaco-4" / "episodes"
    deadline = time.time() + 600
    while time.time() < deadline and driver.poll() is None:  # kill it once some Jaco episodes are recorded
        if episodes.is_dir() and len(list(episodes.rglob("*.json"))) >= 3:
            break
        time.sleep(0.2)
    assert driver.poll() is None, "the driver finished before it could be killed"
    os.killpg(driver.pid, signal.SIGKILL)
    driver.wait()
    before = {p: p.stat().st_mtime_ns for p in episodes.rglob("*.json")}
    assert len(before) >= 3

    resumed = asq(*args, env={**env, "RAY_ADDRESS": cluster})  # the address twice: the flag wins, same cluster
    out, err = resumed.communicate(timeout=900)
    assert resumed.returncode == 0, err[-3000:]
    assert "--jobs is ignored on the Ray cluster" in err and err.count("asq: note: --jobs") == 1
    assert (folder / "results.csv").read_bytes() == expected
    assert all(p.stat().st_mtime_ns == t for p, t in before.items())  # finished episodes were kept, not redone


def test_ray_address_without_the_ray_executor_is_a_usage_error(capsys):
    from asqrl.cli import main

    assert main(["reproduce", "--quick", "--ray-address", "127.0.0.1:1", "--out", "unused"]) != 0
    err = capsys.readouterr().err
    assert "--ray-address needs --executor ray" in err and err.count("\n") == 1
