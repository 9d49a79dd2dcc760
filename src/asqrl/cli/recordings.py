"""``asq demos import``, ``asq learn`` and ``asq rollout``: recorded joint trajectories in, a learned reward, a
timed trajectory out."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import AsqError
from .arguments import goal, int_at_least, names, positive_float
from .output import warn

ARM_ENV_HELP = "arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)"
POOL_PAIRS_HELP = "start-goal pairs of the pool (default: the scene's pool.pairs, 5000 unless it says otherwise)"


def arm_environment(env_name: str, pairs: int | None = None, what: str = "recorded demonstrations"):
    """The arm environment of ``--env`` (a name or a scene file); a one-line error for one without an arm."""
    from ..envs.base import get_environment

    env = get_environment(env_name, **({"pairs": pairs} if pairs else {}))
    if env.arm is None:
        raise AsqError(f"{env_name!r} is not an arm environment; {what} need one (jaco, franka, or a scene file "
                       "path/to/scene.json)")
    return env


def made_elsewhere(path: str, what: str, made_with: str, key: str, env) -> str:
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


def environment_demonstrations(env_name: str, path: str, pairs: int | None = None):
    """An arm environment, its pool, and the feature names, sums and whole record of a ``demos.npz`` made for it."""
    from ..envs.arm.demos import load_demonstrations

    env = arm_environment(env_name, pairs)
    demos = load_demonstrations(path)
    if demos.scene_key != env.arm.scene_key():
        raise AsqError(made_elsewhere(path, "imported", demos.made_with, demos.scene_key, env))
    missing = [n for n in env.names if n not in demos.feature_names]
    if missing:
        raise AsqError(f"{path} was imported for another scene: it lacks the features {', '.join(missing)}")
    columns = [demos.feature_names.index(n) for n in env.names]
    return env, env.make_pool(), list(env.names), demos.features[:, columns], demos


def cmd_demos(args: argparse.Namespace) -> int:
    from ..envs.arm.demos import import_demonstrations, load_joint_map, pool_coverage, save_demonstrations

    env = arm_environment(args.env, args.pairs, "recordings")
    joint_map = load_joint_map(args.joint_map) if args.joint_map else None
    if args.split_gap is not None and not args.split_gap > 0:
        raise AsqError(f"--split-gap must be a positive number of seconds, got {args.split_gap}")
    demos = import_demonstrations(env.arm, args.paths, args.topic, joint_map, args.split_gap, args.limit_tolerance,
                                  env.spec or env.name, warn)
    path = save_demonstrations(demos, args.out)
    outside = pool_coverage(env.arm, env.make_pool(), demos)
    if outside:
        warn(outside)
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


def cmd_learn(args: argparse.Namespace) -> int:
    import sys

    import numpy as np

    from ..irl import WeightedMaxEntIRL
    from ..rollout import LearnedReward
    from ..weighting import Rationality, demonstration_rationalities

    env, pool, features, initial, _ = environment_demonstrations(args.env, args.demos, args.pairs)
    targeted = np.zeros((0, len(features)))
    if args.targeted:
        targeted = environment_demonstrations(args.env, args.targeted, args.pairs)[3]
    elif args.asked:
        raise AsqError("--asked names what the targeted demonstrations focus on; give them with --targeted FILE")
    asked = names(args.asked)
    if (args.beta_high is None) != (args.beta_low is None):
        raise AsqError("give both --beta-high and --beta-low, or neither (the environment's tuning)")
    if args.beta_high is not None:
        levels = Rationality(args.beta_high, args.beta_low)
    else:  # as `asq demo` tunes, cached
        from ..experiments.tuning import environment_rationality

        levels = environment_rationality(env, pool, max(2, len(initial)), progress=sys.stderr.isatty())
    betas = demonstration_rationalities(tuple(features), len(initial), len(targeted), asked, levels, args.weights)
    demos = pool.normalize(np.concatenate([initial, targeted]))
    theta = WeightedMaxEntIRL(n_iter=env.n_iter, lr=env.lr).fit(demos, betas, pool.phi("train")).theta_
    LearnedReward(tuple(features), theta, pool.low, pool.span, env.name, env.spec or env.name, env.arm.scene_key(),
                  pool.fingerprint(), args.weights, levels.high, levels.low, asked, len(initial),
                  len(targeted)).write(args.out)
    print(f"Learned reward weights (features normalised on the {env.name} pool's training split):")
    for name, value in zip(features, theta):
        print(f"  {name:<8} {value:8.3f}")
    print(f"beta_high {levels.high:g}, beta_low {levels.low:g}, weighting {args.weights}; wrote {args.out}")
    return 0


def cmd_rollout(args: argparse.Namespace) -> int:
    from ..rollout import FORMATS, best_trajectory, lead_in, read_learned_reward, rows_near, rows_to_target, \
        time_scale, write_trajectory

    env = arm_environment(args.env, args.pairs, "rollouts")
    if Path(args.out).suffix not in FORMATS:
        raise AsqError(f"--out must end in {', '.join(FORMATS)}, got {args.out!r}")
    reward = read_learned_reward(args.theta)
    if list(reward.features) != list(env.names):
        made = f" in the scene of --env {reward.made_with}" if reward.made_with else ""
        use = f"; use it with --env {reward.made_with}" if reward.made_with else ""
        raise AsqError(f"{args.theta} was learned{made} over the features {', '.join(reward.features)}, "
                       f"not {env.name}'s ({', '.join(env.names)}){use}")
    if reward.scene_key is not None and reward.scene_key != env.arm.scene_key():
        raise AsqError(made_elsewhere(args.theta, "learned", reward.made_with, reward.scene_key, env))
    if (args.target is None) == (args.goal is None):
        raise AsqError("give --target NAME (a scene with named targets) or --goal x,y,z (any scene), not both")
    pool = env.make_pool()
    if args.target is not None:
        if not env.arm.scene.endpoints.targets:
            raise AsqError(f"{env.name}'s goals are sampled, not named: give --goal x,y,z instead of --target")
        rows, where = rows_to_target(env.arm, pool, args.target, env.name), f"to target {args.target}"
    else:
        if not args.goal_tolerance > 0:
            raise AsqError(f"--goal-tolerance must be a positive number of metres, got {args.goal_tolerance}")
        rows = rows_near(env.arm, pool, args.goal, args.goal_tolerance)
        where = f"ending within {args.goal_tolerance:g} m of ({', '.join(f'{v:g}' for v in args.goal)})"
    row = int(rows[best_trajectory(reward.theta, reward.phi(pool, rows))])
    q = pool.info["q"][row]
    chain = env.arm.chain
    if args.start:
        from ..envs.arm.demos import check_limits
        from ..recordings import read_recording

        recording, _ = check_limits(env.arm, read_recording(args.start, chain.joint_names))
        q = lead_in(recording.q[-1], q, chain.continuous)
    t = time_scale(q, chain.velocity, args.speed)
    path = write_trajectory(args.out, t, q, chain.joint_names)
    end = env.arm.ends(q[None])[0, 1]
    print(f"Wrote {path}: pool trajectory {row} {where}, the best of {len(rows)} under the learned reward"
          f"{', after a straight move from the given start' if args.start else ''}; it ends at "
          f"({', '.join(f'{v:.3f}' for v in end)}); {len(q)} waypoints over {t[-1]:.2f} s, every joint at most "
          f"{args.speed:g} of its velocity limit")
    return 0


def add_demos(sub) -> None:
    from ..tolerances import LIMIT_TOLERANCE

    demos = sub.add_parser("demos", help="recorded demonstrations in (ROS 2 bags, CSV, NPZ)",
                           description="Work with recorded joint trajectories of an arm environment.")
    demos_sub = demos.add_subparsers(dest="action", required=True, metavar="ACTION")
    importer = demos_sub.add_parser(
        "import", help="read recordings into demos.npz",
        description="Read recordings (a ROS 2 bag folder, a .db3 or .mcap bag file, a CSV with t and joint "
                    "columns, an NPZ with t and q), resample each demonstration to the pool's waypoints uniformly "
                    "in time, compute the environment's features, and write demos.npz. Nothing is written when any "
                    "input is refused.")
    importer.add_argument("--env", required=True, help=ARM_ENV_HELP)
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
    importer.add_argument("--pairs", type=int_at_least(1),
                          help="start-goal pairs of the environment's pool, against which the recordings' coverage "
                               "is checked (default: the scene's pool.pairs, 5000 unless it says otherwise)")
    importer.add_argument("--json", action="store_true", help="print one JSON document")
    importer.set_defaults(func=cmd_demos)


def add_learn(sub) -> None:
    learn = sub.add_parser("learn", help="learn a reward from recorded demonstrations",
                           description="Weighted MaxEnt IRL on an environment's pool from demos.npz; with "
                                       "--targeted, ASQ's weighting (beta_low on the asked features in the initial "
                                       "demonstrations, beta_high on them in the targeted ones).")
    learn.add_argument("--env", required=True, help=ARM_ENV_HELP)
    learn.add_argument("--demos", required=True, help="demos.npz of the initial demonstrations")
    learn.add_argument("--targeted", metavar="FILE", help="demos.npz of targeted demonstrations")
    learn.add_argument("--asked", metavar="F1,F2", help="the features the targeted demonstrations were asked about")
    learn.add_argument("--weights", choices=("asq", "uniform"), default="asq", help="weighting (default: asq)")
    learn.add_argument("--beta-high", type=positive_float, help="beta_high (default: the environment's tuning)")
    learn.add_argument("--beta-low", type=float, help="beta_low (default: the environment's tuning)")
    learn.add_argument("--pairs", type=int_at_least(1), help=POOL_PAIRS_HELP)
    learn.add_argument("--out", required=True, help="theta.json to write")
    learn.set_defaults(func=cmd_learn)


def add_rollout(sub) -> None:
    from ..tolerances import GOAL_TOLERANCE

    rollout = sub.add_parser("rollout", help="the trajectory a learned reward ranks best, timed for a controller",
                             description="Pick the pool trajectory to --target (or ending near --goal) that the "
                                         "learned reward ranks best, "
                                         "time it so that no joint exceeds --speed of its velocity limit, and "
                                         "write it as CSV, JSON (trajectory_msgs/JointTrajectory) or an MCAP bag.")
    rollout.add_argument("--env", required=True, help=ARM_ENV_HELP)
    rollout.add_argument("--theta", required=True, help="theta.json from `asq learn`")
    rollout.add_argument("--target", help="a named target of the scene, e.g. C (franka)")
    rollout.add_argument("--goal", type=goal, metavar="X,Y,Z",
                         help="or a point in the base frame (m): the trajectory must end near it (sampled goals)")
    rollout.add_argument("--goal-tolerance", type=float, default=GOAL_TOLERANCE, metavar="M",
                         help=f"how near --goal a trajectory must end (default: {GOAL_TOLERANCE:g} m)")
    rollout.add_argument("--start", metavar="FILE", help="a recording whose last sample is the arm's current pose "
                                                         "(the rollout first moves from it in a straight line)")
    rollout.add_argument("--speed", type=float, default=0.5,
                         help="fraction of each joint's velocity limit (default: 0.5)")
    rollout.add_argument("--pairs", type=int_at_least(1), help=POOL_PAIRS_HELP)
    rollout.add_argument("--out", required=True, help="FILE.csv, FILE.json or FILE.mcap")
    rollout.set_defaults(func=cmd_rollout)


COMMANDS = {"demos": add_demos, "learn": add_learn, "rollout": add_rollout}
