"""The package's shape: the core knows no environment and no experiment, and every environment is reachable."""

import ast
from pathlib import Path

import pytest

from asqrl.envs.base import _REGISTRY, get_environment

PACKAGE = Path(__file__).parents[1] / "src" / "asqrl"
OUTSIDE_THE_CORE = ("envs", "experiments", "study", "cli.py")  # the applications on top of the core


def _imports(path: Path) -> set[str]:
    """Modules imported by ``path``, resolved to dotted names inside asqrl."""
    package = ["asqrl", *path.relative_to(PACKAGE).parent.parts]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *(node.module.split(".") if node.module else [])])
            found |= {module} | {f"{module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return found


CORE = [p for p in PACKAGE.rglob("*.py") if p.relative_to(PACKAGE).parts[0] not in OUTSIDE_THE_CORE]


@pytest.mark.parametrize("path", CORE, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_the_core_imports_no_environment_and_no_experiment(path):
    bad = sorted(m for m in _imports(path) if m.startswith(("asqrl.envs", "asqrl.experiments", "asqrl.cli")))
    assert bad == [], f"{path.name} imports {bad}"


def test_the_check_sees_imports():
    assert "asqrl.envs.base.Environment" in _imports(PACKAGE / "experiments" / "runner.py")
    assert len(CORE) > 15


def test_every_environment_is_known_by_its_own_name():
    get_environment("grid")  # fills the registry
    for name, factory in _REGISTRY.items():
        env = factory()
        assert get_environment(env.name).names == env.names, name
