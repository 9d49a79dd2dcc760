"""The study server under load: API latency for 12 participants on a cold cache, and 50 at once with the 3D view.

Each phase is a fresh study database on the real server (uvicorn on 127.0.0.1, in
this process, so its memory and its 3D view can be read), and every simulated
participant opens their arm as a browser tab would (the relayed websocket, a
camera message) and holds it open while taking part:

1. **12 at once, cold cache.** The server starts with an empty cache, so it must
   build the FR3 pool and learn every task's Rollout trajectory (in the background,
   before any participant's screen is served); the 12 start at once anyway. Every
   request is timed, the "being prepared" replies (503) included, and so are the
   experimenter's and the readiness requests made while the server prepares.
2. **50 at once.** The same, on a warm server.
3. **50 at once, no pauses.** Phases 1 and 2 pace the simulated participants as
   people (`--think` seconds a screen on average, a demonstration sent once it has
   lasted its 4 s); here they answer as fast as the server does, which measures how
   much the server takes (its throughput), not how people load it.

Meanwhile the server's 3D view is sampled every 0.1 s: a viser client in two
participants' scenes, or a participant with more scenes than tabs, is a mix-up. The
simulated participants run in a child process (their own warm cache, so the server's
cold start is the server's alone). Printed per phase: p50 and p99 of every request
(and per endpoint), the same inside the server, the time to each 3D view's first
frame, the server's peak memory (this process's high-water mark) and the mix-ups.

Run: `.venv/bin/python benchmarks/study_load.py [--pairs 5000] [--participants 50] [--think 1]`; `--quick` is a
smaller pool (500 pairs) and 20 participants.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

CLIENT = """
import json, sys
from asqrl.study.simulate import simulate
url, n, concurrency, pairs, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
result = simulate(url, "bench", n, 0, pairs, patience=600, concurrent=concurrency, arm=sys.argv[6] == "arm",
                  think=float(sys.argv[7]))
