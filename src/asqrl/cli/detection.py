"""``asq detect`` (which features your demonstrations underspecify) and ``asq relevance`` (which matter)."""

from __future__ import annotations

import argparse
import json
import sys

from ..errors import AsqError
from .arguments import DEFAULT_BETA, add_detector_argument, add_features_argument, add_llm_arguments, beta, \
    int_at_least, llm_options
from .output import detection_json, print_posterior, print_variances, warn, warn_floored


def ask_llm(task, args: argparse.Namespace):
    """The language model's relevance labels for ``task``, with a progress bar; a one-line error for any missing."""
    from tqdm.auto import tqdm

    from ..relevance.sources import ask_llm as ask

    with tqdm(total=len(task.names), desc="asking the language model", unit="feature",
              disable=args.json or not sys.stderr.isatty(), leave=False) as bar:
        relevance = ask(task, use_cache=not args.no_cache, progress=bar.update, **llm_options(args))
    if relevance.errors:
        failed = "; ".join(f"{n}: {e}" for n, e in relevance.errors.items())
        raise AsqError(f"no label for {len(relevance.errors)} feature(s): {failed}")
    return relevance


def cmd_detect(args: argparse.Namespace) -> int:
    from ..detection import detect
    from ..features import Feature
    from ..files import as_pool_columns, read_feature_csv
    from ..pool import TrajectoryPool
    from ..query import explanation, make_query
    from ..reference import cached_references
    from .recordings import environment_demonstrations

    if args.env and args.pool:
        raise AsqError("give --pool or --env, not both: --env uses the environment's own pool")
    if args.pairs and not args.env:
        raise AsqError("--pairs sets the size of an environment's pool; it applies with --env only")
    env = None
    if args.env:
        env, pool, demo_names, demo_raw, recorded = environment_demonstrations(args.env, args.demos, args.pairs)
        pool_names, pool_raw = list(pool.names), pool.raw
    elif not args.pool:
        raise AsqError("give --pool POOL.csv (your candidate trajectories) or --env ENV (a built-in environment's pool)")
    else:
        pool_names, pool_raw = read_feature_csv(args.pool, "pool")
        demo_names, demo_raw = read_feature_csv(args.demos, "demonstrations")
    demo_raw = as_pool_columns(demo_names, demo_raw, pool_names)
    if len(demo_raw) < 2:
        raise AsqError(f"need at least 2 demonstrations to compute a variance, got {len(demo_raw)}")
    if env is None:
        from ..coverage import coverage_warning, outside_range

        pool = TrajectoryPool(pool_raw, [Feature(n) for n in pool_names], split_seed=args.seed)
        outside = coverage_warning(outside_range(pool.raw[pool.indices("train")], demo_raw, pool.names))
    else:
        from ..envs.arm.demos import pool_coverage

        outside = pool_coverage(env.arm, pool, recorded)
    demos = pool.normalize(demo_raw)
    n = len(demos)
    prior, analysed, relevance = None, pool, None
    if args.relevance:
        from ..relevance import load_task, relevance_prior, static_relevance

        task = load_task(args.task_file) if args.task_file else env.relevance_task()  # the scene's, or its task file
        relevance = ask_llm(task, args) if args.relevance == "llm" else static_relevance(task)
        kept, prior = relevance_prior(relevance, pool_names, args.prior_strength)
        analysed = pool.select(kept)
    estimate = None
    if args.beta == "auto":
        from ..beta import estimate_beta

        columns = [pool.names.index(name) for name in analysed.names]
        estimate = estimate_beta(demos[:, columns], analysed.phi("train"), analysed.names)
        beta_ref = estimate.beta
        if estimate.at_bound:
            warn(f"the demonstrations are about as likely at any beta from {beta_ref:g} up (the search's bound): "
                 f"the best of the pool for {', '.join(estimate.attended)}; the references use beta {beta_ref:g}")
    else:
        beta_ref = args.beta if args.beta is not None else (env.beta_ref if env is not None else DEFAULT_BETA)
    progress = not args.json and sys.stderr.isatty()

    def detect_at(b: float):
        references = cached_references(analysed, b, n, seed=args.seed, use_cache=not args.no_cache, progress=progress)
        joint = None
        if args.detector == "joint":
            from ..joint import cached_joint_references

            joint = cached_joint_references(analysed, b, n, seed=args.seed, use_cache=not args.no_cache,
                                            progress=progress)
        return references, joint, detect(demos, references, prior, names=pool.names, joint=joint)

    references, joint, detection = detect_at(beta_ref)
    if joint is not None and not joint.all_hypotheses:
        print(f"asq: note: {len(references.names)} features: the joint detector scores the {len(joint.masks)} "
              f"sampled hypotheses of the references, not all 2^{len(references.names)}", file=sys.stderr)
    from ..beta import beta_sensitivity

    sensitivity = beta_sensitivity(lambda b: detection.underspecified if b == beta_ref else
                                   detect_at(b)[2].underspecified, beta_ref, references.names)
    task = args.task or (env.task if env is not None else "do the task")
    text = explanation(make_query(detection.underspecified, pool.features, task))
    warn_floored(detection)
    if outside:
        warn(outside)
    if args.json:
        print(json.dumps({
            "underspecified": list(detection.underspecified),
            **detection_json(detection),
            "beta": beta_ref,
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
          f"training trajectories of the pool (beta_ref {beta_ref:.3g}{whose}).\n")
    print_variances(detection)
    print()
    print_posterior(detection)
    print(f"\nUnderspecified: {', '.join(detection.underspecified) or 'nothing'}")
    print(f"Sensitivity to beta: {sensitivity.line()}")
    print(f'Robot says: "{text}"')
    return 0


def cmd_relevance(args: argparse.Namespace) -> int:
    from ..envs.base import get_environment
    from ..relevance import load_task, static_relevance

    task = load_task(args.task_file) if args.task_file else get_environment(args.env).relevance_task()
    relevance = ask_llm(task, args) if args.source == "llm" else static_relevance(task)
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


def add_detect(sub) -> None:
    detect = sub.add_parser("detect", help="which features do my demonstrations underspecify?",
                            description="Detect underspecified features in your own demonstrations. Both CSV files "
                                        "have a header of feature names and one row per trajectory (trajectory "
                                        "feature sums, larger is better).")
    detect.add_argument("--pool", help="CSV of candidate trajectories (builds the references)")
    detect.add_argument("--demos", required=True,
                        help="CSV of the initial demonstrations, or with --env a demos.npz from `asq demos import`")
    detect.add_argument("--env", help="an arm environment (jaco, franka, or a scene file path/to/scene.toml or "
                                      ".json) whose pool builds the references (instead of --pool)")
    detect.add_argument("--pairs", type=int_at_least(1), help="with --env: start-goal pairs of its pool (default: the scene's, "
                                                                  "5000 unless it says otherwise)")
    detect.add_argument("--beta", type=beta, default=None,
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
    add_llm_arguments(detect)
    detect.add_argument("--json", action="store_true", help="print one JSON document")
    add_detector_argument(detect, default="joint")
    detect.set_defaults(func=cmd_detect)


def add_relevance(sub) -> None:
    relevance = sub.add_parser("relevance", help="which features matter for the task (language model or labels)",
                               description="Label each feature relevant (1) or not (0) for the task, with the "
                                           "paper's prompt to an OpenAI-compatible endpoint, or from a task file.")
    relevance.add_argument("--env", default="jaco8", help="environment whose task to use (default: jaco8)")
    add_features_argument(relevance)
    relevance.add_argument("--task-file", metavar="FILE", help="your own task file (TOML or JSON) instead of the "
                                                               "environment's")
    relevance.add_argument("--task", help=argparse.SUPPRESS)  # deprecated spelling of --task-file
    relevance.add_argument("--source", choices=("llm", "static"), default="llm",
                           help="llm (default) or static (the task file's labels)")
    relevance.add_argument("--no-cache", action="store_true", help="ask the model even if the answer is cached")
    relevance.add_argument("--json", action="store_true", help="print one JSON document")
    add_llm_arguments(relevance)
    relevance.set_defaults(func=cmd_relevance)


COMMANDS = {"detect": add_detect, "relevance": add_relevance}
