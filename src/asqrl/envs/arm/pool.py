"""A tabletop arm's trajectory pool: start–goal pairs, smoothly perturbed straight joint paths.

For every pair, the tool's start and goal positions come from the scene's
endpoints (random in a box above the table, or the mug's start and one of the
named targets, each moved by up to ``jitter``) and are turned into joint
configurations by the chain's damped least squares IK with the tool's upright
axis pointing up (or, with a tolerance, along a direction drawn uniformly in the
cone of that half-angle about up; or free), kept when within 1 cm. The shortest path is the straight line
in joint space (continuous joints take the short way round), 21 waypoints. Each
of the pair's trajectories adds smooth bumps to the interior waypoints, in the
minimum-jerk style of this line of work: with A the (n+2)×n second-difference
matrix of the n = 19 interior waypoints and R = AᵀA, a bump centred at waypoint j
is H_j = R⁻¹e_j (scaled to peak 1), added as α·H_j·uᵀ for a random amplitude α and
a random unit joint direction u. Bumps vanish at both ends, so start and goal stay
fixed. A trajectory whose tool dips below the table top (``table.top``) or leaves the table's
footprint, or that leaves a joint's range, is rejected and replaced.

Only what cannot be recomputed is stored (``pool.npz``): ``q`` (N, 21, dof) joint
positions, ``features`` (N, k) trajectory sums before normalisation,
``feature_names``, ``split`` ("train"/"val"/"test"), ``pair`` (N,), ``target`` (N,)
(the named target of each trajectory, "" for sampled goals) and ``meta`` (the
scene file's mapping and the settings).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import AsqError
from ...files import atomic_path
from ...pool import SPLITS, random_split
from ...robots import Chain
from .scene import AXES, ArmScene

N_WAYPOINTS = 21
IK_TOLERANCE = 0.01
IK_ITERATIONS = 80
BUMPS = 2
AMPLITUDE = 1.2  # rad, largest α of one bump
POOL_FILE = "pool.npz"
ATTEMPTS = 4  # random IK starts tried at once for each named start or target
UP = np.array([0.0, 0.0, 1.0])


@dataclass
class ArmPoolData:
    """What ``pool.npz`` holds; ``meta`` records the scene and the generation settings."""

    q: np.ndarray
    features: np.ndarray
    feature_names: tuple[str, ...]
    split: np.ndarray
    pair: np.ndarray
    target: np.ndarray
    meta: dict = field(default_factory=dict)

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


def upright_directions(tolerance_deg: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) unit directions uniform on the cap within ``tolerance_deg`` of world up (up itself for 0)."""
    cos_t = 1.0 - rng.random(n) * (1.0 - np.cos(np.radians(tolerance_deg)))  # uniform in area on the cap
    phi = rng.uniform(0.0, 2 * np.pi, n)
    sin_t = np.sqrt(np.clip(1.0 - cos_t**2, 0.0, None))
    return np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])


