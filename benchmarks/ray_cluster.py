"""The Ray path's overhead against the local one: the same sweep, side by side, on this machine.

`asq reproduce --quick` (every setting, fresh output folders so nothing is reused)
is timed with the local executor (2 forked workers) and on a Ray cluster of this
machine (`ray start --head --num-cpus 2` on 127.0.0.1, started and stopped here),
alternating, ``--rounds`` times each; medians and their ratio are printed, and the
two runs' results.csv are compared byte for byte.

Run: `.venv/bin/python benchmarks/ray_cluster.py [--rounds 2]`.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY_CLI = [sys.executable, "-c", "from ray.scripts.scripts import main; main()"]


def timed_reproduce(out: Path, extra: list[str], env: dict) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "asqrl.cli", "reproduce", "--quick", "--quiet", "--out", str(out), *extra],
                   env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "OPENAI_BASE_URL", "ASQ_LLM_MODEL")}
    temp = Path(tempfile.mkdtemp(prefix="asqray", dir="/tmp"))
    work = Path(tempfile.mkdtemp(prefix="asq-ray-bench-"))
    try:
        started = subprocess.run([*RAY_CLI, "start", "--head", "--port", "0", "--num-cpus", "2", "--node-ip-address",
                                  "127.0.0.1", "--temp-dir", str(temp), "--include-dashboard", "false",
                                  "--disable-usage-stats"], env=env, capture_output=True, text=True, check=True)
        address = re.search(r"--address='([^']+)'", started.stdout + started.stderr).group(1)
        local, cluster = [], []
        for r in range(args.rounds):
            local.append(timed_reproduce(work / f"local{r}", ["--jobs", "2"], env))
            cluster.append(timed_reproduce(work / f"ray{r}", ["--executor", "ray", "--ray-address", address], env))
            print(f"round {r + 1}: local {local[-1]:.1f} s, Ray cluster {cluster[-1]:.1f} s", flush=True)
        same = (work / "local0" / "results.csv").read_bytes() == (work / "ray0" / "results.csv").read_bytes()
        lm, cm = statistics.median(local), statistics.median(cluster)
        print(f"asq reproduce --quick, median of {args.rounds}: local (2 workers) {lm:.1f} s, Ray cluster "
              f"(2 CPUs) {cm:.1f} s, ratio {cm / lm:.2f}; results.csv identical: {same}")
    finally:
        subprocess.run([*RAY_CLI, "stop", "--force"], env=env, capture_output=True)
        shutil.rmtree(temp, ignore_errors=True)
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
