from dataclasses import replace

import numpy as np
import pytest

from asqrl.episode import EpisodeConfig, Episodes, demonstration_streams, method_stream, teach
from asqrl.irl import WeightedMaxEntIRL
from asqrl.weighting import Rationality


@pytest.fixture(scope="module")
def episodes(grid_env, grid_pool, grid_refs):
    return Episodes(grid_pool, grid_refs, grid_env.theta_star, grid_env.beta_ref, Rationality(1.0, 0.1),
                    WeightedMaxEntIRL(grid_env.n_iter, grid_env.lr), EpisodeConfig(n_init=10, n_extra=3))


@pytest.mark.parametrize("neglected, seed", [(("goal",), 0), (("obstacle",), 3), (("goal", "obstacle"), 1)])
def test_teach_is_the_experiments_episode(episodes, grid_env, neglected, seed):
    """`asq demo` and the experiments run one episode code: the story's numbers are ASQ's rows."""
    report = teach(episodes, neglected, seed, grid_env.task)
    full = episodes.run(neglected, seed)
    asq = {run.n_extra: i for i, run in enumerate(full.episode.runs) if run.method == "ASQ"}
    assert report.reward_before == full.reward[asq[0]] and report.reward_after == full.reward[asq[3]]
    uniform = {run.n_extra: i for i, run in enumerate(full.episode.runs) if run.method == "ASQ-Unweighted"}
    assert report.reward_uniform_before == full.reward[uniform[0]]
    assert report.reward_uniform_after == full.reward[uniform[3]]
    assert np.allclose(report.theta_after, full.theta[asq[3]], rtol=1e-12)  # batches differ only in rounding
    assert np.array_equal(report.initial, full.episode.initial)
    assert np.array_equal(report.extra, full.episode.extra["ASQ"])
    assert report.detection.underspecified == full.episode.detection.underspecified
    assert len(set(report.extra) | set(report.initial)) == 13  # no demonstration given twice
    if report.query is not None:
        assert report.explanation == report.query.text and report.query.features == report.detection.underspecified


def test_streams_depend_on_seed_condition_and_method_only():
    draw = lambda g: g.integers(1 << 30, size=4).tolist()  # noqa: E731
    assert draw(method_stream(3, ("goal",), "Random-Feat")) == draw(method_stream(3, ("goal",), "Random-Feat"))
    others = [method_stream(3, ("goal",), "Random-Demo"), method_stream(4, ("goal",), "Random-Feat"),
              method_stream(3, ("obstacle",), "Random-Feat"), *demonstration_streams(3, ("goal",))]
    assert len({tuple(draw(g)) for g in others} | {tuple(draw(method_stream(3, ("goal",), "Random-Feat")))}) == 6


def test_an_episode_key_changes_with_every_input(episodes):
    changed = [replace(episodes, levels=Rationality(1.0, 0.1 + 1e-13)),
               replace(episodes, prior=None if episodes.prior is not None else __import__("asqrl").uniform_prior(2)),
               replace(episodes, config=replace(episodes.config, top_k=19)),
               replace(episodes, config=replace(episodes.config, split="val")),
               replace(episodes, config=replace(episodes.config, eval_points=(0, 3)))]
    keys = {e.key() for e in changed}
    assert episodes.key() not in keys and len(keys) == len(changed)
    assert episodes.key() == replace(episodes).key()
