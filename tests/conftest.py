# First, before numpy loads: importing the command gives numpy one BLAS thread, as `asq` runs it. The tests run
# the commands in this process (asqrl.cli.main), where numpy would otherwise start with a thread per core, and the
# engine's small products only contend for the cores (docs/how-it-works.md#learning).
import asqrl.cli  # noqa: F401  isort: skip

import numpy as np
import pytest

from asqrl.envs.grid import environment
from asqrl.reference import ReferenceDistributions


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Never read or write the user's real cache from the tests."""
    monkeypatch.setenv("ASQ_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="session")
def grid_env():
    return environment()


@pytest.fixture(scope="session")
def grid_pool(grid_env):
    return grid_env.make_pool(seed=0)


@pytest.fixture(scope="session")
def grid_refs(grid_pool, grid_env):
    return ReferenceDistributions.build(grid_pool, grid_env.beta_ref, n_demos=10, seed=0)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
