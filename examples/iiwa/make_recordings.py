"""Write the worked example's recordings: what a lab's kinesthetic demonstrations on the iiwa would look like.

Run from the repository root (`.venv/bin/python examples/iiwa/make_recordings.py`);
the CSVs are shipped, so the example itself needs only the command line.

A simulated person (asqrl's Boltzmann demonstrator, the paper's Eq. 2, β = 80)
carries the cup in the scene of ``scene.toml``. They keep the cup low, upright and
away from the person, but neglect the laptop in their first ten demonstrations
(β = 0 on it); asked about the laptop, they give five more that attend to it alone.
Their paths come from a pool of this scene drawn with another seed (1) than the
example's own (0), so no recording is a trajectory of the pool the commands build.

Each path of 21 waypoints becomes a recording as an arm's joint-state log would
be: a cubic spline through the waypoints with zero velocity at both ends, timed so
that no joint exceeds a quarter of its velocity limit, sampled at 100 Hz, half a
second at rest before and after, and encoder noise of 0.2 mrad (σ) on every joint.
The joint that comes nearest a limit in any recording is made to touch it and read
4 mrad beyond it for a moment, as an arm resting on its limit does: within
`asq demos import`'s default --limit-tolerance, so it is clipped with a warning.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from asqrl.demonstrators import SimulatedHuman
from asqrl.envs.arm import generate_pool
from asqrl.envs.base import get_environment
from asqrl.rollout import time_scale

HERE = Path(__file__).parent
RATE = 100.0  # Hz
REST = 0.5  # s at rest before and after the motion
NOISE = 2e-4  # rad, encoder noise (σ)
OVERSHOOT = 0.004  # rad beyond the limit, at one moment of one recording
BETA = 80.0
NEGLECTED = ("laptop",)


def recording(q: np.ndarray, velocity: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) and joint readings (n, dof) of one demonstration through waypoints ``q`` (T, dof)."""
    knots = time_scale(q, velocity, fraction=0.25)
    spline = CubicSpline(knots, q, bc_type="clamped")
    t = np.arange(int(np.ceil((knots[-1] + 2 * REST) * RATE)) + 1) / RATE
    readings = spline(np.clip(t - REST, 0.0, knots[-1]))  # at rest before and after: the path's ends
    return t, readings + rng.normal(0.0, NOISE, readings.shape)


def touch_limit(recordings: list[tuple[np.ndarray, np.ndarray]], lower: np.ndarray, upper: np.ndarray) -> str:
    """Make the reading nearest a limit overshoot it by OVERSHOOT, with a smooth 0.4 s bump; says where."""
    margins = [np.minimum(q - lower, upper - q) for _, q in recordings]
    r = int(np.argmin([m.min() for m in margins]))
    t, q = recordings[r]
    row, joint = np.unravel_index(int(np.argmin(margins[r])), q.shape)
    towards = 1.0 if upper[joint] - q[row, joint] < q[row, joint] - lower[joint] else -1.0
    reach = margins[r][row, joint] + OVERSHOOT
    q[:, joint] += towards * reach * np.exp(-0.5 * ((t - t[row]) / 0.1) ** 2)
    return f"recording {r}, joint {joint + 1}, {t[row]:.2f} s ({reach * 1e3:.0f} mrad moved)"


def write(path: Path, names: tuple[str, ...], t: np.ndarray, q: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as handle:
        out = csv.writer(handle, lineterminator="\n")
        out.writerow(["time", *names])
        out.writerows([[f"{time:.3f}", *(f"{v:.6f}" for v in row)] for time, row in zip(t, q)])


def main(out: Path = HERE / "recordings") -> None:
    env = get_environment(str(HERE / "scene.toml"))
    arm = env.arm
    pool = arm.to_trajectory_pool(generate_pool(arm, pairs=600, per_pair=10, seed=1))
    person = SimulatedHuman(pool, env.theta_star, neglected=NEGLECTED, beta=BETA)
    rng = np.random.default_rng(20)
    initial = person.demonstrate(10, rng=rng)
    targeted = person.demonstrate(5, focus=NEGLECTED, rng=rng, exclude_rows=initial)
    paths = [pool.info["q"][row] for row in [*initial, *targeted]]
    recordings = [recording(q, arm.chain.velocity, rng) for q in paths]
    where = touch_limit(recordings, arm.chain.lower, arm.chain.upper)
    for i, (t, q) in enumerate(recordings):
        folder, n = ("initial", i) if i < len(initial) else ("targeted", i - len(initial))
        write(out / folder / f"demo{n:02d}.csv", arm.chain.joint_names, t, q)
    print(f"wrote {len(initial)} initial and {len(targeted)} targeted recordings to {out}; over a limit: {where}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "recordings")