def reach(chain: Chain, scene: ArmScene, positions: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """IK for (M, 3) tool positions from random starts, the tool's upright axis as the scene asks (exactly up,
    within a cone about up, or free); returns q and which succeeded."""
    q0 = chain.random_configurations(len(positions), rng)
    axis = AXES.index(scene.upright)
    if scene.upright_tolerance >= 180:
        q, err = chain.inverse_kinematics(positions, q0, link=scene.tool, iterations=IK_ITERATIONS)
        return q, (err < IK_TOLERANCE) & chain.within_limits(q)
    direction = UP if scene.upright_tolerance == 0 else upright_directions(scene.upright_tolerance, len(positions), rng)
    q, err = chain.inverse_kinematics(positions, q0, link=scene.tool, axis=axis, direction=direction,
                                      iterations=IK_ITERATIONS)
    ok = (err < IK_TOLERANCE) & chain.within_limits(q)
    if scene.upright_tolerance > 0:  # the axis is a soft goal of the IK: hold it to the cone
        up = chain.forward_kinematics(q)[1][:, chain.link_index(scene.tool), :, axis]
        ok &= up[:, 2] >= np.cos(np.radians(scene.upright_tolerance)) - 1e-3
    return q, ok


def sample_endpoints(chain: Chain, scene: ArmScene, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` configurations whose tool reaches a random point of the scene's box, upright."""
    box = scene.endpoints.box
    found: list[np.ndarray] = []
    total = 0
    for _ in range(20):
        batch = int((n - total) * 1.15) + 16
        positions = rng.uniform(box[:, 0], box[:, 1], size=(batch, 3))
        q, ok = reach(chain, scene, positions, rng)
        found.append(q[ok])
        total += int(ok.sum())
        if total >= n:
            return np.concatenate(found)[:n]
    raise AsqError("inverse kinematics failed to reach enough workspace points; is the endpoint box reachable?")


def _jittered(centre: np.ndarray, radius: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniformly in the balls of ``radius`` around ``centre`` ((3,) or (n, 3))."""
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return centre + direction * (radius * rng.random((n, 1)) ** (1 / 3))


def target_endpoints(chain: Chain, scene: ArmScene, m: int, first: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start and goal configurations of pairs ``first … first + m − 1`` (pair i goes to target i mod 8).

    Starts and goals are solved separately, each position from :data:`ATTEMPTS`
    random starting configurations at once (the first that succeeds is kept); a
    position none of them reaches is tried again (new jitter, new starts), up to 50 rounds.
    """
    names = list(scene.endpoints.targets)
    labels = np.array([names[(first + i) % len(names)] for i in range(m)])
    centres = {"start": np.tile(scene.endpoints.start, (m, 1)),
               "goal": np.array([scene.endpoints.targets[t] for t in labels])}
    solved = {}
    for side, centre in centres.items():
        q = np.empty((m, chain.dof))
        pending = np.arange(m)
        for _ in range(50):
            tries = np.repeat(pending, ATTEMPTS)
            found, ok = reach(chain, scene, _jittered(centre[tries], scene.endpoints.jitter, len(tries), rng), rng)
            ok = ok.reshape(-1, ATTEMPTS)
            first = np.argmax(ok, axis=1)
            hit = ok.any(axis=1)
            q[pending[hit]] = found.reshape(-1, ATTEMPTS, chain.dof)[hit, first[hit]]
            pending = pending[~hit]
            if not len(pending):
                break
        else:
            where = "the start" if side == "start" else f"target {labels[pending[0]]}"
            raise AsqError(f"inverse kinematics could not reach {where} with the tool upright; move it closer to "
                           "the robot")
        solved[side] = q
    return solved["start"], solved["goal"], labels


def straight_paths(chain: Chain, q_start: np.ndarray, q_goal: np.ndarray, n_waypoints: int = N_WAYPOINTS) -> np.ndarray:
    """(P, T, dof) straight lines in joint space; continuous joints turn the short way."""
    delta = q_goal - q_start
    delta = np.where(~chain.continuous, delta, np.mod(delta + np.pi, 2 * np.pi) - np.pi)
    t = np.linspace(0.0, 1.0, n_waypoints)[None, :, None]
    return q_start[:, None, :] + t * delta[:, None, :]


def perturb(paths: np.ndarray, per_path: int, rng: np.random.Generator, basis: np.ndarray,
            amplitude: float = AMPLITUDE) -> np.ndarray:
    """(P, C, T, dof): ``per_path`` smooth random deformations of each path, endpoints fixed."""
    p, t, d = paths.shape
    n = t - 2
    centres = rng.integers(0, n, size=(p, per_path, BUMPS))
    alpha = rng.uniform(-amplitude, amplitude, size=(p, per_path, BUMPS))
    u = rng.normal(size=(p, per_path, BUMPS, d))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    shapes = basis.T[centres]  # (p, c, b, n)
    bumps = np.einsum("pcb,pcbn,pcbd->pcnd", alpha, shapes, u)
    out = np.repeat(paths[:, None], per_path, axis=1)
    out[:, :, 1:-1] += bumps
    return out


def generate_pool(
    arm,
    pairs: int = 5000,
    per_pair: int = 10,
    seed: int = 0,
    progress: bool = False,
    chunk: int = 250,
    label: str = "",
) -> ArmPoolData:
    """Generate the pool of ``arm`` (an :class:`asqrl.envs.arm.Arm`), deterministic for a seed."""
    from tqdm.auto import tqdm  # here, not at the top: `asq --help` imports this module and tqdm.auto is slow

    if pairs < 1 or per_pair < 1:
        raise AsqError("need at least one start-goal pair and one trajectory per pair")
    chain, scene = arm.chain, arm.scene
    rng = np.random.default_rng(seed)
    basis = deformation_basis()
    k = len(arm.features)
    q_out = np.empty((pairs * per_pair, N_WAYPOINTS, chain.dof))
    f_out = np.empty((pairs * per_pair, k))
    t_out = np.empty(pairs * per_pair, dtype=object)
    done = 0
    with tqdm(total=pairs, desc=f"{label or 'arm'} pool (start-goal pairs)", disable=not progress, unit="pair") as bar:
        while done < pairs:
            m = min(chunk, pairs - done)
            if scene.endpoints.box is not None:
                ends = sample_endpoints(chain, scene, 2 * m, rng)
                q_start, q_goal, names = ends[:m], ends[m:], np.full(m, "", dtype=object)
            else:
                q_start, q_goal, names = target_endpoints(chain, scene, m, done, rng)
            drawn = scene.candidates * per_pair
            candidates = perturb(straight_paths(chain, q_start, q_goal), drawn, rng, basis, scene.amplitude)
            flat = candidates.reshape(-1, N_WAYPOINTS, chain.dof)
            feats, tool = arm.trajectory_features(flat)
            valid = (tool[..., 2].min(axis=1) >= scene.table_top) & scene.over_table(tool[..., :2]) \
                & chain.within_limits(flat).all(axis=1)
            valid = valid.reshape(m, drawn)
            # the first per_pair valid candidates of each pair, for pairs that have enough
            rank = np.cumsum(valid, axis=1)
            keep = valid & (rank <= per_pair)
            full = rank[:, -1] >= per_pair
            take = min(int(full.sum()), pairs - done)
            rows = np.flatnonzero(full)[:take]
            sel = keep[rows].reshape(-1)
            chosen = candidates[rows].reshape(-1, N_WAYPOINTS, chain.dof)[sel]
            start = done * per_pair
            q_out[start : start + take * per_pair] = chosen
            f_out[start : start + take * per_pair] = feats.reshape(m, drawn, -1)[rows].reshape(-1, k)[sel]
            t_out[start : start + take * per_pair] = np.repeat(names[rows], per_pair)
            done += take
            bar.update(take)
    split = np.array(SPLITS)[random_split(len(q_out), seed)]
    pair = np.repeat(np.arange(pairs, dtype=np.int32), per_pair)
    source = str(Path(scene.source).resolve()) if scene.source else ""  # its URDF is found from anywhere
    meta = {"scene": scene.raw, "scene_source": source, "urdf": scene.urdf.name, "seed": seed, "pairs": pairs,
            "per_pair": per_pair}
    return ArmPoolData(q_out, f_out, tuple(f.name for f in arm.features), split, pair, t_out.astype(str), meta)


def save_pool(data: ArmPoolData, path: str | os.PathLike[str]) -> Path:
    """Write the pool atomically to ``path`` (a folder gets ``pool.npz`` inside); returns the file."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path / POOL_FILE
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, q=data.q, features=data.features, feature_names=np.array(data.feature_names),
                            split=data.split, pair=data.pair, target=data.target,
                            meta=np.array(json.dumps(data.meta, default=_plain)))
    return path


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


def load_pool(folder: str | os.PathLike[str], dof: int | None = None) -> ArmPoolData:
    """Read and check ``folder/pool.npz`` (or a path to the file itself)."""
    path = Path(folder)
    if path.is_dir():
        path = path / POOL_FILE
    if not path.is_file():
        raise AsqError(f"no pool at {str(path)!r}; build one with `asq pool --env ENV --out DIR`")
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"])) if "meta" in f.files else {}
            target = f["target"] if "target" in f.files else np.full(len(f["q"]), "")
            data = ArmPoolData(f["q"], f["features"], tuple(str(n) for n in f["feature_names"]),
                               f["split"], f["pair"], target, meta)
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise AsqError(f"cannot read pool {str(path)!r}: {exc}") from None
    n = len(data.q)
    if data.q.ndim != 3 or (dof is not None and data.q.shape[2] != dof) \
            or data.features.shape != (n, len(data.feature_names)) or data.split.shape != (n,) \
            or data.pair.shape != (n,) or data.target.shape != (n,):
        raise AsqError(f"pool {str(path)!r} has inconsistent array shapes")
    if not np.all(np.isfinite(data.q)) or not np.all(np.isfinite(data.features)):
        raise AsqError(f"pool {str(path)!r} has NaN or infinite values")
    if not np.isin(data.split, SPLITS).all():
        raise AsqError(f"pool {str(path)!r} has split labels other than {', '.join(SPLITS)}")
    return data


def pool_stats(data: ArmPoolData) -> dict:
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
