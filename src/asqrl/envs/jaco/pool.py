"""The JacoRobot trajectory pool: random start–goal pairs, smoothly perturbed straight paths.

For every pair, start and goal end-effector positions are drawn above the table
in the reachable workspace and turned into joint configurations by damped least
squares IK (cup upright), kept when within 1 cm. The shortest path is the straight
line in joint space (continuous joints take the short way round), 21 waypoints.
Each of the pair's trajectories adds smooth bumps to the interior waypoints, in
the minimum-jerk style of this line of work: with A the (n+2)×n second-difference
matrix of the n = 19 interior waypoints and R = AᵀA, a bump centred at waypoint j
is H_j = R⁻¹e_j (scaled to peak 1), added as α·H_j·uᵀ for a random amplitude α and
a random unit joint direction u. Bumps vanish at both ends, so start and goal stay
fixed. A trajectory whose end effector dips below the table top or leaves the
table's footprint, or that leaves a joint's range, is rejected and replaced.

Only what cannot be recomputed is stored: joint angles and features
(``pool.npz``: ``q`` (N, 21, 7), ``features`` (N, 8) trajectory sums before
normalisation, ``feature_names``, ``split`` ("train"/"val"/"test"), ``pair`` (N,)).
States (109 numbers a waypoint) are recomputed with :func:`asqrl.envs.jaco.states`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ...errors import AsqError
from ...files import atomic_path
from ...pool import SPLITS, random_split
from .features import FEATURES, trajectory_features
from .kinematics import LIMITED, LOWER, UPPER, check_joints, inverse_kinematics, within_limits
from .scene import Scene, load_scene, parse_scene, scene_to_dict

N_WAYPOINTS = 21
WORKSPACE = np.array([[-0.55, 0.55], [0.2, 0.8], [0.05, 0.4]])  # x, y, z above the table top
IK_TOLERANCE = 0.01
IK_ITERATIONS = 80
BUMPS = 2
AMPLITUDE = 1.2  # rad, largest α of one bump
POOL_FILE = "pool.npz"


@dataclass
class JacoPoolData:
    """What ``pool.npz`` holds; ``meta`` records the scene and the generation settings."""

    q: np.ndarray
    features: np.ndarray
    feature_names: tuple[str, ...]
    split: np.ndarray
    pair: np.ndarray
    meta: dict = field(default_factory=dict)

    def scene(self) -> Scene:
        """The scene the features were computed in (the shipped one if unrecorded)."""
        return parse_scene(self.meta["scene"], "the pool's scene") if "scene" in self.meta else load_scene()

    def split_codes(self) -> np.ndarray:
        """Split labels as 0 (train), 1 (val), 2 (test)."""
        return np.select([self.split == s for s in SPLITS], [0, 1, 2]).astype(np.int8)



def deformation_basis(n_interior: int = N_WAYPOINTS - 2) -> np.ndarray:
    """(n, n): column j is the smooth bump R⁻¹e_j centred at interior waypoint j, peak 1."""
    a = np.zeros((n_interior + 2, n_interior))
    for i in range(n_interior):
        a[i : i + 3, i] = (1.0, -2.0, 1.0)
    h = np.linalg.inv(a.T @ a)
    return h / h.max(axis=0, keepdims=True)


def _random_configurations(n: int, rng: np.random.Generator) -> np.ndarray:
    low = np.where(LIMITED, LOWER, -np.pi)
    high = np.where(LIMITED, UPPER, np.pi)
    return rng.uniform(low, high, size=(n, 7))


def sample_endpoints(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` joint configurations whose end effector reaches a random workspace point (cup upright)."""
    found: list[np.ndarray] = []
    total = 0
    for _ in range(20):
        batch = int((n - total) * 1.15) + 16
        targets = rng.uniform(WORKSPACE[:, 0], WORKSPACE[:, 1], size=(batch, 3))
        q, err = inverse_kinematics(targets, _random_configurations(batch, rng), up=np.array([0.0, 0.0, 1.0]),
                                    iterations=IK_ITERATIONS)
        ok = (err < IK_TOLERANCE) & within_limits(q)
        found.append(q[ok])
        total += int(ok.sum())
        if total >= n:
            return np.concatenate(found)[:n]
    raise AsqError("inverse kinematics failed to reach enough workspace points")


def straight_paths(q_start: np.ndarray, q_goal: np.ndarray, n_waypoints: int = N_WAYPOINTS) -> np.ndarray:
    """(P, T, 7) straight lines in joint space; continuous joints turn the short way."""
    delta = q_goal - q_start
    delta = np.where(LIMITED, delta, np.mod(delta + np.pi, 2 * np.pi) - np.pi)
    t = np.linspace(0.0, 1.0, n_waypoints)[None, :, None]
    return q_start[:, None, :] + t * delta[:, None, :]


def perturb(paths: np.ndarray, per_path: int, rng: np.random.Generator, basis: np.ndarray) -> np.ndarray:
    """(P, C, T, 7): ``per_path`` smooth random deformations of each path, endpoints fixed."""
    p, t, d = paths.shape
    n = t - 2
    centres = rng.integers(0, n, size=(p, per_path, BUMPS))
    alpha = rng.uniform(-AMPLITUDE, AMPLITUDE, size=(p, per_path, BUMPS))
    u = rng.normal(size=(p, per_path, BUMPS, d))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    shapes = basis.T[centres]  # (p, c, b, n)
    bumps = np.einsum("pcb,pcbn,pcbd->pcnd", alpha, shapes, u)
    out = np.repeat(paths[:, None], per_path, axis=1)
    out[:, :, 1:-1] += bumps
    return out


