"""The joint detector: its shrunk Gaussians against a plain reference, agreement with the paper's detector where
features are independent, the gain where they are not, and the inputs it refuses."""

import itertools

import numpy as np
import pytest
from scipy.stats import norm

from asqrl.demonstrators import SimulatedHuman
from asqrl.detection import detect
from asqrl.errors import AsqError
from asqrl.features import Feature
from asqrl.joint import JointReferences, cached_joint_references, shrunk_gaussians
from asqrl.pool import TrajectoryPool
from asqrl.reference import ReferenceDistributions


def uniform_pool(rho=0.0, k=4, n=3000, seed=0):
    cov = np.eye(k)
    cov[0, 1] = cov[1, 0] = rho
    z = np.random.default_rng(seed).multivariate_normal(np.zeros(k), cov, size=n)
    return TrajectoryPool(norm.cdf(z), [Feature(f"f{i + 1}") for i in range(k)])


def plain_ledoit_wolf(x):
    """Ledoit & Wolf (2004), one sample (D, k) at a time, written out as in the paper."""
    d, k = x.shape
    xc = x - x.mean(axis=0)
    s = xc.T @ xc / d
    mu = np.trace(s) / k
    d2 = np.sum((s - mu * np.eye(k)) ** 2)
    b2 = sum(np.sum((np.outer(r, r) - s) ** 2) for r in xc) / d**2
    delta = min(b2, d2) / d2
    return delta * mu * np.eye(k) + (1 - delta) * s


def test_shrunk_gaussians_equal_the_plain_estimator():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 40, 3)) @ rng.normal(size=(3, 3))
    mean, cov, delta = shrunk_gaussians(x)
    for h in range(5):
        assert np.allclose(mean[h], x[h].mean(axis=0))
        assert np.allclose(cov[h], plain_ledoit_wolf(x[h]), rtol=1e-10, atol=1e-12)
    assert np.all((delta >= 0) & (delta <= 1))
    assert np.all(np.linalg.eigvalsh(cov) > 0)  # invertible even for nearly collinear features
    collinear = np.repeat(rng.normal(size=(1, 30, 1)), 3, axis=2) + 1e-9 * rng.normal(size=(1, 30, 3))
    assert np.linalg.eigvalsh(shrunk_gaussians(collinear)[1][0]).min() > 0


def detections(pool, joint, refs, seeds=8, beta=50.0):
    out = []
    for condition in [(f,) for f in pool.names]:
        human = SimulatedHuman(pool, np.ones(pool.k), neglected=condition, beta=beta)
        for seed in range(seeds):
            rows = human.demonstrate(10, rng=np.random.default_rng(seed))
            out.append((condition, detect(pool.phi_all[rows], refs).underspecified,
                        detect(pool.phi_all[rows], refs, joint=joint)))
    return out


def test_with_independent_features_it_agrees_with_the_papers_detector():
    pool = uniform_pool(0.0)
    refs = ReferenceDistributions.build(pool, 50.0, 10, n_draws=200)
    joint = JointReferences.build(pool, 50.0, 10, n_draws=200)
    assert joint.all_hypotheses and len(joint.masks) == 16
    found = detections(pool, joint, refs)
    same = np.mean([independent == j.underspecified for _, independent, j in found])
    assert same >= 0.8, same
    for _, _, j in found:  # the same outputs as the paper's detector
        assert j.detector == "joint" and j.scored == 16
        assert abs(sum(p for _, p in j.posterior) - 1) < 1e-9 and len(j.posterior) == 16
        assert np.allclose(j.marginals, [sum(p for h, p in j.posterior if n in h) for n in pool.names])
        assert j.underspecified == j.posterior[0][0]


def test_where_features_correlate_it_does_better():
    pool = uniform_pool(0.9)
    refs = ReferenceDistributions.build(pool, 50.0, 10, n_draws=200)
    joint = JointReferences.build(pool, 50.0, 10, n_draws=200)
    found = detections(pool, joint, refs)
    independent = np.mean([set(i) == set(c) for c, i, _ in found])
    jointly = np.mean([set(j.underspecified) == set(c) for c, _, j in found])
    assert jointly >= 0.85 and jointly > independent, (jointly, independent)


def test_refusals_are_clear():
    pool = uniform_pool(0.0, k=3, n=500)
    refs = ReferenceDistributions.build(pool, 50.0, 5, n_draws=50)
    joint = JointReferences.build(pool, 50.0, 5, n_draws=50)
    with pytest.raises(AsqError, match="at least 2 demonstrations"):
        detect(pool.phi_all[:1], refs, joint=joint)
    flat = JointReferences(joint.names, joint.masks, joint.mean, joint.cov.copy(), 50.0, 5, 50, 0, "x")
    flat.cov[3] = 0.0  # every simulated draw gave the same variances
    with pytest.raises(AsqError, match="degenerate") as error:
        detect(pool.phi_all[:5], refs, joint=flat)
    named = ", ".join(n for n, m in zip(joint.names, joint.masks[3]) if m) or "nothing"
    assert f"'{named} underspecified'" in str(error.value) and "\n" not in str(error.value)
    other = JointReferences(("a", "b", "c"), joint.masks, joint.mean, joint.cov, 50.0, 5, 50, 0, "x")
    with pytest.raises(AsqError, match="joint references are of a, b, c"):
        detect(pool.phi_all[:5], refs, joint=other)
    with pytest.raises(AsqError, match="at least 2 demonstrations"):
        JointReferences.build(pool, 50.0, 1)


