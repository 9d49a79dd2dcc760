"""The package's shape: the core knows no environment and no experiment, and every environment is reachable."""

import ast
from pathlib import Path

import pytest

from asqrl.envs.base import _REGISTRY, get_environment

PACKAGE = Path(__file__).parents[1] / "src" / "asqrl"
OUTSIDE_THE_CORE = ("envs", "experiments", "study", "cli")  # the applications on top of the core


def _import_pairs(path: Path, nodes=None) -> list[tuple[str, str | None]]:
    """(module, name) for every import in ``path`` (or among ``nodes``), inside functions too, resolved to dotted
    names inside asqrl; name is None for ``import module``."""
    package = ["asqrl", *path.relative_to(PACKAGE).parent.parts]
    found = []
    for node in ast.walk(ast.parse(path.read_text())) if nodes is None else nodes:
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *(node.module.split(".") if node.module else [])])
            found += [(module, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            found += [(a.name, None) for a in node.names]
    return found


def _imports(path: Path) -> set[str]:
    """Modules imported by ``path``, resolved to dotted names inside asqrl."""
    return {m for m, _ in _import_pairs(path)} | {f"{m}.{n}" for m, n in _import_pairs(path) if n}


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


CLI = sorted((PACKAGE / "cli").glob("*.py"))
CLI_LIMIT = 300  # lines: one command group per module, small enough to read
HEAVY = ("matplotlib", "scipy", "fastapi", "uvicorn", "viser", "ray", "pybullet", "rosbags", "tqdm")


@pytest.mark.parametrize("path", CLI, ids=lambda p: p.name)
def test_the_command_line_is_small_modules(path):
    assert len(path.read_text().splitlines()) <= CLI_LIMIT, f"{path.name} is over {CLI_LIMIT} lines"


def _module_level_imports(path: Path) -> set[str]:
    """Modules imported when ``path`` is: its module-level imports and, followed, those of the asqrl modules they
    name (imports inside functions are made when a command runs; asqrl/__init__.py is left out, being the
    package's own concern)."""
    seen, todo, found = set(), [path], set()
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        for module, name in _import_pairs(current, ast.parse(current.read_text()).body):
            found.add(module)
            for dotted in (module, f"{module}.{name}"):
                parts = dotted.split(".")
                if parts[0] == "asqrl" and len(parts) > 1:
                    here = PACKAGE.joinpath(*parts[1:])
                    files = [c for c in (here.with_suffix(".py"), here / "__init__.py") if c.is_file()]
                    found |= {dotted} if files else set()
                    todo += files
    return found


def test_the_command_line_imports_heavy_modules_only_in_the_commands_that_use_them():
    started = _module_level_imports(PACKAGE / "cli" / "__init__.py")
    assert {"asqrl.cli.study", "asqrl.cli.study_analysis", "asqrl.errors"} <= started  # the walk follows asqrl's modules
    heavy = sorted(m for m in started if m.split(".")[0] in HEAVY)
    assert heavy == [], f"`asq --help` would import {heavy}"


STUDY = sorted((PACKAGE / "study").rglob("*.py"))


@pytest.mark.parametrize("path", STUDY, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_study_module_imports_a_private_name_of_another_module(path):
    private = [f"{m}.{n}" for m, n in _import_pairs(path) if m.startswith("asqrl") and n and n.startswith("_")]
    assert private == [], f"{path.name} imports {private}"


def test_the_analysis_and_its_report_do_not_import_each_other():
    study = PACKAGE / "study"
    analysis, report = _imports(study / "analysis.py"), _imports(study / "report.py")
    assert "asqrl.study.report" in analysis  # the analysis writes the report ...
    assert not any(m.startswith("asqrl.study.analysis") for m in report)  # ... which knows nothing of it
    assert not any(m.startswith(("asqrl.study.analysis", "asqrl.study.report", "asqrl.study.power"))
                   for m in _imports(study / "tables.py"))  # what they share depends on none of them


def test_the_check_sees_imports_inside_functions():
    assert ("asqrl.study.server", "create_app") in _import_pairs(PACKAGE / "cli" / "study.py")
    assert "asqrl.study.server" not in _module_level_imports(PACKAGE / "cli" / "__init__.py")
