"""The 3D view under a crowd and a flood: a bystander's drag echo, a take's sample rate, and SIGTERM.

`asq study serve` runs in its own process on 127.0.0.1 (the default study, the
FR3); this process is the load generator, every participant a websocket through
the relay as a browser tab is. The drag echo is the time from one gizmo update a
bystander sends to the next frame of its own scene that moves its arm. Phases:

1. **idle**: the bystander alone (one update every 0.1 s, each once the last was
   answered).
2. **12 dragging at 30 Hz**: twelve others drag back and forth, an update every
   1/30 s each, one of them recording a take through the API, while the bystander
   drags; the take's samples a second (its fixed rate) and its distinct poses a
   second (how often the IK answered that dragger) are printed.
3. **a flood**: one participant sends 30,000 gizmo updates as fast as the socket
   takes them, then disconnects; the bystander's echo during and after.
4. **SIGTERM** right after another such flood, still connected: seconds to exit.

Run: `.venv/bin/python benchmarks/arm_fairness.py [--seconds 8]`. Loopback only.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "study"))

from study_helpers import echo, gizmo_message, open_view  # noqa: E402

ADMIN = {"X-Admin-Token": "admin-secret"}


def percentiles(values: list[float]) -> str:
    done = [v for v in values if v is not None]
    lost = len(values) - len(done)
    if not done:
        return f"no answer ({lost} lost)"
    p50, p99 = np.percentile(done, [50, 99]) * 1000
    return f"p50 {p50:.0f} ms, p99 {p99:.0f} ms, n {len(done)}" + (f", {lost} unanswered in 2 s" if lost else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="length of the 12-participant phase")
    args = parser.parse_args()
    import httpx

    from asqrl.cli import main as asq
    from asqrl.envs import get_environment

    folder = Path(tempfile.mkdtemp(prefix="asq-arm-"))
    asq(["study", "init", "--out", str(folder / "study.toml")])
    ends = get_environment("franka", pairs=60).arm.scene.endpoints
    start, goal = np.asarray(ends.start, dtype=float), np.asarray(ends.targets["D"], dtype=float)
    # back and forth between the start and target D, never quite at the start, where the cup already is
    path = [start + s * (goal - start) for s in np.abs(np.sin(np.linspace(0.3, 12.3, 600)))]
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([sys.executable, "-m", "asqrl.cli", "study", "serve", "--study", str(folder / "study.toml"),
                               "--db", str(folder / "study.sqlite"), "--port", str(port), "--pairs", "60"],
                              env={**os.environ, "ASQ_STUDY_ADMIN_TOKEN": "admin-secret"},
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            try:
                httpx.get(f"{url}/api/ready", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.2)
        http = httpx.Client(base_url=url, timeout=30)

        def join() -> tuple[dict, str]:
            person = http.post("/api/admin/participants", headers=ADMIN).json()
            return person, http.post("/api/arm", headers={"X-Token": person["token"], "X-Tab": "t"}).json()["view"]

        async def run() -> None:
            bystander, view = join()
            me, mine = await open_view(url, view)

            step = iter(range(1, 10**9))  # the bystander's next point: always a new one, or the arm would not move

            async def probe() -> float | None:
                return await echo(me, gizmo_message(mine, path[next(step) % len(path)]), 2.0)

            async def echoes(seconds: float) -> list[float]:
                out, end = [], time.monotonic() + seconds
                while time.monotonic() < end:
                    out.append(await probe())
                    await asyncio.sleep(0.1)
                return out

            print("idle: bystander's echo", percentiles(await echoes(3.0)), flush=True)

            others = [await open_view(url, join()[1]) for _ in range(12)]

            async def drag(ws, owner, seconds: float, offset: int) -> None:
                end, k = time.monotonic() + seconds, offset
                while time.monotonic() < end:
                    await ws.send(gizmo_message(owner, path[k % len(path)]))
                    k += 1
                    await asyncio.sleep(1 / 30)

            async def drain(ws) -> None:
                try:
                    async for _ in ws:
                        pass
                except Exception:  # closed
                    pass

            recorder, view = join()  # one of the twelve records a take meanwhile
            headers = {"X-Token": recorder["token"], "X-Tab": "t"}
            others[0] = await open_view(url, view)
            drains = [asyncio.create_task(drain(ws)) for ws, _ in others]
            await asyncio.to_thread(http.post, "/api/arm/record", headers=headers, json={"action": "start"})
            draggers = [asyncio.create_task(drag(ws, o, args.seconds, 40 * i)) for i, (ws, o) in enumerate(others)]
            crowd = await echoes(args.seconds)
            await asyncio.gather(*draggers)
            await asyncio.to_thread(http.post, "/api/arm/record", headers=headers, json={"action": "stop"})
            take = (await asyncio.to_thread(http.get, "/api/arm/take", headers=headers)).json()
            t, q = np.array(take["t"]), np.array(take["q"])
            distinct = 1 + int(np.count_nonzero(np.any(np.abs(np.diff(q, axis=0)) > 1e-9, axis=1)))
            print("12 dragging at 30 Hz: bystander's echo", percentiles(crowd), flush=True)
            print(f"  a dragger's take: {len(t)} samples over {t[-1]:.2f} s = {(len(t) - 1) / t[-1]:.1f} "
                  f"samples/s; {distinct / t[-1]:.1f} distinct poses/s", flush=True)
            for ws, _ in others:
                await ws.close()
            await asyncio.gather(*drains)

            async def flood(ws, owner, n: int) -> float:
                begin = time.monotonic()
                for k in range(n):
                    await ws.send(gizmo_message(owner, path[k % len(path)]))
                return time.monotonic() - begin

            flooder, owner = await open_view(url, join()[1])
            flooding = asyncio.create_task(flood(flooder, owner, 30_000))
            during = []
            while not flooding.done():
                during.append(await probe())
                await asyncio.sleep(0.1)
            sent = await flooding
            await flooder.close()
            print(f"a flood of 30,000 updates (sent in {sent:.1f} s): bystander's echo during",
                  percentiles(during), flush=True)
            print("  and after", percentiles(await echoes(3.0)), flush=True)
            flooder, owner = await open_view(url, join()[1])
            await flood(flooder, owner, 30_000)
            server.send_signal(signal.SIGTERM)
            begin = time.monotonic()
            while server.poll() is None and time.monotonic() - begin < 60:
                await asyncio.sleep(0.02)
            print(f"SIGTERM right after another flood: exited in {time.monotonic() - begin:.2f} s "
                  f"(status {server.poll()})", flush=True)

        asyncio.run(run())
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)


if __name__ == "__main__":
    main()
