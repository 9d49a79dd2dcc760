"""``asq study analyze`` and ``asq study power``: the study's analysis, and how many participants it needs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import AsqError
from .arguments import add_precision_argument, add_run_arguments, int_at_least, int_list, run_resources


def cmd_study_analyze(args: argparse.Namespace) -> int:
    from ..envs.base import get_environment
    from ..experiments.executors import make_executor
    from ..study.analysis import StudyData, analyze
    from ..study.tables import f_text, p_text

    data = StudyData.load(args.data)
    env = get_environment(data.protocol.environment, **({"pairs": args.pairs} if args.pairs else {}))
    pool = env.make_pool()
    jobs, address = run_resources(args)
    result = analyze(data, env, pool, args.out, args.repeats, args.engine, args.seed, args.samples,
                     progress=not (args.json or args.quiet), position=args.position, baseline=args.baseline,
                     include_practice=args.include_practice, precision=args.precision,
                     executor=make_executor(args.executor, jobs, address))
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    rule = result["reward"]["rule"]
    print(f"model: {result['model']}; tasks {', '.join(result['tasks'])}; baseline {result['baseline']}")
    print(f"reward improvement ({result['participants']} participants, {args.repeats} repeat"
          f"{'s' if args.repeats != 1 else ''}): "
          f"{f_text(rule.get('anova'))}" + (f" (not fitted: {rule['error']})" if "error" in rule else ""))
    for e in rule.get("emmeans", []):
        print(f"  {e['level']:<12} M = {e['emmean']:+.3f}  SE = {e['se']:.3f}")
    for condition, tests in result["weighted_vs_unweighted"].items():
        said = [f"t({t['df']}) = {t['t']:.2f}, {p_text(t['p'])} ({label})" for name, label in
                (("pairs", "participant × task, the paper's"), ("participants", "per participant")) if
                (t := tests.get(name))]
        print(f"{condition}, weighted against unweighted: {'; '.join(said)}")
    print(f"raw TLX: {f_text(result['workload']['raw_tlx'].get('anova'))}")
    pref = result["preference"]
    if pref["test"]:
        print(f"preference: {', '.join(f'{c} {n}' for c, n in pref['counts'].items())}; exact multinomial "
              f"{p_text(pref['test']['p'])}")
    print(f"wrote {Path(args.out) / 'report.md'}, analysis.json, reward_improvement.csv and "
          f"{len(result['figures'])} figures")
    return 0


def cmd_study_power(args: argparse.Namespace) -> int:
    from ..envs.base import get_environment
    from ..experiments.executors import make_executor
    from ..files import write_rows
    from ..study.power import PAPER_F, calibrate, parse_grid, plot_power, power, read_study

    if not 0 < args.alpha < 1:
        raise AsqError(f"--alpha must be between 0 and 1, got {args.alpha}")
    grid = parse_grid(args.calibrate) if args.calibrate else None
    protocol, model = read_study(args.study or None)
    env = get_environment(protocol.environment, **({"pairs": args.pairs} if args.pairs else {}))
    pool = env.make_pool()
    jobs, address = run_resources(args)
    options = dict(simulations=args.simulations, alpha=args.alpha, seed=args.seed, sample_set=args.samples,
                   progress=not (args.json or args.quiet), executor=make_executor(args.executor, jobs, address),
                   repeats=args.repeats, baseline=args.baseline, precision=args.precision)
    out = Path(args.out)
    if grid is not None:
        name, values = grid
        rows = calibrate(protocol, model, env, pool, name, values, args.participants, **options)
        out.mkdir(parents=True, exist_ok=True)
        write_rows(out / "calibration.csv", rows)
        if args.json:
            print(json.dumps(rows, indent=1))
            return 0
        print(f"median F of the condition effect on reward improvement by {name} ({args.simulations} simulated "
              f"studies each, {args.repeats} repeat(s), --baseline {args.baseline}; the paper: F(2, 22) = {PAPER_F} "
              f"at N = 12):")
        for r in rows:
            print(f"  {name} = {r['value']:<8g} N = {r['participants']:>3}: median F {r['median_F']:8.2f}, power "
                  f"{r['power']:.3f} ± {r['mc_se']:.3f}" + ("  <- closest to the paper's F" if r["closest"] else ""))
        print(f"wrote {out / 'calibration.csv'}")
        return 0
    rows = power(protocol, model, env, pool, args.participants, **options)
    out.mkdir(parents=True, exist_ok=True)
    write_rows(out / "power.csv", rows)
    plot_power(rows, out / "power.png", args.alpha)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"power to detect the condition effect on reward improvement (p < {args.alpha:g}), "
          f"{args.simulations} simulated studies each, {args.repeats} learning repeat(s), --baseline {args.baseline}:")
    for r in rows:
        print(f"  N = {r['participants']:>3}: {r['power']:.3f} ± {r['mc_se']:.3f} (Monte Carlo SE); "
              f"median p {r['median_p']:.3g}, median F {r['median_F']:.2f}"
              + (f"; {r['failed']} not fitted" if r["failed"] else ""))
    print(f"wrote {out / 'power.csv'} and {out / 'power.png'}")
    return 0


def add_analyze(study_sub) -> None:
    ana = study_sub.add_parser("analyze", help="the study's analysis as the paper ran it",
                               description="Analyse `asq study export`'s files as the paper did: reward improvement "
                                           "(learned from each participant's demonstrations, repeated, median), "
                                           "mixed models for reward, workload and duration, the preference test, "
                                           "emphasis and demonstration statistics; writes report.md, "
                                           "analysis.json and the figures.")
    ana.add_argument("--data", required=True, help="the folder `asq study export` wrote")
    ana.add_argument("--out", required=True, help="where to write the report, the tables and the figures")
    ana.add_argument("--repeats", type=int_at_least(1), default=100,
                     help="repeats of reward learning, of which the median is taken (default: 100, the paper's)")
    ana.add_argument("--samples", type=int_at_least(20), default=2000,
                     help="training trajectories drawn afresh per repeat as MaxEnt's sample set (default: 2000)")
    ana.add_argument("--engine", choices=("python", "r"), default="python",
                     help="fit the mixed models in Python (default) or in R (lme4, lmerTest, emmeans)")
    ana.add_argument("--seed", type=int, default=0, help="random seed of the repeats (default: 0)")
    ana.add_argument("--pairs", type=int_at_least(1), help="start-goal pairs of the environment's pool (the one "
                                                             "the study server used; served.json says which)")
    ana.add_argument("--position", choices=("numeric", "factor", "none"), default="numeric",
                     help="condition order in every model: a number 1-3 (default, as the paper states its model), a "
                          "factor, or left out")
    ana.add_argument("--baseline", choices=("served", "resampled"), default="served",
                     help="what a participant's improvement is measured from: the reward the robot held in the study, "
                          "the one Rollout showed (default; served.json), or one learned afresh each repeat from "
                          "freshly drawn initial demonstrations")
    ana.add_argument("--include-practice", action="store_true",
                     help="analyse the practice task with the others (default: every outcome without it)")
    add_precision_argument(ana, default="float32")
    ana.add_argument("--json", action="store_true", help="print the results as JSON")
    add_run_arguments(ana, detector=False)
    ana.set_defaults(func=cmd_study_analyze)


def add_power(study_sub) -> None:
    pw = study_sub.add_parser("power", help="how many participants: simulated studies, analysed",
                              description="Simulate whole studies in process with the simulated participants' model "
                                          "and analyse each as `asq study analyze` does; report for each number of "
                                          "participants the probability of detecting the condition effect on "
                                          "reward improvement.")
    pw.add_argument("--participants", type=int_list, default=[6, 12, 24],
                    help="numbers of participants to try, comma-separated (default: 6,12,24)")
    pw.add_argument("--simulations", type=int_at_least(2), default=200, help="studies per number (default: 200)")
    pw.add_argument("--study", help="the study file (default: the paper's protocol)")
    pw.add_argument("--alpha", type=float, default=0.05, help="significance level (default: 0.05)")
    pw.add_argument("--samples", type=int_at_least(20), default=2000,
                    help="training trajectories in each repeat's sample set for MaxEnt, drawn afresh for every "
                         "study and repeat; the whole training split if it has no more (default: 2000)")
    pw.add_argument("--repeats", type=int_at_least(1), default=1,
                    help="learning repeats per simulated study, each study's improvements the median over them "
                         "as `asq study analyze --repeats` (the paper: 100); each repeat costs about another "
                         "study on a pool larger than --samples, and nothing with --baseline served on one no "
                         "larger (its repeats are then the same problems) (default: 1)")
    pw.add_argument("--baseline", choices=("served", "resampled"), default="served",
                    help="as `asq study analyze --baseline`: served, the rewards this study file's server would "
                         "hold (its seed's initial demonstrations, learned once); resampled, fresh initial "
                         "demonstrations for every study and repeat (default: served)")
    pw.add_argument("--calibrate", metavar="NAME=V1,V2,...",
                    help="instead of the power table: for each value of the [simulation] parameter NAME, the "
                         "median F of the condition effect at each --participants, beside the paper's "
                         "F(2, 22) = 14.94 at N = 12, written to calibration.csv")
    pw.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    pw.add_argument("--pairs", type=int_at_least(1), help="start-goal pairs of the environment's pool")
    pw.add_argument("--out", default="study-power", help="folder for power.csv and power.png (default: study-power)")
    add_precision_argument(pw, default="float32")
    pw.add_argument("--json", action="store_true", help="print the table as JSON")
    add_run_arguments(pw, detector=False)
    pw.set_defaults(func=cmd_study_power)
