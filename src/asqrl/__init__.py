"""asqrl: detect underspecified reward features, ask about them, learn the reward (ASQ).

The public API follows the method: pool → demonstrator → detector → query →
learner → evaluation.
"""

from __future__ import annotations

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

__version__ = "0.1.0"

__all__ = [
    "AsqError", "Demonstrator", "Detection", "FactorisedPrior", "Feature", "METHODS", "Query",
    "Rationality", "ReferenceDistributions", "SimulatedHuman", "SubsetPrior", "TrajectoryPool",
    "WeightedMaxEntIRL", "build_or_load", "detect", "loss_and_grad", "make_plan", "make_query",
    "normalized_reward", "sample_distinct", "uniform_prior",
]
