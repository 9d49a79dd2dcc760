"""Wall time of the full-scale `asq reproduce` from nothing (target: under 150 s on 2 cores).

Runs the command as a user would, in a fresh cache folder (so the 50,000-trajectory
Jaco pool is generated, and the reference distributions and β tuning are computed)
and a fresh output folder, then prints the total, each setting's share (from
report.md) and the ratio to the 150 s target. Takes several minutes:
`python benchmarks/reproduce.py [--jobs 2] [--precision float32|float64] [--samples N] [--keep DIR]`
(``--precision`` and ``--samples`` are passed on; the command's defaults otherwise).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 150.0  # issue 25: four settings, empty cache, 2 cores (was 600 s)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--keep", help="write the outputs here instead of a temporary folder")
    parser.add_argument("--precision", choices=("float32", "float64"), help="passed on (default: the command's)")
    parser.add_argument("--samples", type=int, help="passed on: log Z on N training trajectories")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(args.keep) if args.keep else Path(scratch) / "out"
        env = {**os.environ, "ASQ_CACHE_DIR": str(Path(scratch) / "cache")}
        command = [sys.executable, "-m", "asqrl.cli", "reproduce", "--out", str(out), "--jobs", str(args.jobs)]
        command += ["--precision", args.precision] if args.precision else []
        command += ["--samples", str(args.samples)] if args.samples else []
        start = time.perf_counter()
        subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL)
        total = time.perf_counter() - start
        report = (out / "report.md").read_text(encoding="utf-8")
    options = "".join(f" --{name} {value}" for name, value in (("precision", args.precision),
                                                                ("samples", args.samples)) if value)
    print(f"asq reproduce, full scale, --jobs {args.jobs}{options}, fresh cache: {total:7.1f} s "
          f"({total / 60:.1f} min; target {TARGET_S:.0f} s, ratio {total / TARGET_S:.2f})")
    for line in report.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 7 and re.fullmatch(r"[\d.]+", cells[-1]):
            print(f"  {cells[0]:8s} {float(cells[-1]):7.1f} s (includes its pool, references and tuning)")


if __name__ == "__main__":
    main()
