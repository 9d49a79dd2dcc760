"""`asq study power` at the issue's size: wall time of the command, and where one study's time goes.

Runs `asq study power --participants 6,12,24 --simulations 200` (by default) as a
user would, in a subprocess, and prints its wall time against the 5-minute target.
Then, in this process and on one core, it times a few simulated studies of each
size part by part: simulating the participants' demonstrations, learning
(`study_improvements`, which also simulates), and the mixed model. Learning
alone is the second figure minus the first.

Run: `.venv/bin/python benchmarks/study_power.py [--simulations 200] [--repeats 1] [--jobs 2] [--precision float32]
[--split 5]`.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

TARGET_S = 300.0  # issue 25: 6, 12 and 24 participants, 200 simulations, one repeat, 2 cores


def split(participants: list[int], studies: int, repeats: int) -> None:

    from asqrl.envs import get_environment
    from asqrl.study.power import (Learner, Plan, read_study, served_rewards, simulate_cells, study_improvements,
                                   study_streams)
    from asqrl.study.tables import lmm, mean_over_tasks

    protocol, model = read_study(None)
    env = get_environment(protocol.environment)
    pool = env.make_pool()
    learner = Learner.of(env)
    plan = Plan(repeats, 2000, "served", served_rewards(protocol, env, pool))
    print(f"one core, {studies} studies of each size, {repeats} repeat(s), seconds per study:")
    print("    N  simulate  learn  mixed model")
    for n in participants:
        start = time.perf_counter()
        for s in range(studies):
            simulate_cells(protocol, model, learner, pool, n, study_streams(0, n, s)[0])
        simulated = (time.perf_counter() - start) / studies
        start = time.perf_counter()
        rule = study_improvements(protocol, model, learner, pool, plan, n, range(studies), 0)
        learned = (time.perf_counter() - start) / studies - simulated
        start = time.perf_counter()
        for s in range(studies):
            rows = [{"participant": k[1], "condition": k[2], "position": k[3], "rule": v}
                    for k, v in rule.items() if k[0] == s]
            lmm(mean_over_tasks(rows, "rule"), "rule", protocol.condition_names, "python")
        mixed = (time.perf_counter() - start) / studies
        print(f"  {n:3d}  {simulated:8.3f}  {learned:5.3f}  {mixed:11.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", default="6,12,24")
    parser.add_argument("--simulations", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--precision", default="float32", choices=("float64", "float32"),
                        help="the engine (default: float32, the command's)")
    parser.add_argument("--split", type=int, default=5, help="studies of each size timed part by part (0: none)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "asqrl.cli", "study", "power", "--participants", args.participants,
                   "--simulations", str(args.simulations), "--repeats", str(args.repeats), "--jobs", str(args.jobs),
                   "--precision", args.precision, "--quiet", "--out", out]
        start = time.perf_counter()
        result = subprocess.run(command, check=True, capture_output=True, text=True,
                                env={**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")})
        total = time.perf_counter() - start
    print(result.stdout.strip())
    print(f"asq study power --participants {args.participants} --simulations {args.simulations} --repeats "
          f"{args.repeats} --jobs {args.jobs} --precision {args.precision}: {total:.1f} s ({total / 60:.1f} min; "
          f"target {TARGET_S:.0f} s at one repeat, ratio {total / TARGET_S:.2f})")
    if args.split:
        split([int(n) for n in args.participants.split(",")], args.split, args.repeats)


if __name__ == "__main__":
    main()
