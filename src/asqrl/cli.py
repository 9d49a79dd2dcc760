"""The ``asq`` command line.

Commands: ``demo`` (one teaching episode with a simulated human), ``detect`` (your
own demonstrations), ``demos import``, ``learn`` and ``rollout`` (recorded joint
trajectories in, a learned reward, a timed trajectory out), ``study`` (the user
study's protocol, server and pages, simulated participants, export, backup, analysis and
power), ``stats`` (mixed
models as lme4/lmerTest/emmeans report them), ``relevance`` (which features matter,
from a language model or labels), ``experiment`` (the single-feature experiment on
one environment), ``reproduce`` (every simulated experiment of the paper), ``pool``
and ``render`` (an arm's pool and its pictures).

Output is for people unless ``--json`` is given, in which case stdout carries
one JSON document and progress bars go to stderr. Bad input ends with one line,
``asq: error: ...``, and exit status 2; warnings and deprecation notes are lines
on stderr starting ``asq: warning:`` and ``asq: note:``. Handlers only read
arguments and print: the work is done by library functions.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from collections.abc import Sequence

import numpy as np

from .errors import AsqError

EXIT_BAD_INPUT = 2
GOAL_TOLERANCE = 0.05  # m: how near `rollout --goal` a pool trajectory must end
DEFAULT_BETA = 50.0  # detect --pool: the reference demonstrators' β (the paper's Grid); --env uses its own β_ref


def _posterior_json(detection) -> list[dict]:
    return [{"features": list(h), "probability": p} for h, p in detection.posterior]


def _bar(p: float, width: int = 24) -> str:
    filled = int(round(p * width))
    return "█" * filled + "·" * (width - filled)


def _print_posterior(detection, limit: int = 8) -> None:
    print("Posterior over which features are underspecified:")
    labels = ["{" + ", ".join(hyp) + "}" if hyp else "{} (none)" for hyp, _ in detection.posterior[:limit]]
    width = max(map(len, labels))
    for label, (_, p) in zip(labels, detection.posterior[:limit]):
        print(f"  {label:<{width}}  {_bar(p)} {p:.4f}")
    if len(detection.posterior) > limit:
        print(f"  ... {len(detection.posterior) - limit} more")


def _print_variances(detection) -> None:
    width = max(len(n) for n in detection.names)
    print("Per feature: variance across demonstrations, P(underspecified):")
    for name, var, m in zip(detection.names, detection.variances, detection.marginals):
        print(f"  {name:<{width}}  variance {var:9.5f}   P = {m:.3f}")


def _warn_floored(detection) -> None:
    """Name the features the detector could not judge (variance outside both reference fits)."""
    if detection.floored:
        print(f"asq: warning: the variance of {', '.join(detection.floored)} lies outside both reference "
              "distributions, so the demonstrations say nothing about whether it was attended; "
              "it counts as specified by default", file=sys.stderr)


def _detection_json(detection) -> dict:
    return {
        "posterior": _posterior_json(detection),
        "marginals": dict(zip(detection.names, map(float, detection.marginals))),
        "variances": dict(zip(detection.names, map(float, detection.variances))),
        "floored": list(detection.floored),
        "detector": detection.detector,
        **({"hypotheses_scored": detection.scored} if detection.detector == "joint" else {}),
    }


ARM_ENVIRONMENTS = ("jaco", "jaco8", "jaco-plain", "franka")


def _is_scene_file(env: str) -> bool:
    from .envs.base import is_scene_file

    return is_scene_file(env)


def _is_arm(env: str) -> bool:
    """Does ``--env`` name an arm (a shipped one, or a scene file)?"""
    return env in ARM_ENVIRONMENTS or _is_scene_file(env)


def _env_options(args: argparse.Namespace) -> dict:
    """Environment options from the command line (``--pairs`` is an arm pool's)."""
    if args.pairs is None:
        return {}
    if not _is_arm(args.env):
        raise AsqError(f"--pairs applies to an arm's pool (jaco, franka, a scene file), not to {args.env!r}")
    return {"pairs": args.pairs}


def _warn(text: str) -> None:
    print(f"asq: warning: {text}", file=sys.stderr)


def cmd_demo(args: argparse.Namespace) -> int:
    from .experiments.demo import run_demo

    progress = not args.json and sys.stderr.isatty()
    options = _env_options(args)
    if _is_arm(args.env):
        options["progress"] = progress
    demo = run_demo(args.env, args.neglect, args.seed, args.initial, args.extra, options, progress, args.detector)
    env, pool, levels, report = demo.env, demo.pool, demo.levels, demo.report
    if args.plot:
        if env.plot_demonstrations is None:
            raise AsqError(f"environment {env.name!r} cannot draw demonstrations")
        env.plot_demonstrations(pool, {"initial": report.initial, "targeted": report.extra}, args.plot)
    d = report.detection
    _warn_floored(d)
    if args.json:
        print(json.dumps({
            "env": env.name,
            "underspecified_true": list(report.neglected),
            "detected": list(d.underspecified),
            **_detection_json(d),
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
        }, indent=2))
        return 0
    describe = dict(zip(env.names, (f.description for f in env.features)))
    print(f"Environment: {env.name}, {len(pool)} candidate trajectories "
          f"({len(pool.indices('train'))} train / {len(pool.indices('val'))} validation / {len(pool.indices('test'))} test)")
    print(f"The simulated person neglects: {', '.join(f'{n} ({describe[n]})' for n in report.neglected)}")
    print(f"They give {len(report.initial)} initial demonstrations.\n")
    _print_variances(d)
    print()
    _print_posterior(d)
    print(f"\nDetected as underspecified: {', '.join(d.underspecified) or 'nothing'}")
    print(f'Robot says: "{report.explanation}"\n')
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
        print(f"Drew the demonstrations in {args.plot}")
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    from .detection import detect
    from .features import Feature
    from .files import read_feature_csv
    from .pool import TrajectoryPool
    from .query import explanation, make_query
    from .reference import cached_references

    if args.env and args.pool:
        raise AsqError("give --pool or --env, not both: --env uses the environment's own pool")
    if args.pairs and not args.env:
        raise AsqError("--pairs sets the size of an environment's pool; it applies with --env only")
    env = None
    if args.env:
        env, pool, demo_names, demo_raw, recorded = _environment_demonstrations(args.env, args.demos, args.pairs)
        pool_names, pool_raw = list(pool.names), pool.raw
    elif not args.pool:
        raise AsqError("give --pool POOL.csv (your candidate trajectories) or --env ENV (a built-in environment's pool)")
    else:
        pool_names, pool_raw = read_feature_csv(args.pool, "pool")
        demo_names, demo_raw = read_feature_csv(args.demos, "demonstrations")
    if set(demo_names) != set(pool_names):
        missing = [n for n in pool_names if n not in demo_names]
        extra = [n for n in demo_names if n not in pool_names]
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + ([f"unknown {', '.join(extra)}"] if extra else [])
        raise AsqError(f"the demonstrations' columns differ from the pool's: {'; '.join(parts)}")
    demo_raw = demo_raw[:, [demo_names.index(n) for n in pool_names]]
    if len(demo_raw) < 2:
        raise AsqError(f"need at least 2 demonstrations to compute a variance, got {len(demo_raw)}")
    if env is None:
        from .coverage import coverage_warning, outside_range

        pool = TrajectoryPool(pool_raw, [Feature(n) for n in pool_names], split_seed=args.seed)
        outside = coverage_warning(outside_range(pool.raw[pool.indices("train")], demo_raw, pool.names))
    else:
        from .envs.arm.demos import pool_coverage

        outside = pool_coverage(env.arm, pool, recorded)
    demos = pool.normalize(demo_raw)
    n = len(demos)
    prior, analysed, relevance = None, pool, None
    if args.relevance:
        from .relevance import load_task, relevance_prior, static_relevance

        task = load_task(args.task_file) if args.task_file else env.relevance_task()  # the scene's, or its task file
        relevance = _ask_llm(task, args) if args.relevance == "llm" else static_relevance(task)
        kept, prior = relevance_prior(relevance, pool_names, args.prior_strength)
        analysed = pool.select(kept)
    estimate = None
    if args.beta == "auto":
        from .beta import estimate_beta

        columns = [pool.names.index(name) for name in analysed.names]
        estimate = estimate_beta(demos[:, columns], analysed.phi("train"), analysed.names)
        beta = estimate.beta
        if estimate.at_bound:
            _warn(f"the demonstrations are about as likely at any beta from {beta:g} up (the search's bound): the "
                  f"best of the pool for {', '.join(estimate.attended)}; the references use beta {beta:g}")
    else:
        beta = args.beta if args.beta is not None else (env.beta_ref if env is not None else DEFAULT_BETA)
    progress = not args.json and sys.stderr.isatty()

    def detect_at(b: float):
        references = cached_references(analysed, b, n, seed=args.seed, use_cache=not args.no_cache, progress=progress)
        joint = None
        if args.detector == "joint":
            from .joint import cached_joint_references

            joint = cached_joint_references(analysed, b, n, seed=args.seed, use_cache=not args.no_cache,
                                            progress=progress)
        return references, joint, detect(demos, references, prior, names=pool.names, joint=joint)

    references, joint, detection = detect_at(beta)
    if joint is not None and not joint.all_hypotheses:
        print(f"asq: note: {len(references.names)} features: the joint detector scores the {len(joint.masks)} "
              f"sampled hypotheses of the references, not all 2^{len(references.names)}", file=sys.stderr)
    from .beta import beta_sensitivity

    sensitivity = beta_sensitivity(lambda b: detection.underspecified if b == beta else detect_at(b)[2].underspecified,
                                   beta, references.names)
    task = args.task or (env.task if env is not None else "do the task")
    text = explanation(make_query(detection.underspecified, pool.features, task))
    _warn_floored(detection)
    if outside:
        _warn(outside)
    if args.json:
        print(json.dumps({
            "underspecified": list(detection.underspecified),
            **_detection_json(detection),
            "beta": beta,
            **({"beta_estimate": {"beta": estimate.beta, "attended": list(estimate.attended),
                                  "log_likelihood": estimate.log_likelihood, "at_bound": estimate.at_bound}}
               if estimate else {}),
            "sensitivity": sensitivity.to_dict(),
            **({"env": env.spec or env.name, "scene_key": env.arm.scene_key()} if env is not None else {}),
            "explanation": text,
            **({"relevance": relevance.to_dict()} if relevance else {}),
        }, indent=2))
        return 0
    if relevance:
        dropped = [n for n in pool.names if n not in references.names]
        print(f"Relevance ({relevance.source}): left out of detection: {', '.join(dropped) or 'nothing'}")
    whose = ", the environment's" if env is not None and args.beta is None else ""
    if estimate is not None:
        bound = ", at the search's bound" if estimate.at_bound else ""
        whose = (f", estimated from the demonstrations{bound}: the most likely demonstrator attends to "
                 f"{', '.join(estimate.attended)}")
    print(f"{n} demonstrations over {pool.k} features, references from {len(pool.indices('train'))} "
          f"training trajectories of the pool (beta_ref {beta:.3g}{whose}).\n")
    _print_variances(detection)
    print()
    _print_posterior(detection)
    print(f"\nUnderspecified: {', '.join(detection.underspecified) or 'nothing'}")
    print(f"Sensitivity to beta: {sensitivity.line()}")
    print(f'Robot says: "{text}"')
    return 0


def _arm_environment(env_name: str, pairs: int | None = None, what: str = "recorded demonstrations"):
    """The arm environment of ``--env`` (a name or a scene file); a one-line error for one without an arm."""
    from .envs.base import get_environment

    env = get_environment(env_name, **({"pairs": pairs} if pairs else {}))
    if env.arm is None:
        raise AsqError(f"{env_name!r} is not an arm environment; {what} need one (jaco, franka, or a scene file "
                       "path/to/scene.json)")
    return env


def _made_elsewhere(path: str, what: str, made_with: str, key: str, env) -> str:
    """The refusal of a file made in another scene: the scene it was made in, and the option that uses it."""
    here = f"{env.name}'s scene ({env.option}, scene key {env.arm.scene_key()[:12]})"
    redo = {"imported": "import the recordings", "learned": "learn it"}[what]
    if made_with and made_with == env.spec:
        return (f"{path} was {what} with --env {made_with} when its scene was another (scene key {key[:12]}, now "
                f"{env.arm.scene_key()[:12]}): the robot, the features, the objects they read or the table top "
                f"have changed since; {redo} again with {env.option}")
    if made_with:
        return (f"{path} was {what} in the scene of --env {made_with} (scene key {key[:12]}), not in {here}; "
                f"use it with --env {made_with}, or {redo} again with {env.option}")
    return (f"{path} was {what} in another scene or robot (scene key {key[:12] or 'unknown'}) than {here}; "
            f"use it with the --env it was made with, or redo it with {env.option}")


def _environment_demonstrations(env_name: str, path: str, pairs: int | None = None):
    """An arm environment, its pool, and the feature names, sums and whole record of a ``demos.npz`` made for it."""
    from .envs.arm.demos import load_demonstrations

    env = _arm_environment(env_name, pairs)
    demos = load_demonstrations(path)
    if demos.scene_key != env.arm.scene_key():
        raise AsqError(_made_elsewhere(path, "imported", demos.made_with, demos.scene_key, env))
    missing = [n for n in env.names if n not in demos.feature_names]
    if missing:
        raise AsqError(f"{path} was imported for another scene: it lacks the features {', '.join(missing)}")
    columns = [demos.feature_names.index(n) for n in env.names]
    return env, env.make_pool(), list(env.names), demos.features[:, columns], demos


def cmd_demos(args: argparse.Namespace) -> int:
    from .envs.arm.demos import import_demonstrations, load_joint_map, pool_coverage, save_demonstrations

    env = _arm_environment(args.env, args.pairs, "recordings")
    joint_map = load_joint_map(args.joint_map) if args.joint_map else None
    if args.split_gap is not None and not args.split_gap > 0:
        raise AsqError(f"--split-gap must be a positive number of seconds, got {args.split_gap}")
    demos = import_demonstrations(env.arm, args.paths, args.topic, joint_map, args.split_gap, args.limit_tolerance,
                                  env.spec or env.name, _warn)
    path = save_demonstrations(demos, args.out)
    outside = pool_coverage(env.arm, env.make_pool(), demos)
    if outside:
        _warn(outside)
    if args.json:
        print(json.dumps({"path": str(path), "demonstrations": len(demos), "source": list(demos.source),
                          "features": dict(zip(demos.feature_names, demos.features.T.tolist()))}, indent=2))
        return 0
    ends = [*demos.raw_start[1:], len(demos.raw_t)]
    print(f"Wrote {path}: {len(demos)} demonstration(s), each resampled to {demos.q.shape[1]} waypoints "
          "uniformly in time")
    width = max(len(s) for s in demos.source)
    for source, a, b, feats in zip(demos.source, demos.raw_start, ends, demos.features):
        seconds = demos.raw_t[b - 1] - demos.raw_t[a]
        values = ", ".join(f"{n} {v:.2f}" for n, v in zip(demos.feature_names, feats))
        print(f"  {source:<{width}}  {b - a:6d} samples, {seconds:6.2f} s   {values}")
    return 0


def _levels(args: argparse.Namespace, env, pool, n_init: int):
    """β_high/β_low: as given, else the environment's tuning (as `asq demo` tunes, cached)."""
    from .weighting import Rationality

    if (args.beta_high is None) != (args.beta_low is None):
        raise AsqError("give both --beta-high and --beta-low, or neither (the environment's tuning)")
    if args.beta_high is not None:
        return Rationality(args.beta_high, args.beta_low)
    from .episode import EpisodeConfig
    from .experiments.results import RowLabels
    from .experiments.runner import environment_episodes
    from .experiments.tuning import tuned_rationality
    from .reference import cached_references

    references = cached_references(pool, env.beta_ref, n_init, progress=sys.stderr.isatty())
    template = environment_episodes(env, pool, references, Rationality(), EpisodeConfig(n_init=n_init))
    levels, _ = tuned_rationality(template, env.conditions(), None, RowLabels(env.name, "demo"),
                                  progress=sys.stderr.isatty(), quick=env.quick_demo_tuning)
    return levels


def cmd_learn(args: argparse.Namespace) -> int:
    from .files import atomic_write
    from .irl import WeightedMaxEntIRL
    from .weighting import demonstration_rationalities

    env, pool, names, initial, _ = _environment_demonstrations(args.env, args.demos, args.pairs)
    targeted = np.zeros((0, len(names)))
    if args.targeted:
        targeted = _environment_demonstrations(args.env, args.targeted, args.pairs)[3]
    elif args.asked:
        raise AsqError("--asked names what the targeted demonstrations focus on; give them with --targeted FILE")
    asked = tuple(a.strip() for a in args.asked.split(",") if a.strip()) if args.asked else ()
    levels = _levels(args, env, pool, max(2, len(initial)))
    betas = demonstration_rationalities(tuple(names), len(initial), len(targeted), asked, levels, args.weights)
    demos = pool.normalize(np.concatenate([initial, targeted]))
    theta = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit(demos, betas, pool.phi("train")).theta_
    record = {"env": env.name, "made_with": env.spec or env.name, "scene_key": env.arm.scene_key(), "pool": pool.fingerprint(),
              "features": list(names), "theta": theta.tolist(), "weights": args.weights,
              "beta_high": levels.high, "beta_low": levels.low, "asked": list(asked),
              "initial_demonstrations": len(initial), "targeted_demonstrations": len(targeted),
              "normalisation": {"low": pool.low.tolist(), "span": pool.span.tolist()}}
    atomic_write(args.out, lambda f: json.dump(record, f, indent=1))
    print(f"Learned reward weights (features normalised on the {env.name} pool's training split):")
    for name, value in zip(names, theta):
        print(f"  {name:<8} {value:8.3f}")
    print(f"beta_high {levels.high:g}, beta_low {levels.low:g}, weighting {args.weights}; wrote {args.out}")
    return 0


def _goal(text: str) -> np.ndarray:
    try:
        goal = np.array([float(v) for v in text.split(",")])
    except ValueError:
        goal = np.zeros(0)
    if goal.shape != (3,) or not np.all(np.isfinite(goal)):
        raise argparse.ArgumentTypeError(f"must be three numbers x,y,z in metres in the robot's base frame, got {text!r}")
    return goal


_goal.__name__ = "point"


def _rollout_rows(args: argparse.Namespace, env, pool) -> tuple[np.ndarray, str]:
    """The pool trajectories a rollout chooses from: those to ``--target``, or those ending near ``--goal``."""
    if (args.target is None) == (args.goal is None):
        raise AsqError("give --target NAME (a scene with named targets) or --goal x,y,z (any scene), not both")
    if args.target is not None:
        named = list(env.arm.scene.endpoints.targets)
        if not named:
            raise AsqError(f"{env.name}'s goals are sampled, not named: give --goal x,y,z instead of --target")
        if args.target not in named:
            raise AsqError(f"unknown target {args.target!r}; {env.name}'s targets: {', '.join(named)}")
        return np.flatnonzero(np.asarray(pool.info["target"]) == args.target), f"to target {args.target}"
    if not args.goal_tolerance > 0:
        raise AsqError(f"--goal-tolerance must be a positive number of metres, got {args.goal_tolerance}")
    ends = env.arm.ends(pool.info["q"])[:, 1]
    gap = np.linalg.norm(ends - args.goal, axis=1)
    rows = np.flatnonzero(gap <= args.goal_tolerance)
    if not len(rows):
        near = int(np.argmin(gap))
        raise AsqError(f"no pool trajectory ends within --goal-tolerance {args.goal_tolerance:g} m of "
                       f"({', '.join(f'{v:g}' for v in args.goal)}); the nearest ends {gap[near]:.3f} m away, at "
                       f"({', '.join(f'{v:.3f}' for v in ends[near])})")
    where = ", ".join(f"{v:g}" for v in args.goal)
    return rows, f"ending within {args.goal_tolerance:g} m of ({where})"


def cmd_rollout(args: argparse.Namespace) -> int:
    from .files import read_mapping
    from .rollout import FORMATS, best_trajectory, time_scale, write_trajectory

    env = _arm_environment(args.env, args.pairs, "rollouts")
    if Path(args.out).suffix not in FORMATS:
        raise AsqError(f"--out must end in {', '.join(FORMATS)}, got {args.out!r}")
    record = read_mapping(args.theta, f"theta file {args.theta!r}")
    if not isinstance(record, dict) or "theta" not in record or not isinstance(record.get("features"), list):
        raise AsqError(f"{args.theta} is not a theta file (from `asq learn`) for {env.name}")
    if record["features"] != list(env.names):
        made = f" in the scene of --env {record['made_with']}" if record.get("made_with") else ""
        use = f"; use it with --env {record['made_with']}" if record.get("made_with") else ""
        raise AsqError(f"{args.theta} was learned{made} over the features {', '.join(map(str, record['features']))}, "
                       f"not {env.name}'s ({', '.join(env.names)}){use}")
    if record.get("scene_key", env.arm.scene_key()) != env.arm.scene_key():
        raise AsqError(_made_elsewhere(args.theta, "learned", str(record.get("made_with", "")),
                                       str(record["scene_key"]), env))
    try:
        theta = np.asarray(record["theta"], dtype=float)
    except (TypeError, ValueError):
        theta = np.full(0, np.nan)
    if theta.shape != (len(env.names),) or not np.all(np.isfinite(theta)):
        raise AsqError(f"{args.theta}: theta must be {len(env.names)} finite numbers")
    pool = env.make_pool()
    rows, where = _rollout_rows(args, env, pool)
    phi = pool.phi_all[rows]
    scale = record.get("normalisation")
    if isinstance(scale, dict):  # rank in the units the reward was learned in, whatever this pool's range
        try:
            low, span = np.asarray(scale["low"], dtype=float), np.asarray(scale["span"], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise AsqError(f"{args.theta}: its normalisation must hold low and span") from None
        if low.shape != theta.shape or span.shape != theta.shape or not np.all(span > 0):
            raise AsqError(f"{args.theta}: its normalisation must hold {len(theta)} lows and positive spans")
        phi = (pool.raw[rows] - low) / span
    row = int(rows[best_trajectory(theta, phi)])
    q = pool.info["q"][row]
    chain = env.arm.chain
    if args.start:
        from .envs.arm.demos import check_limits
        from .recordings import read_recording

        recording, _ = check_limits(env.arm, read_recording(args.start, chain.joint_names))
        start = recording.q[-1]
        delta = np.where(chain.continuous, np.mod(q[0] - start + np.pi, 2 * np.pi) - np.pi, q[0] - start)
        lead = start + np.linspace(0.0, 1.0, 11)[:-1, None] * delta  # continuous joints the short way
        turns = np.where(chain.continuous, start + delta - q[0], 0.0)  # whole turns, so the path joins up
        q = np.concatenate([lead, q + turns])
    t = time_scale(q, chain.velocity, args.speed)
    path = write_trajectory(args.out, t, q, chain.joint_names)
    end = env.arm.ends(q[None])[0, 1]
    print(f"Wrote {path}: pool trajectory {row} {where}, the best of {len(rows)} under the learned reward"
          f"{', after a straight move from the given start' if args.start else ''}; it ends at "
          f"({', '.join(f'{v:.3f}' for v in end)}); {len(q)} waypoints over {t[-1]:.2f} s, every joint at most "
          f"{args.speed:g} of its velocity limit")
    return 0


def cmd_study_serve(args: argparse.Namespace) -> int:
    import ipaddress
    import secrets

    from .envs.base import get_environment
    from .study.protocol import load_protocol
    from .study.server import create_app, proxy_prefix, serve, trusted_proxies
    from .study.store import Store

    root_path = proxy_prefix(args.root_path) if args.root_path is not None else ""
    forwarded = trusted_proxies(args.forwarded_allow_ips) if args.forwarded_allow_ips is not None else ""
    try:
        loopback = args.host == "localhost" or ipaddress.ip_address(args.host).is_loopback
    except ValueError:  # a host name: not this machine only
        loopback = False
    if not loopback and args.root_path is None and args.forwarded_allow_ips is None:
        print(f"asq: warning: serving on {args.host} without a proxy's settings (--root-path, --forwarded-allow-ips): "
              f"the traffic, participants' tokens included, is unencrypted; put an HTTPS proxy in front "
              f"(docs/deploy/)", file=sys.stderr, flush=True)
    protocol = load_protocol(args.study)
    env = get_environment(protocol.environment, **({"pairs": args.pairs} if args.pairs else {}))
    if env.arm is None:
        raise AsqError(f"the study's environment {protocol.environment!r} has no arm to demonstrate with")
    token = args.admin_token or os.environ.get("ASQ_STUDY_ADMIN_TOKEN")
    if not token:
        token = secrets.token_urlsafe(24)
        print(f"admin token (give it to the experimenter's page): {token}", flush=True)
    try:
        import uvicorn  # noqa: F401
    except ImportError:
        raise AsqError("the study server needs FastAPI and uvicorn: pip install 'asqrl[study]'") from None
    view, bag_folder = None, None
    if protocol.arm == "simulated":
        from .study.arm_view import ArmView

        view = ArmView(env.arm)
    else:
        bag_folder = Path(args.study).parent / protocol.bag_folder
    store = Store(args.db)
    app = create_app(protocol, store, env.arm, token, Path(args.study).read_text(), env, view, bag_folder)
    app.state.study.prepare(progress=True)  # the rollouts are learned before anyone can connect
    url = f"http://{args.host}:{args.port}"
    if root_path:
        print(f"serving {protocol.title!r} on {url} for a proxy that forwards {root_path}/ here, the prefix "
              f"stripped (database {args.db}); the experimenter's page: {root_path}/admin on the proxy", flush=True)
    else:
        print(f"serving {protocol.title!r} on {url} (database {args.db}); the experimenter's page: {url}/admin",
              flush=True)
    if forwarded:
        print(f"X-Forwarded-Proto, -For and -Prefix are trusted from {forwarded} only", flush=True)
    if bag_folder is not None:
        print(f"a real arm's bags dropped into {bag_folder}/participant-N/ are participant N's demonstrations",
              flush=True)
    import signal

    def stopped(signum, frame):  # uvicorn shuts down gracefully, then raises the signal again: end through `finally`
        raise SystemExit(0)

    previous = signal.signal(signal.SIGTERM, stopped)
    try:
        serve(app, args.host, args.port, root_path, forwarded)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if view is not None:
            view.close()
        store.close()  # the last connection to close folds the WAL back into the database file
    return 0


def cmd_study_export(args: argparse.Namespace) -> int:
    from .study.export import export
    from .study.store import Store

    if not Path(args.db).is_file():
        raise AsqError(f"study database {args.db!r} does not exist")
    store = Store(args.db)
    try:
        counts = export(store, args.out)
    finally:
        store.close()
    print(f"Wrote {', '.join(f'{k}.csv ({v} rows)' for k, v in counts.items())} to {args.out}")
    return 0


def cmd_study_backup(args: argparse.Namespace) -> int:
    from .study.store import backup

    counts = backup(args.db, args.out, args.force)
    print(f"Backed up {args.db} to {args.out} (integrity check ok): participants {counts['participants']}, "
          f"answers {counts['answers']}, schema version {counts['schema_version']}")
    return 0


def cmd_study_simulate(args: argparse.Namespace) -> int:
    from .study.simulate import simulate

    result = simulate(args.url, args.admin_token or os.environ.get("ASQ_STUDY_ADMIN_TOKEN", ""), args.participants,
                      args.seed, args.pairs, concurrent=args.concurrency, arm=args.arm, think=args.think)
    lat = np.array(result["latencies"]) * 1e3
    print(f"{result['participants']} participants ({result['took_part_now']} took part now) in "
          f"{result['seconds']:.1f} s; {len(lat)} requests, median {np.median(lat):.1f} ms, "
          f"99th percentile {np.percentile(lat, 99):.1f} ms")
    if result["scene_s"]:
        scene = np.array(result["scene_s"])
        print(f"3D views: {len(scene)} opened, first scene frame after median {np.median(scene) * 1e3:.0f} ms, "
              f"at most {scene.max() * 1e3:.0f} ms")
    return 0


def cmd_study_analyze(args: argparse.Namespace) -> int:
    from .envs.base import get_environment
    from .study.analysis import StudyData, analyze, f_text, p_text

    data = StudyData.load(args.data)
    env = get_environment(data.protocol.environment, **({"pairs": args.pairs} if args.pairs else {}))
    pool = env.make_pool()
    result = analyze(data, env, pool, args.out, args.repeats, args.engine, args.seed, args.samples,
                     progress=not args.json, position=args.position, baseline=args.baseline,
                     include_practice=args.include_practice)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    rule = result["reward"]["rule"]
    print(f"model: {result['model']}; tasks {', '.join(result['tasks'])}; baseline {result['baseline']}")
    print(f"reward improvement ({result['participants']} participants, {args.repeats} repeats): "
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


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be whole numbers separated by commas, got {text!r}") from None
    if not values or min(values) < 2:
        raise argparse.ArgumentTypeError(f"each must be at least 2, got {text!r}")
    return values


def cmd_study_power(args: argparse.Namespace) -> int:
    import tomllib

    from .envs.base import get_environment
    from .study.power import PAPER_F, calibrate, parse_grid, plot_power, power
    from .study.protocol import default_protocol, parse_protocol
    from .study.simulate import Model

    if not 0 < args.alpha < 1:
        raise AsqError(f"--alpha must be between 0 and 1, got {args.alpha}")
    grid = parse_grid(args.calibrate) if args.calibrate else None
    if args.study:
        path = Path(args.study)
        if not path.is_file():
            raise AsqError(f"study file {args.study!r} does not exist")
        text = path.read_text()
    else:
        text = default_protocol()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise AsqError(f"cannot read study file {args.study!r}: {exc}") from None
    protocol = parse_protocol(data, f"study file {args.study!r}" if args.study else "the paper's protocol")
    model = Model.from_study(data)
    env = get_environment(protocol.environment, **({"pairs": args.pairs} if args.pairs else {}))
    pool = env.make_pool()
    from .experiments.executors import make_executor

    jobs, address = _run_resources(args)
    options = dict(simulations=args.simulations, alpha=args.alpha, seed=args.seed, sample_set=args.samples,
                   progress=not (args.json or args.quiet), executor=make_executor(args.executor, jobs, address),
                   repeats=args.repeats, baseline=args.baseline)
    out = Path(args.out)
    from .files import write_rows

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


def cmd_study(args: argparse.Namespace) -> int:
    from .files import atomic_write
    from .study.protocol import default_protocol, load_protocol, session_steps

    out = Path(args.out)
    if out.exists() and not args.force:
        raise AsqError(f"{out} exists; give --force to replace it")
    text = default_protocol(args.recruitment)
    atomic_write(out, lambda f: f.write(text))
    protocol = load_protocol(out)
    steps = session_steps(protocol, protocol.order_for(0))
    print(f"Wrote {out}: {len(protocol.conditions)} conditions ({', '.join(protocol.condition_names)}), "
          f"{len(protocol.tasks)} tasks, {protocol.demonstrations_per_task} demonstrations each, "
          f"{len(protocol.orders())} counterbalanced orders, {len(steps)} steps per participant")
    r = protocol.recruitment
    if r is not None:
        query = "&".join(f"{n}=…" for n in (r.id_parameter, r.study_parameter, r.session_parameter) if n)
        print(f"[recruitment] {r.platform}: joining open at /join?{query}; replace the placeholder codes "
              f"({', '.join(r.placeholders)}) with yours")
    return 0


def cmd_stats_lmm(args: argparse.Namespace) -> int:
    import csv

    from .stats.mixed import design, fit_lmm

    path = Path(args.table)
    if not path.is_file():
        raise AsqError(f"table {args.table!r} does not exist")
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise AsqError(f"cannot read table {args.table!r}: {exc}") from None
    if not rows:
        raise AsqError(f"table {args.table!r} has no rows")
    table = {c: [r[c] for r in rows] for c in rows[0]}
    factor_covariates = tuple(c.strip() for c in args.factor_covariates.split(",") if c.strip())
    if args.covariates is None:  # the default, position, gives way when it is a factor covariate
        covariates = () if "position" in factor_covariates else ("position",)
    else:
        covariates = tuple(c.strip() for c in args.covariates.split(",") if c.strip())
    levels = tuple(v.strip() for v in args.levels.split(",")) if args.levels else None
    if args.engine == "r":
        from .stats.r_engine import fit_lmm_r

        order = design(table, args.outcome, args.group, args.factor, covariates, levels, factor_covariates).levels
        result = fit_lmm_r(table, args.outcome, args.group, args.factor, covariates, order, factor_covariates)
    else:
        result = fit_lmm(table, args.outcome, args.group, args.factor, covariates, levels, factor_covariates)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    rhs = " + ".join([args.factor, *covariates, *(f"factor({c})" for c in factor_covariates), f"(1 | {args.group})"])
    a = result["anova"]
    print(f"{args.outcome} ~ {rhs}, REML ({args.engine}); {result['n']} observations, {result['groups']} groups")
    singular = " (a singular fit: the groups add no variance)" if result["variance"]["group"] == 0 else ""
    print(f"variance: {args.group} {result['variance']['group']:.6g}, residual "
          f"{result['variance']['residual']:.6g}{singular}")
    print(f"type III F({a['num_df']:g}, {a['den_df']:.2f}) = {a['F']:.3f}, p = {a['p']:.4g} (Satterthwaite)")
    averaged = ([f"{', '.join(covariates)} at the mean"] if covariates else []) + \
        ([f"averaged over {', '.join(factor_covariates)}"] if factor_covariates else [])
    print("estimated marginal means" + (f" ({'; '.join(averaged)})" if averaged else "") + ":")
    for e in result["emmeans"]:
        print(f"  {e['level']:<14} {e['emmean']:10.4f}  SE {e['se']:.4f}  df {e['df']:.2f}")
    print("pairwise contrasts, Tukey-adjusted:")
    for c in result["contrasts"]:
        print(f"  {c['contrast']:<24} {c['estimate']:9.4f}  SE {c['se']:.4f}  df {c['df']:.2f}  "
              f"t {c['t']:7.3f}  p {c['p']:.4g}")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from .experiments.experiment import run_experiment

    out = args.out or f"runs/{Path(args.env).stem}"  # a scene file's runs go under its name
    jobs, address = _run_resources(args)
    result = run_experiment(args.env, out, seeds=args.seeds, progress=not args.quiet, jobs=jobs,
                            executor=args.executor, detector=args.detector, ray_address=address)
    print((result.out / "summary.md").read_text())
    print(f"Wrote {result.out / 'results.csv'}, {result.out / 'figure.png'} and {result.out / 'summary.md'}")
    return 0


def _pool_summary(data) -> str:
    n_train = int((data.split == "train").sum())
    return (f"{len(data.q)} trajectories of {data.q.shape[1]} waypoints from {len(np.unique(data.pair))} "
            f"start-goal pairs ({n_train} train / {int((data.split == 'val').sum())} val / "
            f"{int((data.split == 'test').sum())} test)")


def _arm(args: argparse.Namespace, named: bool = False):
    """The arm of ``--env`` (in ``--scene`` when given), with the environment's name if ``named``; a one-line
    error for an environment without one."""
    from .envs.arm import Arm, load_scene
    from .envs.base import get_environment

    env = get_environment(args.env)
    if env.arm is None:
        raise AsqError(f"`asq {args.command}` needs an arm environment (jaco, jaco8, jaco-plain, franka); "
                       f"{args.env!r} has none" + (": use `asq demo --plot`" if args.command == "render" else ""))
    arm = Arm.from_scene(load_scene(args.scene)) if getattr(args, "scene", None) else env.arm
    return (env.name, arm) if named else arm


def cmd_pool(args: argparse.Namespace) -> int:
    from .envs.arm import load_pool, pool_stats, save_pool

    name, arm = _arm(args, named=True)
    if args.stats:
        data = load_pool(args.stats, arm.chain.dof)
        if "scene" in data.meta and data.meta["scene"] != arm.scene.raw:
            _note(f"the pool in {args.stats} was built in another scene than {args.env}'s "
                  f"({data.meta.get('scene_source') or 'its own'}): these are its statistics")
        stats = pool_stats(data)
        if args.json:
            print(json.dumps(stats, indent=2))
            return 0
        print(_pool_summary(data))
        print("\nTrajectory feature sums (larger is better), before normalisation:")
        print(f"  {'feature':<8} {'min':>9} {'max':>9} {'mean':>9} {'std':>8}")
        for name, st in stats["features"].items():
            print(f"  {name:<8} {st['min']:9.3f} {st['max']:9.3f} {st['mean']:9.3f} {st['std']:8.3f}")
        names = data.feature_names
        print("\nCorrelation:")
        print("  " + " " * 8 + "".join(f"{n[:7]:>8}" for n in names))
        for name, row in zip(names, stats["correlation"]):
            print(f"  {name:<8}" + "".join(f"{v:8.2f}" for v in row))
        return 0
    if not args.out:
        raise AsqError("give --out DIR to build a pool, or --stats DIR to describe one")
    import time

    start = time.perf_counter()
    data = arm.cached_pool(name, args.pairs or arm.scene.pairs, args.per_pair, args.seed,
                           progress=not args.quiet)
    # the cache is what the other commands use (asq demos import/detect/learn/rollout --pairs N): built once
    path = save_pool(data, args.out)
    seconds = time.perf_counter() - start
    size = path.stat().st_size / 1e6
    if args.json:
        print(json.dumps({"path": str(path), "trajectories": len(data.q), "seconds": seconds, "megabytes": size}))
    else:
        print(f"Wrote {path}: {_pool_summary(data)}, {size:.1f} MB, in {seconds:.1f} s")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from .envs.arm import Arm, load_pool, pool_scene
    from .envs.arm.render import plot_paths, render_trajectory

    arm = _arm(args)
    data = load_pool(args.pool, arm.chain.dof)
    if not 0 <= args.index < len(data.q):
        raise AsqError(f"--index must be between 0 and {len(data.q) - 1}, got {args.index}")
    if not args.scene and data.meta.get("scene") != arm.scene.raw:  # drawn in the scene the pool was built in
        arm = Arm.from_scene(pool_scene(data))
        if _is_scene_file(args.env):
            _note(f"the pool in {args.pool} was built in another scene than {args.env} "
                  f"({data.meta.get('scene_source') or 'its own'}); drawing that one")
    if args.out:
        render_trajectory(arm, data.q[args.index], args.out)
        print(f"Wrote {args.out}: the arm along trajectory {args.index} (start, middle, end) and its path")
    if args.top_down:
        rows = np.flatnonzero(data.pair == data.pair[args.index])
        plot_paths(arm, data.q[rows], args.top_down,
                   title=f"the {len(rows)} trajectories of start-goal pair {int(data.pair[args.index])}, from above")
        print(f"Wrote {args.top_down}: tool paths of trajectory {args.index}'s start-goal pair")
    if not args.out and not args.top_down:
        raise AsqError("give --out FILE.png and/or --top-down FILE.png")
    return 0


def _llm_options(args: argparse.Namespace) -> dict:
    return {"base_url": args.base_url, "model": args.model, "api_key": args.api_key, "samples": args.samples,
            "timeout": args.timeout, "json_mode": not args.no_json_mode, "reasoning_effort": args.reasoning_effort}


def _ask_llm(task, args: argparse.Namespace):
    from tqdm.auto import tqdm

    from .relevance.sources import ask_llm

    with tqdm(total=len(task.names), desc="asking the language model", unit="feature",
              disable=args.json or not sys.stderr.isatty(), leave=False) as bar:
        relevance = ask_llm(task, use_cache=not args.no_cache, progress=bar.update, **_llm_options(args))
    if relevance.errors:
        failed = "; ".join(f"{n}: {e}" for n, e in relevance.errors.items())
        raise AsqError(f"no label for {len(relevance.errors)} feature(s): {failed}")
    return relevance


def cmd_relevance(args: argparse.Namespace) -> int:
    from .envs.base import get_environment
    from .relevance import load_task, static_relevance

    task = load_task(args.task_file) if args.task_file else get_environment(args.env).relevance_task()
    relevance = _ask_llm(task, args) if args.source == "llm" else static_relevance(task)
    if args.json:
        print(json.dumps(relevance.to_dict(), indent=2))
        return 0
    print(f"Relevance of {len(task.names)} features ({relevance.source}"
          f"{', model ' + relevance.model if relevance.model else ''}):")
    width = max(map(len, task.names))
    for name, desc in zip(task.names, task.descriptions):
        p = relevance.probabilities.get(name)
        extra = f"  P(relevant) {p:.2f}" if p is not None and relevance.source == "llm" else ""
        print(f"  {name:<{width}}  {relevance.labels[name]}  {desc}{extra}")
    kept = relevance.relevant()
    print(f"Detection will analyse {len(kept)} of {len(task.names)} features "
          f"({2 ** len(kept)} hypotheses instead of {2 ** len(task.names)}): {', '.join(kept) or 'none'}")
    return 0


def _run_resources(args: argparse.Namespace) -> tuple[int, str | None]:
    """--jobs and the Ray cluster's address, checked together; a note when --jobs cannot apply."""
    from .experiments.executors import ray_address

    if args.ray_address and args.executor != "ray":
        raise AsqError("--ray-address needs --executor ray")
    address = ray_address(args.ray_address) if args.executor == "ray" else None
    if address and args.jobs is not None:
        print(f"asq: note: --jobs is ignored on the Ray cluster at {address} (its CPUs decide)", file=sys.stderr)
    return args.jobs or os.cpu_count() or 1, address


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .experiments.reproduce import reproduce

    jobs, address = _run_resources(args)
    result = reproduce(args.out, quick=args.quick, jobs=jobs, progress=not args.quiet, executor=args.executor,
                       detector=args.detector, seeds=args.seeds, ray_address=address)
    print((Path(args.out) / "report.md").read_text())
    print(f"Wrote results.csv, summary.csv/.md, detection.csv/.md, the figures and report.md to {args.out} "
          f"in {result['seconds']:.0f} s")
    return 0


def _add_detector_argument(parser: argparse.ArgumentParser, default: str = "independent") -> None:
    """``--detector``: the paper's where the paper is reproduced, the joint one for people's own data (`asq detect`),
    which the robustness table of benchmarks/detection.py backs: no worse anywhere, far better on skewed and
    correlated features."""
    parser.add_argument("--detector", choices=("independent", "joint"), default=default,
                        help="joint: the variances' joint density per hypothesis, over a range of rationality "
                             "(no worse than the paper's on any pool measured, far better on skewed or correlated "
                             "features); independent: the paper's (each feature's variance alone, multiplied) "
                             f"(default: {default})")


def _add_run_arguments(parser: argparse.ArgumentParser, detector: bool = True) -> None:
    if detector:
        _add_detector_argument(parser)
    parser.add_argument("--jobs", type=_int_at_least(1), default=None,
                        help="worker processes (default: one per core); results do not depend on it")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="local process pool (default) or ray (pip install 'asqrl[ray]')")
    parser.add_argument("--ray-address", metavar="ADDRESS",
                        help="with --executor ray: the existing Ray cluster to run on (default: $RAY_ADDRESS; "
                             "none: a private local instance)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _int_at_least(least: int):
    """An argparse type: an integer >= ``least`` (so a bad value is the subcommand's usage error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be at least {least}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


_positive_float.__name__ = "number"


def _beta(text: str) -> float | str:
    """``auto`` or a positive number."""
    return "auto" if text.strip().lower() == "auto" else _positive_float(text)


_beta.__name__ = "number or auto"


def _add_llm_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("language model (OpenAI-compatible chat completions)")
    group.add_argument("--base-url", help="endpoint, e.g. http://localhost:11434/v1 (default: $OPENAI_BASE_URL "
                                          "or OpenAI)")
    group.add_argument("--model", help="model name (default: $ASQ_LLM_MODEL)")
    group.add_argument("--api-key", help="API key (default: $OPENAI_API_KEY; local servers need none)")
    group.add_argument("--samples", type=_int_at_least(1), default=1,
                       help="answers per feature; majority vote (default: 1)")
    group.add_argument("--timeout", type=_positive_float, default=120.0, help="seconds per request (default: 120)")
    group.add_argument("--reasoning-effort", help="e.g. high (sent only when given)")
    group.add_argument("--no-json-mode", action="store_true", help="do not ask the server for a JSON response format")


def _add_env_argument(parser: argparse.ArgumentParser, default: str, help: str) -> None:
    """``--env NAME``; the old positional spelling (``asq experiment grid``) still works, with a note."""
    parser.add_argument("--env", default=None, help=f"{help} (default: {default})")
    parser.add_argument("env_positional", nargs="?", metavar="ENV", help=argparse.SUPPRESS)
    parser.set_defaults(env_default=default)


def _add_features_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--features", type=int, choices=(4, 8), help=argparse.SUPPRESS)  # deprecated: --env jaco8


def _note(text: str) -> None:
    print(f"asq: note: {text}", file=sys.stderr)


def _normalise(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Resolve deprecated spellings into the current ones and check what argparse cannot; one place for all commands."""
    command = args.command
    if hasattr(args, "env_default"):
        if args.env_positional is not None:
            if args.env is not None and args.env != args.env_positional:
                parser.error(f"two environments given: {args.env_positional} and --env {args.env}")
            _note(f"`asq {command} {args.env_positional}` is deprecated; write `asq {command} --env "
                  f"{args.env_positional}`")
            args.env = args.env_positional
        if args.env is None:
            args.env = args.env_default
    if getattr(args, "features", None) is not None:
        if args.env not in ("jaco", "jaco8"):
            parser.error("--features applies to the jaco environment only")
        args.env = "jaco8" if args.features == 8 else "jaco"
        _note(f"--features is deprecated; write --env {args.env}")
    if command == "relevance" and args.task is not None:
        if args.task_file is not None:
            parser.error("give the task file once, as --task-file FILE")
        _note("`asq relevance --task FILE` is deprecated; write --task-file FILE")
        args.task_file = args.task
    if command == "detect" and args.relevance is not None:
        if args.relevance not in ("llm", "static"):
            if args.task_file is not None:
                parser.error("give the task file once, as --task-file FILE")
            _note(f"--relevance FILE is deprecated; write --relevance static --task-file {args.relevance}")
            args.relevance, args.task_file = "static", args.relevance
        elif args.task_file is None and not args.env:
            parser.error(f"--relevance {args.relevance} needs --task-file FILE or --env ENV (the instruction and the features' "
                         "descriptions" + (" and labels)" if args.relevance == "static" else ")"))


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, naming the (sub)command whose ``--help`` shows its usage."""

    def parse_args(self, args=None, namespace=None):  # unknown arguments: the subcommand's usage error, not ours
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            getattr(parsed, "subparser", self).error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"asq: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    from .envs.arm.demos import LIMIT_TOLERANCE

    parser = _Parser(
        prog="asq",
        description="ASQ: find the reward features your demonstrations left underspecified, "
                    "ask about them, and learn the reward with weighted MaxEnt IRL.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser("demo", help="one whole teaching episode with a simulated human",
                          description="Run one ASQ teaching episode on a built-in environment with a simulated human.")
    demo.add_argument("--env", default="grid", help="environment: grid, jaco, jaco8, jaco-plain, franka or a scene "
                                                    "file (default: grid)")
    demo.add_argument("--neglect", nargs="+", metavar="FEATURE",
                      help="features the simulated person neglects (default: one at random)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    demo.add_argument("--initial", type=_int_at_least(2), default=10, help="initial demonstrations (default: 10)")
    demo.add_argument("--extra", type=_int_at_least(0), default=5, help="targeted demonstrations (default: 5)")
    demo.add_argument("--pairs", type=_int_at_least(1),
                      help="an arm's start-goal pairs of the pool (default: the scene's, 5000 unless it says "
                           "otherwise)")
    demo.add_argument("--plot", metavar="PNG", help="also draw the initial and targeted demonstrations")
    demo.add_argument("--json", action="store_true", help="print one JSON document")
    _add_detector_argument(demo)
    demo.set_defaults(func=cmd_demo)

    detect = sub.add_parser("detect", help="which features do my demonstrations underspecify?",
                            description="Detect underspecified features in your own demonstrations. Both CSV files "
                                        "have a header of feature names and one row per trajectory (trajectory "
                                        "feature sums, larger is better).")
    detect.add_argument("--pool", help="CSV of candidate trajectories (builds the references)")
    detect.add_argument("--demos", required=True,
                        help="CSV of the initial demonstrations, or with --env a demos.npz from `asq demos import`")
    detect.add_argument("--env", help="an arm environment (jaco, franka, or a scene file path/to/scene.toml or "
                                      ".json) whose pool builds the references (instead of --pool)")
    detect.add_argument("--pairs", type=_int_at_least(1), help="with --env: start-goal pairs of its pool (default: the scene's, "
                                                                   "5000 unless it says otherwise)")
    detect.add_argument("--beta", type=_beta, default=None,
                        help="rationality of the reference demonstrators, or auto: estimated from the "
                             "demonstrations by maximum likelihood (default: with --env, the environment's "
                             f"beta_ref, 80 for the arms; with --pool, {DEFAULT_BETA:g})")
    detect.add_argument("--seed", type=int, default=0, help="seed of the split and the references (default: 0)")
    detect.add_argument("--task", metavar="TEXT",
                        help='task phrase for the question (default: the environment\'s, else "do the task")')
    detect.add_argument("--relevance", metavar="static|llm",
                        help="filter features by relevance: the task file's labels (static) or the language "
                             "model (llm); needs --task-file, or --env (its task: a scene file's instruction and "
                             "labels, or its task file)")
    detect.add_argument("--task-file", metavar="FILE",
                        help="task file (TOML or JSON: instruction, feature descriptions, optional labels)")
    detect.add_argument("--prior-strength", type=float, default=1.0,
                        help="strength λ of the relevance prior p = ½·r^λ (default: 1)")
    detect.add_argument("--no-cache", action="store_true", help="rebuild the reference distributions, ask the model anew")
    _add_llm_arguments(detect)
    detect.add_argument("--json", action="store_true", help="print one JSON document")
    _add_detector_argument(detect, default="joint")
    detect.set_defaults(func=cmd_detect)

    demos = sub.add_parser("demos", help="recorded demonstrations in (ROS 2 bags, CSV, NPZ)",
                           description="Work with recorded joint trajectories of an arm environment.")
    demos_sub = demos.add_subparsers(dest="action", required=True, metavar="ACTION")
    importer = demos_sub.add_parser(
        "import", help="read recordings into demos.npz",
        description="Read recordings (a ROS 2 bag folder, a .db3 or .mcap bag file, a CSV with t and joint "
                    "columns, an NPZ with t and q), resample each demonstration to the pool's waypoints uniformly "
                    "in time, compute the environment's features, and write demos.npz. Nothing is written when any "
                    "input is refused.")
    importer.add_argument("--env", required=True, help="arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)")
    importer.add_argument("paths", nargs="+", metavar="PATH", help="recordings, one demonstration each unless "
                                                                   "--split-gap cuts them")
    importer.add_argument("--out", required=True, help="the demos.npz to write")
    importer.add_argument("--topic", default="/joint_states", help="JointState topic in bags (default: /joint_states)")
    importer.add_argument("--joint-map", metavar="FILE", help="TOML/JSON: robot joint name -> recorded name")
    importer.add_argument("--split-gap", type=float, metavar="SECONDS",
                          help="cut recordings where the arm rests (or no sample arrives) this long")
    importer.add_argument("--limit-tolerance", type=float, default=LIMIT_TOLERANCE, metavar="RAD",
                          help="readings beyond a URDF joint limit by at most this are clipped to it, with a "
                               f"warning; further, the recording is refused (default: {LIMIT_TOLERANCE:g} rad)")
    importer.add_argument("--pairs", type=_int_at_least(1),
                          help="start-goal pairs of the environment's pool, against which the recordings' coverage "
                               "is checked (default: the scene's pool.pairs, 5000 unless it says otherwise)")
    importer.add_argument("--json", action="store_true", help="print one JSON document")
    importer.set_defaults(func=cmd_demos)

    learn = sub.add_parser("learn", help="learn a reward from recorded demonstrations",
                           description="Weighted MaxEnt IRL on an environment's pool from demos.npz; with "
                                       "--targeted, ASQ's weighting (beta_low on the asked features in the initial "
                                       "demonstrations, beta_high on them in the targeted ones).")
    learn.add_argument("--env", required=True, help="arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)")
    learn.add_argument("--demos", required=True, help="demos.npz of the initial demonstrations")
    learn.add_argument("--targeted", metavar="FILE", help="demos.npz of targeted demonstrations")
    learn.add_argument("--asked", metavar="F1,F2", help="the features the targeted demonstrations were asked about")
    learn.add_argument("--weights", choices=("asq", "uniform"), default="asq", help="weighting (default: asq)")
    learn.add_argument("--beta-high", type=_positive_float, help="beta_high (default: the environment's tuning)")
    learn.add_argument("--beta-low", type=float, help="beta_low (default: the environment's tuning)")
    learn.add_argument("--pairs", type=_int_at_least(1), help="start-goal pairs of the pool (default: the scene's pool.pairs, 5000 "
                                                                   "unless it says otherwise)")
    learn.add_argument("--out", required=True, help="theta.json to write")
    learn.set_defaults(func=cmd_learn)

    rollout = sub.add_parser("rollout", help="the trajectory a learned reward ranks best, timed for a controller",
                             description="Pick the pool trajectory to --target (or ending near --goal) that the "
                                         "learned reward ranks best, "
                                         "time it so that no joint exceeds --speed of its velocity limit, and "
                                         "write it as CSV, JSON (trajectory_msgs/JointTrajectory) or an MCAP bag.")
    rollout.add_argument("--env", required=True, help="arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)")
    rollout.add_argument("--theta", required=True, help="theta.json from `asq learn`")
    rollout.add_argument("--target", help="a named target of the scene, e.g. C (franka)")
    rollout.add_argument("--goal", type=_goal, metavar="X,Y,Z",
                         help="or a point in the base frame (m): the trajectory must end near it (sampled goals)")
    rollout.add_argument("--goal-tolerance", type=float, default=GOAL_TOLERANCE, metavar="M",
                         help=f"how near --goal a trajectory must end (default: {GOAL_TOLERANCE:g} m)")
    rollout.add_argument("--start", metavar="FILE", help="a recording whose last sample is the arm's current pose "
                                                         "(the rollout first moves from it in a straight line)")
    rollout.add_argument("--speed", type=float, default=0.5,
                         help="fraction of each joint's velocity limit (default: 0.5)")
    rollout.add_argument("--pairs", type=_int_at_least(1), help="start-goal pairs of the pool (default: the scene's pool.pairs, 5000 "
                                                                   "unless it says otherwise)")
    rollout.add_argument("--out", required=True, help="FILE.csv, FILE.json or FILE.mcap")
    rollout.set_defaults(func=cmd_rollout)

    study = sub.add_parser("study",
                           help="the user study: protocol, server, simulated participants, export, backup, "
                                "analysis, power",
                           description="The paper's within-subjects user study as software.")
    study_sub = study.add_subparsers(dest="action", required=True, metavar="ACTION")
    init = study_sub.add_parser("init", help="write the paper's protocol as a study file",
                                description="Write the paper's study protocol (conditions, their introductions and "
                                            "prompts word for word, objectives, tasks, targets, environment) as a "
                                            "TOML file to edit.")
    init.add_argument("--out", required=True, help="the study file to write, e.g. study.toml")
    init.add_argument("--force", action="store_true", help="replace an existing file")
    init.add_argument("--recruitment", choices=["prolific"],
                      help="also write a [recruitment] section: participants join online through an entry link "
                           "(Prolific's parameters), joining open, placeholder completion codes to replace")
    init.set_defaults(func=cmd_study)
    serve = study_sub.add_parser("serve", help="run the study server (participant and experimenter pages)",
                                 description="Serve the study (JSON API under /api/) from a study file, keeping "
                                             "every record in an SQLite database.")
    serve.add_argument("--study", required=True, help="the study file (from `asq study init`)")
    serve.add_argument("--db", required=True, help="the SQLite database (created if missing)")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine)")
    serve.add_argument("--port", type=_int_at_least(1), default=8000, help="port (default: 8000)")
    serve.add_argument("--admin-token", help="the experimenter's token (default: $ASQ_STUDY_ADMIN_TOKEN, else a "
                                             "random one, printed)")
    serve.add_argument("--pairs", type=_int_at_least(1),
                       help="start-goal pairs of the environment's pool, for the Rollout condition (default: 5000)")
    serve.add_argument("--root-path", metavar="PREFIX",
                       help="behind a reverse proxy at a path prefix, e.g. /asq for https://lab.example.org/asq/ "
                            "(the proxy strips it before forwarding; docs/deploy/nginx.conf)")
    serve.add_argument("--forwarded-allow-ips", metavar="IPS",
                       help="the reverse proxy's addresses (comma-separated; networks as 10.0.0.0/8), whose "
                            "X-Forwarded-Proto, -For and -Prefix headers are trusted (default: nobody's; a proxy on "
                            "this machine: 127.0.0.1)")
    serve.set_defaults(func=cmd_study_serve)
    export = study_sub.add_parser("export", help="the study's data as tidy CSVs",
                                  description="Write participants.csv, demonstrations.csv (and trajectories/), "
                                              "tlx.csv and emphasis.csv.")
    export.add_argument("--db", required=True, help="the study database")
    export.add_argument("--out", required=True, help="folder to write into")
    export.set_defaults(func=cmd_study_export)
    backup = study_sub.add_parser("backup", help="copy the study database safely, while the study runs",
                                  description="Copy the study database with SQLite's online backup (one consistent "
                                              "snapshot; the server goes on writing), check the copy (PRAGMA "
                                              "integrity_check) and say what it holds. The copy is written beside "
                                              "--out and renamed into place when complete.")
    backup.add_argument("--db", required=True, help="the study database")
    backup.add_argument("--out", required=True, help="the backup file to write, e.g. study-backup.sqlite")
    backup.add_argument("--force", action="store_true", help="replace --out if it exists")
    backup.set_defaults(func=cmd_study_backup)
    sim = study_sub.add_parser("simulate", help="simulated participants through the study server's API",
                               description="Take simulated participants through a running study server, over its "
                                           "HTTP API; running it again resumes.")
    sim.add_argument("--url", required=True, help="the server, e.g. http://127.0.0.1:8000")
    sim.add_argument("--admin-token", help="the experimenter's token (default: $ASQ_STUDY_ADMIN_TOKEN)")
    sim.add_argument("--participants", type=_int_at_least(1), required=True, help="how many people in all")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    sim.add_argument("--pairs", type=_int_at_least(1), help="start-goal pairs of the environment's pool")
    sim.add_argument("--concurrency", type=_int_at_least(1), default=12,
                     help="how many take part at once, each in a thread (default: 12)")
    sim.add_argument("--think", type=float, default=0.0,
                     help="seconds each spends on a screen on average, as a person would, and a demonstration lasts "
                          "its own length (default: 0, as fast as the server answers)")
    sim.add_argument("--arm", action="store_true",
                     help="each also opens the 3D view, as a browser tab would, while taking part")
    sim.set_defaults(func=cmd_study_simulate)
    ana = study_sub.add_parser("analyze", help="the study's analysis as the paper ran it",
                               description="Analyse `asq study export`'s files as the paper did: reward improvement "
                                           "(learned from each participant's demonstrations, repeated, median), "
                                           "mixed models for reward, workload and duration, the preference test, "
                                           "emphasis and demonstration statistics; writes report.md, "
                                           "analysis.json and the figures.")
    ana.add_argument("--data", required=True, help="the folder `asq study export` wrote")
    ana.add_argument("--out", required=True, help="where to write the report, the tables and the figures")
    ana.add_argument("--repeats", type=_int_at_least(1), default=100,
                     help="repeats of reward learning, of which the median is taken (default: 100, the paper's)")
    ana.add_argument("--samples", type=_int_at_least(20), default=2000,
                     help="training trajectories drawn afresh per repeat as MaxEnt's sample set (default: 2000)")
    ana.add_argument("--engine", choices=("python", "r"), default="python",
                     help="fit the mixed models in Python (default) or in R (lme4, lmerTest, emmeans)")
    ana.add_argument("--seed", type=int, default=0, help="random seed of the repeats (default: 0)")
    ana.add_argument("--pairs", type=_int_at_least(1), help="start-goal pairs of the environment's pool (the one "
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
    ana.add_argument("--json", action="store_true", help="print the results as JSON")
    ana.set_defaults(func=cmd_study_analyze)
    pw = study_sub.add_parser("power", help="how many participants: simulated studies, analysed",
                              description="Simulate whole studies in process with the simulated participants' model "
                                          "and analyse each as `asq study analyze` does; report for each number of "
                                          "participants the probability of detecting the condition effect on "
                                          "reward improvement.")
    pw.add_argument("--participants", type=_int_list, default=[6, 12, 24],
                    help="numbers of participants to try, comma-separated (default: 6,12,24)")
    pw.add_argument("--simulations", type=_int_at_least(2), default=200, help="studies per number (default: 200)")
    pw.add_argument("--study", help="the study file (default: the paper's protocol)")
    pw.add_argument("--alpha", type=float, default=0.05, help="significance level (default: 0.05)")
    pw.add_argument("--samples", type=_int_at_least(20), default=2000,
                    help="training trajectories in each repeat's sample set for MaxEnt, drawn afresh for every "
                         "study and repeat; the whole training split if it has no more (default: 2000)")
    pw.add_argument("--repeats", type=_int_at_least(1), default=1,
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
    pw.add_argument("--pairs", type=_int_at_least(1), help="start-goal pairs of the environment's pool")
    pw.add_argument("--out", default="study-power", help="folder for power.csv and power.png (default: study-power)")
    pw.add_argument("--json", action="store_true", help="print the table as JSON")
    _add_run_arguments(pw, detector=False)
    pw.set_defaults(func=cmd_study_power)

    stats_p = sub.add_parser("stats", help="statistics as a study paper reports them",
                             description="Mixed models as lme4/lmerTest/emmeans compute them.")
    stats_sub = stats_p.add_subparsers(dest="action", required=True, metavar="ACTION")
    lmm = stats_sub.add_parser("lmm", help="outcome ~ factor + covariates + factor covariates + (1 | group), REML",
                               description="Fit a random-intercept linear mixed model by REML; type-III F test "
                                           "of the factor (Satterthwaite df), estimated marginal means and "
                                           "Tukey-adjusted pairwise contrasts (each at its Satterthwaite df).")
    lmm.add_argument("--table", required=True, help="a tidy CSV, one row per observation")
    lmm.add_argument("--outcome", required=True, help="the numeric outcome column")
    lmm.add_argument("--group", default="participant", help="the random-intercept grouping (default: participant)")
    lmm.add_argument("--factor", default="condition", help="the factor tested (default: condition)")
    lmm.add_argument("--covariates", help="numeric covariates, comma-separated (default: position, unless "
                                          "--factor-covariates names it; '' for none)")
    lmm.add_argument("--factor-covariates", default="",
                     help="categorical nuisance covariates, comma-separated (treatment coding, R's factor(); "
                          "marginal means average over their levels with equal weights, as emmeans does), "
                          "e.g. --factor-covariates position for position as a factor")
    lmm.add_argument("--levels", help="the factor's levels in order, comma-separated (default: first appearance)")
    lmm.add_argument("--engine", choices=("python", "r"), default="python",
                     help="python (default) or r (Rscript with lme4, lmerTest, emmeans)")
    lmm.add_argument("--json", action="store_true", help="print one JSON document")
    lmm.set_defaults(func=cmd_stats_lmm)

    pool = sub.add_parser("pool", help="build or describe an arm's trajectory pool",
                          description="Build an arm environment's pool (pool.npz: joint positions, features, split, "
                                      "pair, target) or print its feature statistics.")
    _add_env_argument(pool, "jaco", "arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)")
    pool.add_argument("--out", help="folder to write pool.npz into")
    pool.add_argument("--pairs", type=_int_at_least(1),
                      help="start-goal pairs (default: the scene's pool.pairs, 5000 unless it says otherwise)")
    pool.add_argument("--per-pair", type=_int_at_least(1), default=10,
                      help="perturbed trajectories per pair (default: 10)")
    pool.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    pool.add_argument("--scene", help="the environment's robot in this scene file instead of its own (or give the "
                                      "scene file as --env)")
    pool.add_argument("--stats", metavar="DIR", help="describe the pool in DIR instead of building one")
    pool.add_argument("--quiet", action="store_true", help="no progress bar")
    pool.add_argument("--json", action="store_true", help="print one JSON document")
    pool.set_defaults(func=cmd_pool)

    render = sub.add_parser("render", help="pictures of an arm's scene and trajectories",
                            description="Draw the scene with the arm along one trajectory (PyBullet, headless) "
                                        "and/or a top-down plot of tool paths.")
    _add_env_argument(render, "jaco", "arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)")
    render.add_argument("--pool", required=True, help="folder with pool.npz")
    render.add_argument("--index", type=int, default=0, help="trajectory to draw (default: 0)")
    render.add_argument("--out", help="PNG of the 3-D scene")
    render.add_argument("--top-down", metavar="PNG", help="PNG of the pair's end-effector paths from above")
    render.add_argument("--scene", help="scene file (default: the one the pool was built in)")
    render.set_defaults(func=cmd_render)

    relevance = sub.add_parser("relevance", help="which features matter for the task (language model or labels)",
                               description="Label each feature relevant (1) or not (0) for the task, with the "
                                           "paper's prompt to an OpenAI-compatible endpoint, or from a task file.")
    relevance.add_argument("--env", default="jaco8", help="environment whose task to use (default: jaco8)")
    _add_features_argument(relevance)
    relevance.add_argument("--task-file", metavar="FILE", help="your own task file (TOML or JSON) instead of the "
                                                               "environment's")
    relevance.add_argument("--task", help=argparse.SUPPRESS)  # deprecated spelling of --task-file
    relevance.add_argument("--source", choices=("llm", "static"), default="llm",
                           help="llm (default) or static (the task file's labels)")
    relevance.add_argument("--no-cache", action="store_true", help="ask the model even if the answer is cached")
    relevance.add_argument("--json", action="store_true", help="print one JSON document")
    _add_llm_arguments(relevance)
    relevance.set_defaults(func=cmd_relevance)

    experiment = sub.add_parser("experiment", help="the paper's simulated experiment on an environment",
                                description="Each feature underspecified in turn, 10 initial and 0-5 extra "
                                            "demonstrations, the five methods; writes results.csv, figure.png, summary.md.")
    _add_env_argument(experiment, "grid", "environment: grid, jaco, jaco8 (8 features, filtered by relevance), "
                                          "franka or a scene file")
    experiment.add_argument("--seeds", type=_int_at_least(1), default=5, help="number of seeds (default: 5)")
    experiment.add_argument("--out", help="output folder (default: runs/ENV)")
    _add_features_argument(experiment)
    _add_run_arguments(experiment)
    experiment.set_defaults(func=cmd_experiment)

    reproduce = sub.add_parser("reproduce", help="every simulated experiment of the paper, figures and report",
                               description="Grid; Jaco 4-feature singles and pairs; Jaco 8-feature with relevance "
                                           "filtering; five methods, 0-5 extra demonstrations, 5 seeds. Resumable.")
    reproduce.add_argument("--out", default="runs/reproduce", help="output folder (default: runs/reproduce)")
    reproduce.add_argument("--quick", action="store_true", help="reduced version (2 seeds, small Jaco pool) for CI")
    reproduce.add_argument("--seeds", type=_int_at_least(1),
                           help="seeds per condition (default: 5, the paper's; 2 with --quick)")
    _add_run_arguments(reproduce)
    reproduce.set_defaults(func=cmd_reproduce)
    for command in [*sub.choices.values(), *demos_sub.choices.values(), *study_sub.choices.values(),
                    *stats_sub.choices.values()]:
        command.set_defaults(subparser=command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``asq`` command; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        _normalise(args.subparser, args)
    except SystemExit as exc:  # a usage error (already reported in one line) or --help
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    try:
        return args.func(args)
    except AsqError as exc:
        print(f"asq: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"asq: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("asq: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
