"""What several study tests need: a demonstration that passes the study's checks (it ends at its target)."""

import numpy as np


def reaching(env, target: str, seconds: float = 2.5, rate: float = 20.0) -> tuple[list, list]:
    """t and q of one of the pool's trajectories to ``target``, sampled at ``rate`` Hz over ``seconds``: a take
    that moves the cup, for long enough, and ends within the tolerance of its target."""
    pool = env.make_pool()
    row = int(np.flatnonzero(np.asarray(pool.info["target"]) == target)[0])
    q = pool.info["q"][row]
    coarse = np.linspace(0, seconds, len(q))
    t = np.arange(0, int(seconds * rate) + 1) / rate
    samples = np.column_stack([np.interp(t, coarse, q[:, j]) for j in range(q.shape[1])])
    return t.tolist(), samples.tolist()
