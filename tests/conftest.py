# First, before numpy loads: importing the command gives numpy one BLAS thread, as `asq` runs it. The tests run
# the commands in this process (asqrl.cli.main), where numpy would otherwise start with a thread per core, and the
# engine's small products only contend for the cores (docs/how-it-works.md#learning).
import asqrl.cli  # noqa: F401  isort: skip

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from asqrl.envs.grid import environment
from asqrl.reference import ReferenceDistributions


def session_cache(tmp_path_factory) -> Path:
    """The cache folder of this test session: every test's, and every session-scoped fixture's."""
    return tmp_path_factory.getbasetemp() / "cache"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Never read or write the user's real cache from the tests."""
    monkeypatch.setenv("ASQ_CACHE_DIR", str(session_cache(tmp_path_factory)))


@dataclass(frozen=True)
class CommandRun:
    """A command run once for the session: its output folder, what it printed, and its results.csv as first written
    (compare against these bytes: a test that writes into ``out`` must not change what the others see)."""

    argv: tuple[str, ...]  # the command's arguments, --out OUT left out
    out: Path
    stdout: str
    results: bytes
    precisions: frozenset[str]  # the precision of every learner the run made (asqrl.experiments.runner.learner)


def run_once(out: Path, argv: list[str], tmp_path_factory) -> CommandRun:
    """``asq ARGV --out OUT`` in this process, from nothing, as the session's fixtures run it: in the session's cache
    (session fixtures are set up before the autouse one above), with no language model configured."""
    from asqrl.cli import main
    from asqrl.experiments import runner

    precisions, original = set(), runner.learner
    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        mp.setenv("ASQ_CACHE_DIR", str(session_cache(tmp_path_factory)))
        mp.delenv("OPENAI_BASE_URL", raising=False)
        mp.delenv("ASQ_LLM_MODEL", raising=False)
        mp.setattr(runner, "learner", lambda *a: precisions.add(a[2]) or original(*a))
        code = main([*argv, "--out", str(out)])
    assert code == 0, stderr.getvalue()
    return CommandRun(tuple(argv), out, stdout.getvalue(), (out / "results.csv").read_bytes(),
                      frozenset(precisions))


@pytest.fixture(scope="session")
def grid_experiment(tmp_path_factory) -> CommandRun:
    """``asq experiment --env grid --seeds 1 --jobs 2 --quiet``, computed from nothing (no references, tuning or
    episode records) once for the session: the tests that need a finished grid run to compare with share this one
    rather than each tuning β again."""
    return run_once(tmp_path_factory.mktemp("grid-experiment") / "grid",
                    ["experiment", "--env", "grid", "--seeds", "1", "--jobs", "2", "--quiet"], tmp_path_factory)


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


@pytest.fixture(scope="session")
def quick_reproduction(tmp_path_factory) -> CommandRun:
    """``asq reproduce --quick --jobs 2 --quiet``, computed from nothing once for the session: the local run that
    the other executors' runs (one process, Ray, a Ray cluster) must match byte for byte."""
    return run_once(tmp_path_factory.mktemp("quick-reproduction") / "jobs2",
                    ["reproduce", "--quick", "--quiet", "--jobs", "2"], tmp_path_factory)
