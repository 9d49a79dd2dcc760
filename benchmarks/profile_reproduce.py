"""Where `asq reproduce` spends its time, per setting, and how many IRL runs each part makes.

Runs :func:`asqrl.experiments.reproduce.reproduce` in this process (``--quick`` for the
CI sizes, else full scale) in a fresh cache folder unless ``--cache`` is given, and
attributes wall time to five parts per setting: pools (``make_pool``), references
(relevance filtering and the reference distributions), tuning (β on the validation
split), episodes (the test sweep) and figures. Every call of
:meth:`asqrl.irl.WeightedMaxEntIRL.fit_many` is recorded, in forked workers too, with
the number of problems it was given, the distinct runs it solved
(``BatchFit.unique_runs``) and the content key of each distinct run (its data term,
β groups and shares, the sample set and the Adam settings), so the table also says
how many runs repeat *across* batches: between episodes of a sweep, between tuning
candidates, and between the tuning and the sweep. Those counts are what a
sweep-wide "learn each distinct input once" would save.

``python benchmarks/profile_reproduce.py --quick`` (about a minute);
``python benchmarks/profile_reproduce.py --jobs 2`` (full scale, several minutes).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import resource
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

PARTS = ("pools", "references", "tuning", "episodes", "figures")


class Profile:
    """Wall time per (setting, part), innermost part wins; IRL calls logged to a file (forked workers append)."""

    def __init__(self, log: Path) -> None:
        self.log = log
        self.setting = ""
        self.stack: list[str] = []
        self.seconds: dict[tuple[str, str], float] = defaultdict(float)
        self.overhead = 0.0  # time spent computing the run keys, subtracted from the parts

    @contextlib.contextmanager
    def part(self, name: str):
        if self.stack:  # nested (the tuning's sweeps): the outer part keeps the time
            self.stack.append(self.stack[-1])
            try:
                yield
            finally:
                self.stack.pop()
            return
        self.stack.append(name)
        start, overhead = time.perf_counter(), self.overhead
        try:
            yield
        finally:
            self.stack.pop()
            self.seconds[self.setting, name] += time.perf_counter() - start - (self.overhead - overhead)

    def wrap(self, fn, name: str):
        def wrapped(*args, **kwargs):
            with self.part(name):
                return fn(*args, **kwargs)
        return wrapped

    def record_fit(self, problems, sample_phi, irl, unique: int, seconds: float, cpu: float) -> None:
        from asqrl.irl import _reduce

        start = time.perf_counter()
        import numpy as np

        sample_phi = np.asarray(sample_phi, dtype=float)
        base = hashlib.sha256(np.ascontiguousarray(sample_phi).tobytes() + repr((irl.n_iter, irl.lr)).encode())
        batch = _reduce(problems, sample_phi)
        keys = []
        for r in range(len(batch.data)):
            rows = batch.owner == r
            h = base.copy()
            h.update(batch.data[r].tobytes() + batch.beta[rows].tobytes() + batch.share[rows].tobytes())
            keys.append(h.hexdigest()[:20])
        line = json.dumps({"setting": self.setting, "part": self.stack[-1] if self.stack else "other",
                           "problems": len(problems), "unique": unique, "keys": keys, "seconds": seconds,
                           "cpu": cpu})
        with open(self.log, "a", encoding="utf-8") as f:  # one short append per call: whole lines even from several processes
            f.write(line + "\n")
        self.overhead += time.perf_counter() - start


def install(profile: Profile) -> None:
    import asqrl.experiments.experiment as experiment
    import asqrl.experiments.reproduce as reproduce
    from asqrl.irl import WeightedMaxEntIRL

    original_fit_many = WeightedMaxEntIRL.fit_many

    def fit_many(self, problems, sample_phi):
        start, cpu = time.perf_counter(), time.process_time()
        result = original_fit_many(self, problems, sample_phi)
        profile.record_fit(problems, sample_phi, self, result.unique_runs, time.perf_counter() - start,
                           time.process_time() - cpu)
        return result

    WeightedMaxEntIRL.fit_many = fit_many

    original_get_environment = reproduce.get_environment

    def get_environment(name, **options):
        env = original_get_environment(name, **options)
        profile.setting = next(s.name for s in reproduce.settings(True)
                               if s.env == name and s.options.get("features") == options.get("features"))
        object.__setattr__(env, "make_pool", profile.wrap(env.make_pool, "pools"))
        return env

    reproduce.get_environment = get_environment
    for name in ("build_or_load", "cached_references", "cached_joint_references", "resolve_relevance",
                 "relevance_prior"):
        setattr(experiment, name, profile.wrap(getattr(experiment, name), "references"))
    experiment.tuned_rationality = profile.wrap(experiment.tuned_rationality, "tuning")
    experiment.run_sweep = profile.wrap(experiment.run_sweep, "episodes")
    reproduce.plot_results = profile.wrap(reproduce.plot_results, "figures")


def table(profile: Profile, total: float, seconds_per_setting: dict[str, float]) -> str:
    calls = [json.loads(line) for line in profile.log.read_text(encoding="utf-8").splitlines()] if profile.log.exists() else []
    lines = [f"{'setting':10s} {'part':10s} {'seconds':>8s} {'share':>6s} {'batches':>7s} {'problems':>8s} "
             f"{'solved':>7s} {'distinct':>8s} {'IRL s':>7s} {'IRL cpu':>7s}"]
    seen_anywhere: dict[str, set[str]] = defaultdict(set)  # setting -> keys solved so far (tuning first, then sweep)
    sums = defaultdict(float)
    for setting in seconds_per_setting:
        for part in PARTS:
            mine = [c for c in calls if c["setting"] == setting and c["part"] == part]
            keys = [k for c in mine for k in c["keys"]]
            distinct = set(keys) - seen_anywhere[setting]
            seen_anywhere[setting] |= set(keys)
            s = profile.seconds.get((setting, part), 0.0)
            row = (len(mine), sum(c["problems"] for c in mine), sum(c["unique"] for c in mine), len(distinct),
                   sum(c["seconds"] for c in mine), sum(c["cpu"] for c in mine))
            for name, v in zip(("seconds", "batches", "problems", "solved", "distinct", "irl", "cpu"), (s, *row)):
                sums[name] += v
            lines.append(f"{setting:10s} {part:10s} {s:8.1f} {s / total:6.1%} {row[0]:7d} {row[1]:8d} {row[2]:7d} "
                         f"{row[3]:8d} {row[4]:7.1f} {row[5]:7.1f}")
        lines.append(f"{setting:10s} {'(all)':10s} {seconds_per_setting[setting]:8.1f}")
    lines.append(f"{'total':10s} {'':10s} {total:8.1f} {'':6s} {int(sums['batches']):7d} {int(sums['problems']):8d} "
                 f"{int(sums['solved']):7d} {int(sums['distinct']):8d} {sums['irl']:7.1f} {sums['cpu']:7.1f}")
    lines += ["", "problems: given to fit_many; solved: BatchFit.unique_runs (distinct within its batch);",
              "distinct: not solved before anywhere in the setting (tuning counted first, then the sweep); IRL s: "
              "wall time inside fit_many and IRL cpu its CPU time",
              "(all threads of the process; summed over processes). On a shared machine the CPU times are the ones",
              "to compare."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the CI sizes (asq reproduce --quick)")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--seeds", type=int)
    parser.add_argument("--precision", default="float32", choices=("float32", "float64"),
                        help="the IRL engine's precision (default: float32, the command's)")
    parser.add_argument("--samples", type=int, help="log Z on N training trajectories (default: all, the command's)")
    parser.add_argument("--cache", help="cache folder to use (default: a fresh one, so everything is computed)")
    parser.add_argument("--out", help="write the outputs here instead of a temporary folder")
    args = parser.parse_args()
    import asqrl.cli  # noqa: F401  (as `asq` does: one BLAS thread unless OPENBLAS_NUM_THREADS says otherwise)

    with tempfile.TemporaryDirectory() as scratch:
        os.environ["ASQ_CACHE_DIR"] = args.cache or str(Path(scratch) / "cache")
        profile = Profile(Path(scratch) / "irl.jsonl")
        install(profile)
        from asqrl.experiments.reproduce import reproduce

        out = Path(args.out) if args.out else Path(scratch) / "out"
        start = time.perf_counter()
        info = reproduce(out, quick=args.quick, jobs=args.jobs, progress=False, seeds=args.seeds,
                         precision=args.precision, samples=args.samples)
        total = time.perf_counter() - start
        usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        cpu = sum(u.ru_utime + u.ru_stime for u in usage)
        samples = f", log Z on {args.samples} samples" if args.samples else ""
        print(f"asq reproduce{' --quick' if args.quick else ''}, --jobs {args.jobs}, "
              f"{'cache ' + args.cache if args.cache else 'fresh cache'}, {args.precision}{samples}: "
              f"{total:.1f} s wall, {cpu:.1f} s CPU (this process and its workers)")
        print(table(profile, total, {name: s["seconds"] for name, s in info["settings"].items()}))
        if args.out:
            (out / "profile.txt").write_text(table(profile, total, {n: s["seconds"]
                                                                    for n, s in info["settings"].items()}) + "\n",
                                           encoding="utf-8")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
