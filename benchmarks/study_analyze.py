"""`asq study analyze` on a 12-participant study: how long the whole analysis takes, and its learning part.

A study of 12 simulated participants is run in this process through the real
server (uvicorn on 127.0.0.1) on the full FR3 pool (5000 pairs, cached after the
first run), exported, then analysed with the paper's 100 repeats. Printed: the
wall time of the analysis three ways (float64 on one process, float64 on
``--jobs`` processes, ``--precision float32`` on as many), how far float32 moves
each participant's improvement and the models' F, the number of IRL runs
(participant × condition × task × {weighted, unweighted} plus the baselines,
per repeat), the learning time per
repeat, and the same analysis with the batched engine replaced by one ``fit`` per
run on a few repeats (the ratio is what batching buys).

Run: `.venv/bin/python benchmarks/study_analyze.py [--repeats 100] [--samples 2000] [--jobs 2]`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

TARGET_S = 30.0  # issue 25: 12 participants x 100 repeats


def simulated_export(folder: Path, participants: int, seed: int = 0) -> Path:
    from asqrl.envs import get_environment
    from asqrl.study.export import export
    from asqrl.study.protocol import default_protocol, load_protocol
    from asqrl.study.server import create_app, running
    from asqrl.study.simulate import simulate
    from asqrl.study.store import Store

    (folder / "study.toml").write_text(default_protocol(), encoding="utf-8")
    protocol = load_protocol(folder / "study.toml")
    env = get_environment("franka")
    store = Store(folder / "study.sqlite")
    app = create_app(protocol, store, env.arm, "bench", default_protocol(), env)
    with running(app) as url:
        simulate(url, "bench", participants, seed)
    export(store, folder / "export")
    store.close()
    return folder / "export"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--jobs", type=int, default=2, help="worker processes of the parallel rounds")
    parser.add_argument("--plain-repeats", type=int, default=2, help="repeats timed with one fit() per run")
    args = parser.parse_args()

    from asqrl import irl
    from asqrl.envs import get_environment
    from asqrl.study.analysis import StudyData, analyze, reward_improvement

    env = get_environment("franka")
    start = time.perf_counter()
    pool = env.make_pool()
    print(f"FR3 pool: {len(pool.phi_all)} trajectories ({len(pool.phi('train'))} training), "
          f"{time.perf_counter() - start:.1f} s to load or generate")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        data_dir = simulated_export(Path(tmp), args.participants)
        print(f"simulated study, {args.participants} participants: {time.perf_counter() - start:.1f} s")
        data = StudyData.load(data_dir)
        practice = {t.name for t in data.protocol.tasks if t.practice}
        cells = len({(d["participant"], d["condition"], d["task"]) for d in data.demonstrations
                     if d["task"] not in practice})
        tasks = sum(not t.practice for t in data.protocol.tasks)
        runs = args.repeats * (2 * cells + tasks)  # weighted and unweighted per cell, one baseline per task
        from asqrl.experiments.executors import LocalProcesses

        results, totals = {}, {}
        for precision, jobs in (("float64", 1), ("float64", args.jobs), ("float32", args.jobs)):  # side by side
            start = time.perf_counter()
            results[precision, jobs] = analyze(data, env, pool, Path(tmp) / f"{precision}-{jobs}", args.repeats,
                                               "python", 0, args.samples, precision=precision,
                                               executor=LocalProcesses(jobs))
            totals[precision, jobs] = time.perf_counter() - start
            print(f"analyze --precision {precision} --jobs {jobs}, {args.repeats} repeats, sample set "
                  f"{args.samples}: {totals[precision, jobs]:.1f} s ({runs} IRL runs of {env.n_iter} iterations; "
                  f"{totals[precision, jobs] / args.repeats:.2f} s per repeat; target {TARGET_S:.0f} s, ratio "
                  f"{totals[precision, jobs] / TARGET_S:.2f})")
        one, exact, fast = (results[k] for k in (("float64", 1), ("float64", args.jobs), ("float32", args.jobs)))
        print(f"--jobs {args.jobs} against --jobs 1: {totals['float64', 1] / totals['float64', args.jobs]:.2f}x "
              f"faster, the same improvements: {one['reward_improvement'] == exact['reward_improvement']}")
        moved = max(abs(x[c] - y[c]) for x, y in zip(exact["reward_improvement"], fast["reward_improvement"])
                    for c in ("weighted", "unweighted", "rule"))
        print(f"float32 against float64 (--jobs {args.jobs}): "
              f"{totals['float64', args.jobs] / totals['float32', args.jobs]:.2f}x faster; largest move of a "
              f"participant's improvement {moved:.2g}")
        for variant in exact["reward"]:
            a, b = exact["reward"][variant].get("anova", {}), fast["reward"][variant].get("anova", {})
            if a and b:
                print(f"  {variant:14s} F {a['F']:8.3f} -> {b['F']:8.3f}, p {a['p']:.3g} -> {b['p']:.3g}; "
                      f"verdict at 0.05 {'unchanged' if (a['p'] < 0.05) == (b['p'] < 0.05) else 'CHANGED'}")

        calls = []
        original = irl.WeightedMaxEntIRL.fit_many

        def one_at_a_time(self, problems, sample_phi):  # the plain path: every run alone
            import numpy as np

            calls.append(len(problems))
            fits = [original(self, [p], sample_phi) for p in problems]
            return irl.BatchFit(np.vstack([f.theta for f in fits]), np.vstack([f.loss for f in fits]), len(fits))

        irl.WeightedMaxEntIRL.fit_many = one_at_a_time
        try:
            start = time.perf_counter()
            reward_improvement(data, env, pool, args.plain_repeats, 0, args.samples)
            plain = (time.perf_counter() - start) / args.plain_repeats
        finally:
            irl.WeightedMaxEntIRL.fit_many = original
        start = time.perf_counter()
        reward_improvement(data, env, pool, args.plain_repeats, 0, args.samples)
        batched = (time.perf_counter() - start) / args.plain_repeats
        print(f"learning per repeat ({calls[0]} runs): batched {batched:.2f} s, one fit per run {plain:.2f} s, "
              f"ratio {plain / batched:.1f}x")


if __name__ == "__main__":
    main()
