"""The README's commands and code must keep working."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

README = (Path(__file__).parents[1] / "README.md").read_text()


def test_library_example_runs():
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    rng = np.random.default_rng(0)
    raw = rng.random((500, 2))
    namespace = {"raw_features": raw, "demo_rows": raw[np.argsort(-raw[:, 1])[:10]]}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["detection"].underspecified == ("laptop",)
    assert np.allclose(namespace["both"][0], namespace["theta"], rtol=1e-10)  # a batch gives each run's own θ
    assert namespace["theta"][0] == 0.0 and not np.allclose(namespace["both"][1], namespace["theta"])


def test_every_documented_subcommand_exists():
    documented = set(re.findall(r"^asq (\w+)", README, re.M))
    assert {"demo", "detect", "experiment"} <= documented
    for command in documented:
        result = subprocess.run([sys.executable, "-m", "asqrl.cli", command, "--help"], capture_output=True, text=True)
        assert result.returncode == 0, command