def over_table(xy: np.ndarray, scene: Scene) -> np.ndarray:
    """True for (N, T, 2) end-effector paths that stay above the table's footprint."""
    low = scene.table_center - scene.table_size / 2
    high = scene.table_center + scene.table_size / 2
    return np.all((xy >= low) & (xy <= high), axis=(1, 2))


def generate_pool(
    pairs: int = 5000,
    per_pair: int = 10,
    seed: int = 0,
    scene: Scene | None = None,
    progress: bool = False,
    chunk: int = 250,
) -> JacoPoolData:
    """Generate the JacoRobot pool (deterministic for a seed); see the module docstring."""
    if pairs < 1 or per_pair < 1:
        raise AsqError("need at least one start-goal pair and one trajectory per pair")
    scene = scene or load_scene()
    rng = np.random.default_rng(seed)
    basis = deformation_basis()
    q_out = np.empty((pairs * per_pair, N_WAYPOINTS, 7))
    f_out = np.empty((pairs * per_pair, len(FEATURES)))
    done = 0
    with tqdm(total=pairs, desc="jaco pool (start-goal pairs)", disable=not progress, unit="pair") as bar:
        while done < pairs:
            m = min(chunk, pairs - done)
            ends = sample_endpoints(2 * m, rng)
            candidates = perturb(straight_paths(ends[:m], ends[m:]), 2 * per_pair, rng, basis)
            flat = candidates.reshape(-1, N_WAYPOINTS, 7)
            feats, ee = trajectory_features(flat, scene)
            valid = (ee[..., 2].min(axis=1) >= 0.0) & over_table(ee[..., :2], scene) & within_limits(flat).all(axis=1)
            valid = valid.reshape(m, 2 * per_pair)
            # the first per_pair valid candidates of each pair, for pairs that have enough
            rank = np.cumsum(valid, axis=1)
            keep = valid & (rank <= per_pair)
            full = rank[:, -1] >= per_pair
            take = min(int(full.sum()), pairs - done)
            rows = np.flatnonzero(full)[:take]
            sel = keep[rows].reshape(-1)
            chosen = candidates[rows].reshape(-1, N_WAYPOINTS, 7)[sel]
            start = done * per_pair
            q_out[start : start + take * per_pair] = chosen
            f_out[start : start + take * per_pair] = feats.reshape(m, 2 * per_pair, -1)[rows].reshape(-1, len(FEATURES))[sel]
            done += take
            bar.update(take)
    split = np.array(SPLITS)[random_split(len(q_out), seed)]
    pair = np.repeat(np.arange(pairs, dtype=np.int32), per_pair)
    meta = {"scene": scene_to_dict(scene), "seed": seed, "pairs": pairs, "per_pair": per_pair}
    return JacoPoolData(q_out, f_out, tuple(f.name for f in FEATURES), split, pair, meta)


def save_pool(data: JacoPoolData, path: str | os.PathLike[str]) -> Path:
    """Write the pool atomically to ``path`` (a folder gets ``pool.npz`` inside); returns the file."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path / POOL_FILE
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, q=data.q, features=data.features, feature_names=np.array(data.feature_names),
                            split=data.split, pair=data.pair, meta=np.array(json.dumps(data.meta)))
    return path


def load_pool(folder: str | os.PathLike[str]) -> JacoPoolData:
    """Read and check ``folder/pool.npz`` (or a path to the file itself)."""
    path = Path(folder)
    if path.is_dir():
        path = path / POOL_FILE
    if not path.is_file():
        raise AsqError(f"no pool at {str(path)!r}; build one with `asq pool jaco --out DIR`")
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"])) if "meta" in f.files else {}
            data = JacoPoolData(f["q"], f["features"], tuple(str(n) for n in f["feature_names"]),
                                f["split"], f["pair"], meta)
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise AsqError(f"cannot read pool {str(path)!r}: {exc}") from None
    n = len(data.q)
    if data.q.ndim != 3 or data.q.shape[2] != 7 or data.features.shape != (n, len(data.feature_names)) \
            or data.split.shape != (n,) or data.pair.shape != (n,):
        raise AsqError(f"pool {str(path)!r} has inconsistent array shapes")
    check_joints(data.q)
    if not np.all(np.isfinite(data.features)):
        raise AsqError(f"pool {str(path)!r} has NaN or infinite features")
    if not np.isin(data.split, SPLITS).all():
        raise AsqError(f"pool {str(path)!r} has split labels other than {', '.join(SPLITS)}")
    return data


def pool_stats(data: JacoPoolData) -> dict:
    """Each feature's range and spread, and the feature correlation matrix."""
    f = data.features
    return {
        "trajectories": int(len(f)),
        "pairs": int(len(np.unique(data.pair))),
        "features": {
            name: {"min": float(f[:, i].min()), "max": float(f[:, i].max()), "mean": float(f[:, i].mean()),
                   "std": float(f[:, i].std())}
            for i, name in enumerate(data.feature_names)
        },
        "correlation": np.corrcoef(f.T).round(6).tolist(),
    }
