"""``asq pool`` and ``asq render``: an arm's trajectory pool and its pictures."""

from __future__ import annotations

import argparse
import json

from ..errors import AsqError
from .arguments import add_env_argument, int_at_least, is_scene_file
from .output import note

ARM_ENV_HELP = "arm environment: jaco, franka, or a scene file (path/to/scene.json or .toml)"


def pool_summary(data) -> str:
    import numpy as np

    n_train = int((data.split == "train").sum())
    return (f"{len(data.q)} trajectories of {data.q.shape[1]} waypoints from {len(np.unique(data.pair))} "
            f"start-goal pairs ({n_train} train / {int((data.split == 'val').sum())} val / "
            f"{int((data.split == 'test').sum())} test)")


def command_arm(args: argparse.Namespace, named: bool = False):
    """The arm of ``--env`` (in ``--scene`` when given), with the environment's name if ``named``; a one-line
    error for an environment without one."""
    from ..envs.arm import Arm, load_scene
    from ..envs.base import get_environment

    env = get_environment(args.env)
    if env.arm is None:
        raise AsqError(f"`asq {args.command}` needs an arm environment (jaco, jaco8, jaco-plain, franka); "
                       f"{args.env!r} has none" + (": use `asq demo --plot`" if args.command == "render" else ""))
    arm = Arm.from_scene(load_scene(args.scene)) if getattr(args, "scene", None) else env.arm
    return (env.name, arm) if named else arm


def cmd_pool(args: argparse.Namespace) -> int:
    from ..envs.arm import load_pool, pool_stats, save_pool

    name, arm = command_arm(args, named=True)
    if args.stats:
        data = load_pool(args.stats, arm.chain.dof)
        if "scene" in data.meta and data.meta["scene"] != arm.scene.raw:
            note(f"the pool in {args.stats} was built in another scene than {args.env}'s "
                 f"({data.meta.get('scene_source') or 'its own'}): these are its statistics")
        stats = pool_stats(data)
        if args.json:
            print(json.dumps(stats, indent=2))
            return 0
        print(pool_summary(data))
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
        print(f"Wrote {path}: {pool_summary(data)}, {size:.1f} MB, in {seconds:.1f} s")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    import numpy as np

    from ..envs.arm import Arm, load_pool, pool_scene
    from ..envs.arm.render import plot_paths, render_trajectory

    arm = command_arm(args)
    data = load_pool(args.pool, arm.chain.dof)
    if not 0 <= args.index < len(data.q):
        raise AsqError(f"--index must be between 0 and {len(data.q) - 1}, got {args.index}")
    if not args.scene and data.meta.get("scene") != arm.scene.raw:  # drawn in the scene the pool was built in
        arm = Arm.from_scene(pool_scene(data))
        if is_scene_file(args.env):
            note(f"the pool in {args.pool} was built in another scene than {args.env} "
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


def add_pool(sub) -> None:
    pool = sub.add_parser("pool", help="build or describe an arm's trajectory pool",
                          description="Build an arm environment's pool (pool.npz: joint positions, features, split, "
                                      "pair, target) or print its feature statistics.")
    add_env_argument(pool, "jaco", ARM_ENV_HELP)
    pool.add_argument("--out", help="folder to write pool.npz into")
    pool.add_argument("--pairs", type=int_at_least(1),
                      help="start-goal pairs (default: the scene's pool.pairs, 5000 unless it says otherwise)")
    pool.add_argument("--per-pair", type=int_at_least(1), default=10,
                      help="perturbed trajectories per pair (default: 10)")
    pool.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    pool.add_argument("--scene", help="the environment's robot in this scene file instead of its own (or give the "
                                      "scene file as --env)")
    pool.add_argument("--stats", metavar="DIR", help="describe the pool in DIR instead of building one")
    pool.add_argument("--quiet", action="store_true", help="no progress bar")
    pool.add_argument("--json", action="store_true", help="print one JSON document")
    pool.set_defaults(func=cmd_pool)


def add_render(sub) -> None:
    render = sub.add_parser("render", help="pictures of an arm's scene and trajectories",
                            description="Draw the scene with the arm along one trajectory (PyBullet, headless) "
                                        "and/or a top-down plot of tool paths.")
    add_env_argument(render, "jaco", ARM_ENV_HELP)
    render.add_argument("--pool", required=True, help="folder with pool.npz")
    render.add_argument("--index", type=int, default=0, help="trajectory to draw (default: 0)")
    render.add_argument("--out", help="PNG of the 3-D scene")
    render.add_argument("--top-down", metavar="PNG", help="PNG of the pair's end-effector paths from above")
    render.add_argument("--scene", help="scene file (default: the one the pool was built in)")
    render.set_defaults(func=cmd_render)


COMMANDS = {"pool": add_pool, "render": add_render}
