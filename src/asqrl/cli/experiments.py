"""``asq demo``, ``asq experiment`` and ``asq reproduce``: the paper's simulated experiments."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import AsqError
from .arguments import (add_detector_argument, add_env_argument, add_features_argument, add_method_arguments,
                        add_precision_argument, add_run_arguments, add_samples_argument, chosen_methods, int_at_least,
                        is_arm, run_resources)
from .output import detection_json, print_posterior, print_variances, warn_floored


def env_options(args: argparse.Namespace) -> dict:
    """Environment options from the command line (``--pairs`` is an arm pool's)."""
    if args.pairs is None:
        return {}
    if not is_arm(args.env):
        raise AsqError(f"--pairs applies to an arm's pool (jaco, franka, a scene file), not to {args.env!r}")
    return {"pairs": args.pairs}


def cmd_demo(args: argparse.Namespace) -> int:
    import numpy as np

    from ..experiments.demo import run_demo

    progress = not args.json and sys.stderr.isatty()
    options = env_options(args)
    if is_arm(args.env):
        options["progress"] = progress
    if args.explain == "visual":
        check_visual(args, options)
    demo = run_demo(args.env, args.neglect, args.seed, args.initial, args.extra, options, progress, args.detector)
    env, pool, levels, report = demo.env, demo.pool, demo.levels, demo.report
    explained = demo_explanation(demo) if args.explain else None
    if args.explain == "visual":
        from ..explanation import plot_explanation

        if explained.feature is None:
            raise AsqError("the demonstrations look complete (nothing detected), so there is no uncertain feature "
                           "to draw; try another --seed or --neglect")
        plot_explanation(env, pool, explained, args.plot)
    elif args.plot:
        if env.plot_demonstrations is None:
            raise AsqError(f"environment {env.name!r} cannot draw demonstrations")
        env.plot_demonstrations(pool, {"initial": report.initial, "targeted": report.extra}, args.plot)
    d = report.detection
    warn_floored(d)
    if args.json:
        print(json.dumps({
            "env": env.name,
            "underspecified_true": list(report.neglected),
            "detected": list(d.underspecified),
            **detection_json(d),
            "explanation": report.explanation,
            "initial_demonstrations": report.initial.tolist(),
            "extra_demonstrations": report.extra.tolist(),
            "beta_high": levels.high,
            "beta_low": levels.low,
            "theta_before": report.theta_before.tolist(),
            "theta_after": report.theta_after.tolist(),
            "normalized_reward_before": report.reward_before,
            "normalized_reward_after": report.reward_after,
            "normalized_reward_best": report.reward_best,
            "normalized_reward_uniform_before": report.reward_uniform_before,
            "normalized_reward_uniform_after": report.reward_uniform_after,
            **({"explanation_data": explained.to_dict()} if explained is not None else {}),
        }, indent=2))
        return 0
    describe = dict(zip(env.names, (f.description for f in env.features)))
    print(f"Environment: {env.name}, {len(pool)} candidate trajectories "
          f"({len(pool.indices('train'))} train / {len(pool.indices('val'))} validation / {len(pool.indices('test'))} test)")
    print(f"The simulated person neglects: {', '.join(f'{n} ({describe[n]})' for n in report.neglected)}")
    print(f"They give {len(report.initial)} initial demonstrations.\n")
    print_variances(d)
    print()
    print_posterior(d)
    print(f"\nDetected as underspecified: {', '.join(d.underspecified) or 'nothing'}")
    print(f'Robot says: "{report.explanation}"\n')
    if explained is not None:
        print_explanation(explained, pool)
    focus = f"focusing on {', '.join(report.query.features)}" if report.query else "as before"
    print(f"The person answers with {len(report.extra)} targeted demonstrations ({focus}).")
    phi = pool.phi_all
    for row in report.extra:
        values = ", ".join(f"{n} {v:.2f}" for n, v in zip(env.names, phi[row]))
        print(f"  trajectory {row:>6}: {values}")
    print(f"\nLearned reward weights (beta_high {levels.high:g}, beta_low {levels.low:g}, tuned on validation):")
    print(f"  before asking: {np.array2string(report.theta_before, precision=3)}")
    print(f"  after asking:  {np.array2string(report.theta_after, precision=3)}")
    n_init, n_all = len(report.initial), len(report.initial) + len(report.extra)
    print(f"Normalised reward of the top-20 test trajectories under the learned reward "
          f"(the true reward's own top 20: {report.reward_best:.3f}):")
    print(f"  ASQ:              before asking {report.reward_before:.3f}  ->  after asking {report.reward_after:.3f}")
    print(f"  uniform learner:  {n_init:>2} demonstrations {report.reward_uniform_before:.3f}  ->  "
          f"{n_all:>2} demonstrations {report.reward_uniform_after:.3f}   (the same ones, beta_high everywhere)")
    if args.plot:
        print(f"Drew the {'explanation' if args.explain == 'visual' else 'demonstrations'} in {args.plot}")
    return 0


def check_visual(args: argparse.Namespace, options: dict) -> None:
    """``--explain visual`` needs ``--plot FILE`` and an environment that draws explanations: say so before the run."""
    from ..envs.base import get_environment

    if not args.plot:
        raise AsqError("--explain visual draws the explanation into a picture; give --plot FILE.png")
    env = get_environment(args.env, **options)
    if env.explainer is None:
        raise AsqError(f"environment {env.name!r} cannot draw an explanation; use --explain text")


def demo_explanation(demo):
    """The explanation of the demo's detection under the reward learned from the initial demonstrations."""
    from ..explanation import explain

    report = demo.report
    return explain(demo.env, demo.pool, report.theta_before, report.detection.underspecified, demo.env.task)


def print_explanation(explained, pool) -> None:
    """The explanation in words: the current best trajectory, the feature along it, its region, the pair."""
    print("What the robot would do now (the reward learned from the initial demonstrations), best of the "
          f"{explained.split} split:")
    if explained.feature is None:
        print(f"  trajectory {explained.best}; no feature to explain.\n")
        return
    column = pool.names.index(explained.feature)
    print(f"  trajectory {explained.best}: {explained.description} {pool.phi_all[explained.best, column]:.2f} "
          "(summed along the path, 0-1 scale)")
    if len(explained.values):
        print(f"  {explained.description} at each waypoint: {' '.join(f'{v:.2f}' for v in explained.values)}")
    if explained.region is not None:
        params = ", ".join(f"{k} {json.dumps(v)}" for k, v in explained.region.params.items())
        print(f"  where it matters ({explained.region.kind}): {params}")
    if explained.counterfactual is not None:
        print(f"  {explained.counterfactual.sentence}")
    print()


def cmd_experiment(args: argparse.Namespace) -> int:
    from ..experiments.experiment import run_experiment

    out = args.out or f"runs/{Path(args.env).stem}"  # a scene file's runs go under its name
    methods = chosen_methods(args)
    jobs, address = run_resources(args)
    result = run_experiment(args.env, out, seeds=args.seeds, progress=not args.quiet, jobs=jobs,
                            executor=args.executor, detector=args.detector, ray_address=address,
                            methods=methods, answer_error=args.answer_error, relevance=args.relevance,
                            precision=args.precision, samples=args.samples)
    print((result.out / "summary.md").read_text(encoding="utf-8"))
    print(f"Wrote {result.out / 'results.csv'}, {result.out / 'figure.png'} and {result.out / 'summary.md'}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ..experiments.reproduce import reproduce

    methods = chosen_methods(args)
    jobs, address = run_resources(args)
    result = reproduce(args.out, quick=args.quick, jobs=jobs, progress=not args.quiet, executor=args.executor,
                       detector=args.detector, seeds=args.seeds, ray_address=address, methods=methods,
                       answer_error=args.answer_error, precision=args.precision, samples=args.samples)
    print((Path(args.out) / "report.md").read_text(encoding="utf-8"))
    print(f"Wrote results.csv, summary.csv/.md, detection.csv/.md, the figures and report.md to {args.out} "
          f"in {result['seconds']:.0f} s")
    return 0


def add_demo(sub) -> None:
    demo = sub.add_parser("demo", help="one whole teaching episode with a simulated human",
                          description="Run one ASQ teaching episode on a built-in environment with a simulated human.")
    demo.add_argument("--env", default="grid", help="environment: grid, jaco, jaco8, jaco-plain, franka or a scene "
                                                    "file (default: grid)")
    demo.add_argument("--neglect", nargs="+", metavar="FEATURE",
                      help="features the simulated person neglects (default: one at random)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    demo.add_argument("--initial", type=int_at_least(2), default=10, help="initial demonstrations (default: 10)")
    demo.add_argument("--extra", type=int_at_least(0), default=5, help="targeted demonstrations (default: 5)")
    demo.add_argument("--pairs", type=int_at_least(1),
                      help="an arm's start-goal pairs of the pool (default: the scene's, 5000 unless it says "
                           "otherwise)")
    demo.add_argument("--plot", metavar="PNG", help="also draw the initial and targeted demonstrations")
    demo.add_argument("--json", action="store_true", help="print one JSON document")
    demo.add_argument("--explain", nargs="?", const="text", choices=("text", "visual"),
                      help="also explain what the robot is unsure of: its current best trajectory, the feature along "
                           "it, where it matters and a counterfactual pair; text (the default) prints it, visual "
                           "draws it into --plot PNG instead of the demonstrations")
    add_detector_argument(demo)
    demo.set_defaults(func=cmd_demo)


def add_experiment(sub) -> None:
    experiment = sub.add_parser("experiment", help="the paper's simulated experiment on an environment",
                                description="Each feature underspecified in turn, 10 initial and 0-5 extra "
                                            "demonstrations, the five methods; writes results.csv, figure.png, summary.md.")
    add_env_argument(experiment, "grid", "environment: grid, jaco, jaco8 (8 features, filtered by relevance), "
                                         "franka or a scene file")
    experiment.add_argument("--seeds", type=int_at_least(1), default=5, help="number of seeds (default: 5)")
    experiment.add_argument("--out", help="output folder (default: runs/ENV)")
    experiment.add_argument("--relevance", choices=("auto", "none"), default="auto",
                            help="auto: where the setting has distractors (jaco8), filter them by relevance first "
                                 "(the language model when one is configured, else the static labels); none: the "
                                 "detector analyses every feature, distractors included (default: auto)")
    add_method_arguments(experiment)
    add_features_argument(experiment)
    add_run_arguments(experiment)
    add_precision_argument(experiment, default="float32")
    add_samples_argument(experiment)
    experiment.set_defaults(func=cmd_experiment)


def add_reproduce(sub) -> None:
    reproduce = sub.add_parser("reproduce", help="every simulated experiment of the paper, figures and report",
                               description="Grid; Jaco 4-feature singles and pairs; Jaco 8-feature with relevance "
                                           "filtering; five methods, 0-5 extra demonstrations, 5 seeds. Resumable.")
    reproduce.add_argument("--out", default="runs/reproduce", help="output folder (default: runs/reproduce)")
    reproduce.add_argument("--quick", action="store_true", help="reduced version (2 seeds, small Jaco pool) for CI")
    reproduce.add_argument("--seeds", type=int_at_least(1),
                           help="seeds per condition (default: 5, the paper's; 2 with --quick)")
    add_method_arguments(reproduce)
    add_run_arguments(reproduce)
    add_precision_argument(reproduce, default="float32")
    add_samples_argument(reproduce)
    reproduce.set_defaults(func=cmd_reproduce)


COMMANDS = {"demo": add_demo, "experiment": add_experiment, "reproduce": add_reproduce}