def test_above_ten_features_it_scores_the_sampled_hypotheses(tmp_path, monkeypatch):
    pool = uniform_pool(0.0, k=11, n=800)
    refs = ReferenceDistributions.build(pool, 50.0, 10, n_draws=30, max_subsets=64)
    joint = cached_joint_references(pool, 50.0, 10, n_draws=30, max_subsets=64)
    assert not joint.all_hypotheses and len(joint.masks) <= 64
    d = detect(pool.phi_all[:10], refs, joint=joint)
    assert d.scored == len(joint.masks) < 2**11
    again = cached_joint_references(pool, 50.0, 10, n_draws=30, max_subsets=64)  # from the cache
    assert again.key() == joint.key()
    assert cached_joint_references(pool, 50.0, 10, n_draws=31, max_subsets=64).key() != joint.key()
    path = tmp_path / "joint.json"
    joint.save(path)
    assert JointReferences.load(path).key() == joint.key()
    path.write_text("{}")
    with pytest.raises(AsqError, match="unknown format"):
        JointReferences.load(path)


def skewed_pool(k: int = 4, n: int = 4000, seed: int = 0) -> TrajectoryPool:
    """Independent features with gamma(0.7) margins: most trajectories near the low end, a long tail."""
    from scipy.stats import gamma

    return TrajectoryPool(gamma.ppf(np.random.default_rng(seed).random((n, k)), 0.7),
                          [Feature(f"f{i + 1}") for i in range(k)])


def episodes_scored(pool, refs, joint, person, episodes: int = 30, n: int = 10):
    """Per detector: MAP = truth and P(MAP) > 0.95 on a wrong set, over ``episodes`` neglected sets in turn."""
    conditions = [c for r in range(1, pool.k) for c in itertools.combinations(pool.names, r)]
    out = {"independent": [], "joint": []}
    for e in range(episodes):
        truth = conditions[e % len(conditions)]
        rows = person(truth, np.random.default_rng([e, 11]))
        for label, j in (("independent", None), ("joint", joint)):
            d = detect(pool.phi_all[rows], refs, joint=j)
            hit = set(d.underspecified) == set(truth)
            out[label].append((hit, (not hit) and d.posterior[0][1] > 0.95))
    return {label: np.array(v, dtype=float).mean(axis=0) for label, v in out.items()}


def no_worse(scores, episodes: int) -> bool:
    """The issue's rule: accuracy at least the paper's minus two binomial SEs, confident-wrong at most plus two."""
    (acc_i, cw_i), (acc_j, cw_j) = scores["independent"], scores["joint"]

    def se(p):
        return np.sqrt(max(p * (1 - p), 1 / episodes) / episodes)

    return acc_j >= acc_i - 2 * se(acc_i) and cw_j <= cw_i + 2 * se(cw_i)


@pytest.mark.slow
def test_the_joint_detector_is_no_worse_than_the_papers_on_skewed_independent_features():
    pool = skewed_pool()
    refs, joint = ReferenceDistributions.build(pool, 50.0, 10), JointReferences.build(pool, 50.0, 10)

    def boltzmann(truth, rng):
        return SimulatedHuman(pool, np.ones(4), neglected=truth, beta=50.0).demonstrate(10, rng=rng)

    scores = episodes_scored(pool, refs, joint, boltzmann)
    assert no_worse(scores, 30), scores
    assert scores["joint"][0] >= 0.8  # and far better than the paper's there (0.3 in the benchmark)


@pytest.mark.slow
def test_the_joint_detector_is_not_confidently_wrong_for_a_person_off_the_model():
    """Few feature values and a person who takes the best trajectories with some noise, not Boltzmann at β_ref:
    with references at β_ref alone the joint detector was confidently wrong in 40% of these episodes."""
    rng = np.random.default_rng(2)
    pool = TrajectoryPool(np.floor(rng.random((4000, 4)) * 5) / 4, [Feature(f"f{i + 1}") for i in range(4)])
    refs, joint = ReferenceDistributions.build(pool, 50.0, 10), JointReferences.build(pool, 50.0, 10)
    train = pool.indices("train")

    def noisy_best(truth, rng):
        score = pool.phi_all[train] @ (~np.isin(pool.names, truth)).astype(float)
        return train[np.argsort(-(score + 0.3 * score.std() * rng.standard_normal(len(score))))[:10]]

    scores = episodes_scored(pool, refs, joint, noisy_best)
    assert no_worse(scores, 30), scores
