"""Benchmark: how long ``import cliffmap`` and ``cliffmap --help`` take, in fresh interpreters.

    python benchmarks/bench_import.py [--repeats 5]

Prints, best and median of ``--repeats`` runs:

* the import's own time as ``python -X importtime -c "import cliffmap"`` reports it
  (the cumulative microseconds of the ``cliffmap`` row);
* the wall time of ``python -c "import cliffmap"`` and of ``cliffmap --help`` (the
  installed console script), process start to exit;
* the wall time of ``python -c "pass"``, the interpreter's own start, for the ratio.

Issue 11 asks for the import under 0.25 s and ``--help`` under 0.4 s on a quiet
2-core machine; neither may load numba or xarray (``tests/test_cli.py`` checks that).
"""

from __future__ import annotations

import argparse
import re
import shutil
import statistics
import subprocess
import sys
import time


def _wall(command: list[str]) -> float:
    """Seconds from start to exit of ``command`` (its output discarded)."""
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def _importtime() -> float:
    """Seconds ``-X importtime`` gives the ``cliffmap`` package (cumulative, itself included)."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import cliffmap"],
        check=True,
        capture_output=True,
        text=True,
    )
    rows = re.findall(r"import time:\s+\d+\s+\|\s+(\d+)\s+\|\s+cliffmap$", done.stderr, re.M)
    return int(rows[-1]) / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    script = shutil.which("cliffmap")
    runs = {
        "python -X importtime: cliffmap (cumulative)": _importtime,
        'python -c "import cliffmap" (wall)': lambda: _wall(
            [sys.executable, "-c", "import cliffmap"]
        ),
        "cliffmap --help (wall)": lambda: _wall([script or "cliffmap", "--help"]),
        'python -c "pass" (wall, the floor)': lambda: _wall([sys.executable, "-c", "pass"]),
    }
    print(f"best and median of {args.repeats} fresh interpreters")
    print("| run | best [s] | median [s] |")
    print("|---|---|---|")
    for name, run in runs.items():
        times = [run() for _ in range(args.repeats)]
        print(f"| {name} | {min(times):.3f} | {statistics.median(times):.3f} |")


if __name__ == "__main__":
    main()
