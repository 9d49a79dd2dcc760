"""asqrl: detect underspecified reward features, ask about them, learn the reward (ASQ).

The public API follows the method: pool → demonstrator → detector → query →
learner → evaluation. Its names are imported on first use (PEP 562), so that
``import asqrl`` (and so ``asq --help``) does not pay for scipy.stats.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .lazy import lazy_names

__version__ = "0.1.0"

#: Each public name and the module that defines it.
_SOURCES = {
    "AsqError": "errors",
    "Demonstrator": "demonstrators", "SimulatedHuman": "demonstrators", "sample_distinct": "demonstrators",
    "Detection": "detection", "FactorisedPrior": "detection", "SubsetPrior": "detection", "detect": "detection",
    "uniform_prior": "detection",
    "normalized_reward": "evaluation",
    "Feature": "features",
    "WeightedMaxEntIRL": "irl", "loss_and_grad": "irl",
    "METHODS": "methods", "make_plan": "methods",
    "TrajectoryPool": "pool",
    "Query": "query", "make_query": "query",
    "ReferenceDistributions": "reference", "build_or_load": "reference",
    "Rationality": "weighting",
}

__all__ = [
    "AsqError", "Demonstrator", "Detection", "FactorisedPrior", "Feature", "METHODS", "Query",
    "Rationality", "ReferenceDistributions", "SimulatedHuman", "SubsetPrior", "TrajectoryPool",
    "WeightedMaxEntIRL", "build_or_load", "detect", "loss_and_grad", "make_plan", "make_query",
    "normalized_reward", "sample_distinct", "uniform_prior",
]

if TYPE_CHECKING:  # what type checkers and editors see; at run time the names come from __getattr__
    from .demonstrators import Demonstrator, SimulatedHuman, sample_distinct
    from .detection import Detection, FactorisedPrior, SubsetPrior, detect, uniform_prior
    from .errors import AsqError
    from .evaluation import normalized_reward
    from .features import Feature
    from .irl import WeightedMaxEntIRL, loss_and_grad
    from .methods import METHODS, make_plan
    from .pool import TrajectoryPool
    from .query import Query, make_query
    from .reference import ReferenceDistributions, build_or_load
    from .weighting import Rationality


__getattr__, __dir__ = lazy_names(__name__, _SOURCES, globals(), __all__)
