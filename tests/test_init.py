"""The package's front door: its public names load on first use, so importing it (and `asq --help`) stays light."""

import json
import subprocess
import sys

import pytest

import asqrl
import asqrl.relevance

HEAVY = ("numpy", "scipy", "matplotlib", "fastapi", "viser", "ray", "pybullet", "tqdm")


def _heavy_modules_after(code: str) -> list[str]:
    """The heavy modules (or their submodules) in ``sys.modules`` after a fresh interpreter runs ``code``."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return [m for m in json.loads(result.stdout) if m.split(".")[0] in HEAVY]


def test_importing_the_package_imports_no_heavy_module():
    loaded = _heavy_modules_after("import asqrl")
    assert not {"scipy.stats", "matplotlib", "fastapi"} & set(loaded), loaded
    assert loaded == []


def test_the_command_lines_help_imports_no_heavy_module():
    assert _heavy_modules_after("import asqrl.cli\nasqrl.cli.build_parser()") == []


def test_the_probe_sees_an_import():
    assert "scipy.stats" in _heavy_modules_after("import asqrl.reference")


@pytest.mark.parametrize("package", [asqrl, asqrl.relevance], ids=lambda p: p.__name__)
def test_every_public_name_resolves(package):
    for name in package.__all__:
        value = getattr(package, name)
        assert getattr(value, "__name__", name) == name or not callable(value), name
        assert name in dir(package)
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        package.nothing_here  # noqa: B018


def test_a_public_name_is_the_defining_modules_object():
    from asqrl.detection import detect
    from asqrl.reference import ReferenceDistributions

    assert asqrl.detect is detect and asqrl.ReferenceDistributions is ReferenceDistributions
    from asqrl import Rationality  # a from-import goes through the same hook
    from asqrl.weighting import Rationality as defined

    assert Rationality is defined


@pytest.mark.parametrize("package", [asqrl, asqrl.relevance], ids=lambda p: p.__name__)
def test_the_lazy_table_is_the_public_list(package):
    assert sorted(package._SOURCES) == sorted(package.__all__)
