"""Start-up time of the command line: `python -c "import asqrl.cli"` and `asq --help` (goal: `asq --help` under 0.3 s).

Each is a fresh interpreter (a subprocess), timed from start to exit; the median
of ``--repeats`` runs is printed, with a bare `python -c pass` (the interpreter's
own share) and `import numpy` (which every command needs) beside them. Compiled
bytecode is cached as an installed package's would be, but in a temporary folder
(``PYTHONPYCACHEPREFIX``), so no tree is written to; one untimed run per command
fills it. ``--src`` times another source tree (its ``src`` folder goes first on
``PYTHONPATH``), e.g. main's, for a before/after in one run:

    python benchmarks/import_time.py --src . --src /work/main
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

GOAL_S = 0.3
ROOT = Path(__file__).resolve().parents[1]


def _asq_command() -> list[str]:
    """`asq` as installed beside this interpreter (run by it), else the same entry point through ``-c``."""
    script = Path(sys.executable).with_name("asq")
    if script.exists():
        return [sys.executable, str(script)]
    return [sys.executable, "-c", "import sys; from asqrl.cli import main; sys.argv[0] = 'asq'; sys.exit(main())"]


def median_run_seconds(command: list[str], env: dict[str, str], repeats: int) -> float:
    """Median wall-clock seconds of ``repeats`` runs of ``command`` (output discarded; a failure stops)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - start)
    return median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", action="append", type=Path,
                        help="a source tree to time (its src/ goes first on PYTHONPATH); repeatable "
                             "(default: this one)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    commands = {"python -c pass": [sys.executable, "-c", "pass"],
                "import numpy": [sys.executable, "-c", "import numpy"],
                "import asqrl.cli": [sys.executable, "-c", "import asqrl.cli"],
                "asq --help": [*_asq_command(), "--help"]}
    print(f"median of {args.repeats} fresh interpreters each; goal: asq --help under {GOAL_S} s")
    for tree in args.src or [ROOT]:
        with tempfile.TemporaryDirectory() as pycache:
            env = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
            env |= {"PYTHONPYCACHEPREFIX": pycache,
                    "PYTHONPATH": os.pathsep.join([str(tree.resolve() / "src"),
                                                   *filter(None, [os.environ.get("PYTHONPATH")])])}
            for label, command in commands.items():
                median_run_seconds(command, env, 1)  # fill the bytecode and file caches
                seconds = median_run_seconds(command, env, args.repeats)
                goal = f"   ({'under' if seconds < GOAL_S else 'over'} the goal)" if label == "asq --help" else ""
                print(f"  {str(tree):<24} {label:<18} {seconds:6.3f} s{goal}")


if __name__ == "__main__":
    main()
