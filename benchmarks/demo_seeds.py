"""How often asking helps in `asq demo`'s episode, seed by seed, and which seed `make demo` shows.

For seeds 0..19 of one environment (the neglected feature drawn from the seed as
`asq demo` draws it) it runs the demo's episode, ASQ and the uniform learner
(ASQ-Unweighted: the same demonstrations, β_high everywhere), and prints the
normalised top-20 reward before and after asking on the validation split and on
the test split. `make demo`'s seed is picked on the validation columns only: the
first seed where ASQ after asking beats both ASQ before asking and the uniform
learner after asking by at least 0.05 (marked *). The test columns, and the counts
under them, say how typical that seed is.

The pool, and so every episode, depends on the last bits of OpenBLAS's matrix
products, which depend on the CPU's kernels: `make demo`'s seed is the first
starred under both `OPENBLAS_CORETYPE=Haswell` and `OPENBLAS_CORETYPE=SkylakeX`
(run the script once with each, each with its own `ASQ_CACHE_DIR`).

Run with `PYTHONPATH=src python benchmarks/demo_seeds.py [--env jaco] [--pairs 1000] [--seeds 20]`.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from asqrl.episode import teach
from asqrl.experiments.demo import choose_neglected, demo_episodes

MARGIN = 0.05  # validation reward ASQ after asking must gain, over before and over uniform, for make demo's seed
CHANGE = 0.02  # a difference counted in the test summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="jaco")
    parser.add_argument("--pairs", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    options = {"pairs": args.pairs} if args.pairs else {}
    env, episodes = demo_episodes(args.env, options=options)
    val = replace(episodes, config=replace(episodes.config, split="val"))
    print(f"{env.name}{f' --pairs {args.pairs}' if args.pairs else ''}: beta_high {episodes.levels.high:g}, "
          f"beta_low {episodes.levels.low:g}; normalised top-20 reward, ASQ before -> after, uniform after")
    print(f"{'seed':>4}  {'neglected':<10} {'detected':<16} {'validation':>22}   {'test':>22}")
    rows, chosen = [], None
    for seed in range(args.seeds):
        neglected = choose_neglected(env, None, seed)
        v, t = teach(val, neglected, seed, env.task), teach(episodes, neglected, seed, env.task)
        rows.append((t.reward_before, t.reward_after, t.reward_uniform_after))
        helps = (v.reward_after - v.reward_before >= MARGIN and v.reward_after - v.reward_uniform_after >= MARGIN)
        if helps and chosen is None:
            chosen = seed
        print(f"{seed:>4}  {','.join(neglected):<10} {','.join(t.detection.underspecified) or '-':<16} "
              f"{v.reward_before:.3f} -> {v.reward_after:.3f} | {v.reward_uniform_after:.3f}   "
              f"{t.reward_before:.3f} -> {t.reward_after:.3f} | {t.reward_uniform_after:.3f}"
              f"{'  *' if helps else ''}")
    before, after, uniform = np.array(rows).T
    n = len(rows)
    print(f"test, over {n} seeds: asking raises ASQ's reward by >= {CHANGE} in {int(np.sum(after - before >= CHANGE))}; "
          f"after asking ASQ is ahead of the uniform learner by >= {CHANGE} in {int(np.sum(after - uniform >= CHANGE))} "
          f"(by >= {MARGIN} in {int(np.sum(after - uniform >= MARGIN))}), behind it by >= {CHANGE} in "
          f"{int(np.sum(uniform - after >= CHANGE))}")
    print(f"test means: ASQ before {before.mean():.3f}, after {after.mean():.3f}; uniform after {uniform.mean():.3f}")
    print(f"first seed where asking helps on validation by >= {MARGIN} (* above): {chosen}")


if __name__ == "__main__":
    main()
