from dataclasses import replace

import numpy as np
import pytest

from asqrl.detection import FactorisedPrior
from asqrl.episode import EpisodeConfig
from asqrl.experiments.results import RowLabels
from asqrl.experiments.runner import environment_episodes
from asqrl.experiments.tuning import load_tuning, rationality_grid, tuned_rationality, tuning_key
from asqrl.joint import JointReferences
from asqrl.reference import ReferenceDistributions
from asqrl.weighting import Rationality

LABELS = RowLabels("grid", "tuning")
CONDITIONS = [("goal",), ("obstacle",)]


@pytest.fixture(scope="module")
def template(grid_env, grid_pool, grid_refs):
    return environment_episodes(grid_env, grid_pool, grid_refs, Rationality(), EpisodeConfig(n_init=10, n_extra=1))


def key(template, conditions=CONDITIONS, seeds=(1000,), grid=None, labels=LABELS):
    return tuning_key(template, conditions, seeds, grid or rationality_grid(), labels)


def test_the_tuning_key_changes_with_every_input(template, grid_pool):
    other_refs = ReferenceDistributions.build(grid_pool, 50.0, 10, seed=1)
    changed = {
        "references": key(replace(template, references=other_refs)),
        "prior": key(replace(template, prior=FactorisedPrior(np.array([0.5, 0.5 + 1e-10])))),
        "relevance source": key(template, labels=RowLabels("grid", "tuning", "llm")),
        "simulated person": key(replace(template, beta=49.0)),
        "learner": key(replace(template, irl=replace(template.irl, n_iter=201))),
        "episode settings": key(replace(template, config=replace(template.config, n_init=9))),
        "seeds": key(template, seeds=(1000, 1001)),
        "conditions": key(template, conditions=CONDITIONS[:1]),
        "grid": key(template, grid=rationality_grid(highs=(1.0,))),
        "detector": key(replace(template, joint=JointReferences.build(grid_pool, 50.0, 10, n_draws=20))),
    }
    assert len(set(changed.values())) == len(changed) and key(template) not in changed.values()
    # the levels being tuned are not an input of the tuning
    assert key(replace(template, levels=Rationality(5.0, 1.0))) == key(template)


def test_a_recorded_tuning_is_reused_only_for_the_same_inputs(template, tmp_path, monkeypatch):
    import asqrl.experiments.tuning as tuning

    path = tmp_path / "tuning.json"
    calls = []
    real = tuning.tune_rationality
    monkeypatch.setattr(tuning, "tune_rationality", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(tuning, "TUNING_SEEDS", (1000,))
    monkeypatch.setattr(tuning, "rationality_grid", lambda: [Rationality(1.0, 0.0), Rationality(5.0, 0.0)])
    first = tuned_rationality(template, CONDITIONS, path, LABELS)
    assert tuned_rationality(template, CONDITIONS, path, LABELS) == first and len(calls) == 1
    other = replace(template, prior=FactorisedPrior(np.array([0.5, 0.25])))
    tuned_rationality(other, CONDITIONS, path, LABELS)
    assert len(calls) == 2
    assert load_tuning(path, key(template, grid=tuning.rationality_grid())) is None  # replaced by the new one
