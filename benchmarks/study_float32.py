"""Does float32 change a study's analysis? Simulated 12-person studies analysed both ways, side by side.

For each ``--seeds`` value a study of ``--participants`` simulated people is run
through the real server on the full FR3 pool (as in ``benchmarks/study_analyze.py``)
and analysed with the paper's 100 repeats in float64 and in float32. Printed per
study: both wall times, the largest move of any participant's improvement
(weighted, unweighted, rule) and each model's F and p with its verdict at 0.05.
This is the evidence behind float32 as the study commands' default.

Run: `.venv/bin/python benchmarks/study_float32.py [--seeds 0,1,2] [--repeats 100] [--jobs 2]`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from study_analyze import simulated_export


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2", help="simulated studies' seeds, comma-separated")
    parser.add_argument("--participants", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()

    from asqrl.envs import get_environment
    from asqrl.experiments.executors import LocalProcesses
    from asqrl.study.analysis import StudyData, analyze

    env = get_environment("franka")
    pool = env.make_pool()
    worst = 0.0
    for seed in (int(s) for s in args.seeds.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            data = StudyData.load(simulated_export(Path(tmp), args.participants, seed))
            result, seconds = {}, {}
            for precision in ("float64", "float32"):
                start = time.perf_counter()
                result[precision] = analyze(data, env, pool, Path(tmp) / precision, args.repeats, "python", 0,
                                            2000, precision=precision, executor=LocalProcesses(args.jobs))
                seconds[precision] = time.perf_counter() - start
        exact, fast = result["float64"], result["float32"]
        moved = max(abs(x[c] - y[c]) for x, y in zip(exact["reward_improvement"], fast["reward_improvement"])
                    for c in ("weighted", "unweighted", "rule"))
        worst = max(worst, moved)
        print(f"study seed {seed}: float64 {seconds['float64']:.1f} s, float32 {seconds['float32']:.1f} s "
              f"({seconds['float64'] / seconds['float32']:.2f}x); largest move of an improvement {moved:.3g}")
        for variant in exact["reward"]:
            a, b = exact["reward"][variant].get("anova", {}), fast["reward"][variant].get("anova", {})
            if a and b:
                same = (a["p"] < 0.05) == (b["p"] < 0.05)
                print(f"  {variant:14s} F {a['F']:8.3f} -> {b['F']:8.3f}, p {a['p']:.3g} -> {b['p']:.3g}; "
                      f"verdict at 0.05 {'unchanged' if same else 'CHANGED'}")
    print(f"largest move over all studies: {worst:.3g}")


if __name__ == "__main__":
    main()
