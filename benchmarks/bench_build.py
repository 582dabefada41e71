"""Benchmark: per-stage wall time of a build, and one location's fit against the O(n²) reference.

    python benchmarks/bench_build.py [TRACKS_FILE] [--sizes 100,1000,10000,100000]

Prints two tables: the stages of building one map (read, discretise, mean shift, EM, the
rest of the fit, save) with the peak memory of the process, and one location with n
observations of two flows: our fit against the per-point O(n²) mean shift kept in
``tests/reference.py`` (run up to n = 2000), with the number of modes both find.  Not part
of the test suite.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import cliffmap
from cliffmap import datasets
from cliffmap.build import build_map
from cliffmap.fit import estimator, silverman_bandwidth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference import mean_shift_per_point, modes_of

TIMES: dict[str, float] = {}


@contextmanager
def stage(name: str):
    start = time.perf_counter()
    yield
    TIMES[name] = TIMES.get(name, 0.0) + time.perf_counter() - start


def timed(module, name: str, label: str) -> None:
    """Wrap ``module.name`` so that its calls add to ``TIMES[label]``."""
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        with stage(label):
            return original(*args, **kwargs)

    setattr(module, name, wrapper)


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def build_table(path: Path) -> None:
    timed(estimator, "mean_shift", "mean shift")
    timed(estimator, "expectation_maximisation", "EM")
    with stage("read + velocities"):
        observations = cliffmap.read(path)
    with stage("build (all)"):
        flow_map = build_map(observations, step=0.5, radius=0.5)
    with tempfile.TemporaryDirectory() as tmp, stage("save"):
        flow_map.save(Path(tmp) / "map.nc")
    other = TIMES["build (all)"] - TIMES["mean shift"] - TIMES["EM"]
    fitted = int((flow_map.dataset["n_components"] > 0).sum())
    print(f"\n{path.name}: {len(observations)} velocities, {fitted} fitted locations, 1 process")
    print("| stage | wall time [s] |\n|---|---|")
    for name in ("read + velocities", "mean shift", "EM"):
        print(f"| {name} | {TIMES[name]:.2f} |")
    print(f"| discretise, p/q, ridgeline, assembly | {other:.2f} |")
    print(f"| save | {TIMES['save']:.2f} |")
    print(
        f"| **total** | {TIMES['read + velocities'] + TIMES['build (all)'] + TIMES['save']:.2f} |"
    )
    print(f"peak memory: {peak_mb():.0f} MB")


def location_table(sizes: list[int]) -> None:
    print("\none location, two flows (0.3 rad, 1.0 m/s) and (3.0 rad, 1.3 m/s)")
    print(
        "| n | fit [s] | modes (ours) | reference mean shift [s] | modes (reference) | speed-up |"
    )
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for n in sizes:
        half = n // 2
        X = np.vstack([
            np.column_stack([rng.normal(0.3, 0.3, half), rng.normal(1.0, 0.2, half)]),
            np.column_stack([rng.normal(3.0, 0.5, n - half), rng.normal(1.3, 0.3, n - half)]),
        ])  # fmt: skip
        X[:, 0] %= 2 * np.pi
        start = time.perf_counter()
        model = cliffmap.SWGMM().fit(X)
        ours = time.perf_counter() - start
        if n <= 2000:
            h = silverman_bandwidth(X[:, 0], X[:, 1])
            start = time.perf_counter()
            positions = mean_shift_per_point(X[:, 0], X[:, 1], h, windings=1)
            reference = time.perf_counter() - start
            ref_modes = len(modes_of(positions, h))
            print(f"| {n} | {ours:.3f} | {len(model.modes_)} | {reference:.2f} | {ref_modes} "
                  f"| {reference / ours:.0f}x |")  # fmt: skip
        else:
            print(f"| {n} | {ours:.3f} | {len(model.modes_)} | – | – | – |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tracks", nargs="?", type=Path, default=datasets.example_path())
    parser.add_argument("--sizes", default="100,1000,2000,10000,100000")
    args = parser.parse_args()
    build_table(args.tracks)
    location_table([int(s) for s in args.sizes.split(",")])


if __name__ == "__main__":
    main()