json.dump(result, open(out, "w"))
"""


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def quantiles(seconds) -> str:
    ms = np.asarray(seconds, dtype=float) * 1e3
    return f"p50 {np.median(ms):7.1f} ms   p99 {np.percentile(ms, 99):7.1f} ms   max {ms.max():7.1f} ms   (n = {len(ms)})"


def run_clients(url: str, participants: int, pairs: int, cache: Path, folder: Path, arm: bool, think: float) -> dict:
    out = folder / f"clients-{participants}.json"
    env = {**os.environ, "ASQ_CACHE_DIR": str(cache)}
    subprocess.run([sys.executable, "-c", CLIENT, url, str(participants), str(participants), str(pairs), str(out),
                    "arm" if arm else "-", str(think)], env=env, check=True)
    return json.loads(out.read_text())


def phase(folder: Path, name: str, participants: int, pairs: int, client_cache: Path, cold: bool,
          arm: bool = True, think: float = 0.0) -> None:
    import httpx

    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView
    from asqrl.study.protocol import default_protocol, load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.store import Store

    work = folder / name
    work.mkdir()
    (work / "study.toml").write_text(default_protocol())
    protocol = load_protocol(work / "study.toml")
    started = time.perf_counter()
    env = get_environment("franka", pairs=pairs)
    view = ArmView(env.arm)
    store = Store(work / "study.sqlite")
    app = create_app(protocol, store, env.arm, "bench", default_protocol(), env, view)
    inside: list[float] = []  # each request's time inside the server (from its arrival to its response)

    @app.middleware("http")
    async def timed(request, call_next):
        t0 = time.perf_counter()
        response = await call_next(request)
        inside.append(time.perf_counter() - t0)
        return response

    while_preparing: list[float] = []
    mixups: list[str] = []
    most_scenes = 0
    stop = threading.Event()
    with running(app) as url:
        def prepare_probe() -> None:  # the experimenter's page and the readiness check, while the server prepares
            with httpx.Client(base_url=url, timeout=30) as http:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    ready = http.get("/api/ready").json()["ready"]
                    http.get("/api/admin/participants", headers={"X-Admin-Token": "bench"})
                    while_preparing.append((time.perf_counter() - t0) / 2)
                    if ready:
                        return
                    time.sleep(0.05)

        def scene_probe() -> None:
            nonlocal most_scenes
            while not stop.is_set():
                owners: dict[int, int] = {}
                for participant, session in list(view._sessions.items()):
                    with session.lock:
                        clients = list(session.clients)
                    if len(clients) > 1:
                        mixups.append(f"participant {participant} has {len(clients)} scenes (opened one)")
                    for client in clients:
                        if client in owners:
                            mixups.append(f"viser client {client} in participants {owners[client]} and {participant}")
                        owners[client] = participant
                most_scenes = max(most_scenes, len(owners))
                time.sleep(0.1)

        probes = [threading.Thread(target=prepare_probe), threading.Thread(target=scene_probe)]
        for probe in probes:
            probe.start()
        result = run_clients(url, participants, pairs, client_cache, folder, arm, think)
        ready_after = time.perf_counter() - started
        stop.set()
        for probe in probes:
            probe.join()
    view.close()
    store.close()
    latencies = result["latencies"]
    scenes = np.asarray(result["scene_s"])
    print(f"\n== {name}: {participants} simulated participants at once"
          f"{', each with the 3D view open' if arm else ', no 3D view'}{' (cold cache)' if cold else ''}"
          f"{f', paced as people ({think:g} s a screen)' if think else ', as fast as the server answers'} ==")
    print(f"  whole study: {result['seconds']:.1f} s; {len(latencies)} requests, "
          f"{len(latencies) / result['seconds']:.0f} a second")
    print(f"  every request        {quantiles(latencies)}")
    print(f"  inside the server    {quantiles(inside)}")
    by: dict[str, list[float]] = {}
    for endpoint, seconds in zip(result["endpoints"], latencies):
        by.setdefault(endpoint, []).append(seconds)
    for endpoint, seconds in sorted(by.items(), key=lambda kv: -np.percentile(kv[1], 99)):
        print(f"    {endpoint:<52} {quantiles(seconds)}")
    if while_preparing:
        print(f"  while preparing      {quantiles(while_preparing)} (experimenter's list and /api/ready)")
    if arm:
        print(f"  first 3D view frame  {quantiles(scenes[np.isfinite(scenes)])}; "
              f"{int((~np.isfinite(scenes)).sum())} views got none")
        print(f"  3D scene built       {quantiles(view.scene_seconds)} (from the tab's camera message; one at a time)")
    print(f"  3D views open at once: at most {most_scenes}; mix-ups: {len(mixups)}"
          + (f" (first: {mixups[0]})" if mixups else ""))
    print(f"  server process: peak memory {peak_mib():.0f} MiB, now {rss_mib():.0f} MiB; "
          f"{ready_after:.1f} s from start to the last participant done")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5000, help="start-goal pairs of the FR3 pool (default: 5000)")
    parser.add_argument("--participants", type=int, default=50, help="phase 2's participants (default: 50)")
    parser.add_argument("--quick", action="store_true", help="500 pairs and 20 participants in phase 2")
    parser.add_argument("--phases", default="1,2,3", help="which phases to run (default: 1,2,3)")
    parser.add_argument("--think", type=float, default=1.0,
                        help="phases 1 and 2: seconds a simulated person spends on a screen on average (default: 1)")
    args = parser.parse_args()
    if args.quick:
        args.pairs, args.participants = 500, 20
    with tempfile.TemporaryDirectory(prefix="asq-load-") as tmp:
        folder = Path(tmp)
        client_cache, server_cache = folder / "client-cache", folder / "server-cache"
        print(f"FR3 pool of {args.pairs} pairs; the simulated participants' own cache is warmed first", flush=True)
        subprocess.run([sys.executable, "-c", "import sys; from asqrl.envs import get_environment; "
                        "get_environment('franka', pairs=int(sys.argv[1])).make_pool()", str(args.pairs)],
                       env={**os.environ, "ASQ_CACHE_DIR": str(client_cache)}, check=True)
        os.environ["ASQ_CACHE_DIR"] = str(server_cache)  # empty: the server starts cold
        phases = args.phases.split(",")

        def cold() -> bool:  # nothing cached yet: this phase's server builds the pool and learns the rollouts
            return not server_cache.exists() or not any(server_cache.iterdir())

        if "1" in phases:  # the first case: 12 at once, the server starting cold
            phase(folder, "phase 1", 12, args.pairs, client_cache, cold=cold(), think=args.think)
        if "2" in phases:
            phase(folder, "phase 2", args.participants, args.pairs, client_cache, cold=cold(), think=args.think)
        if "3" in phases:  # no pauses at all: how much the server takes (its throughput), not how people load it
            phase(folder, "phase 3", args.participants, args.pairs, client_cache, cold=cold(), think=0.0)
    print("\nGoal: p99 under 250 ms for every request, 12 on a cold cache and 50 at once.")


if __name__ == "__main__":
    main()
