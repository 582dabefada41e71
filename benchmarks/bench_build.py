"""Benchmark: per-stage wall time and peak memory of builds, and fits against the O(n²) reference.

    python benchmarks/bench_build.py --day tracks.24Aug.txt --atc DIR/split_data_random

(a) one Edinburgh day at 0.5 m step and radius, (b) the whole ATC 1 Hz day at 1 m (every
CSV of DIR), (c) synthetic maps of 10^4..10^7 observations, (d) one location of 10^2..10^5
observations.  Every part runs in its own process, so that its peak resident memory is its
own (``--only`` runs one part).  A build prints read, velocities, discretise (association
and p̄/q̄), mean shift, EM, the rest of the fit, assembly of the map and save, best of
``--repeats`` runs (the machine is shared), and the CPU time of the process.  On a sample
of the same cells, the reference of ``tests/reference.py`` (per-point O(n²) mean shift,
then EM in probability space, as the original code) is timed against ``SWGMM().fit``
(``method="shrinkage"``, the default) and ``SWGMM(method="paper").fit``, with the numbers of
components, the largest mean difference of the paper method and the mean log-likelihoods.
The reference runs only up to ``--reference-max`` observations.  Not part of the test
suite.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd

import cliffmap
from cliffmap.build import driver as build_module
from cliffmap.build import tiles as tiles_module
from cliffmap.circular import angle_difference
from cliffmap.fit import batch
from cliffmap.io.observations import edinburgh, generic, readers
from cliffmap.observations import concatenate
from cliffmap.swgmm import logpdf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference import reference_fit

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


def cpu_s() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_utime


timed(batch, "mean_shift_many", "mean shift")
timed(batch, "expectation_maximisation_many", "EM")
timed(tiles_module, "associate_pooled", "discretise")
timed(tiles_module, "motion_times", "discretise")
timed(tiles_module.CliffMap, "from_mixtures", "assembly")
for _reader in (edinburgh, generic, readers):
    for _name in ("velocities_from_tracks", "from_velocity_components"):
        if hasattr(_reader, _name):
            timed(_reader, _name, "velocities")
SAMPLES: list[np.ndarray] = []
#: ``--pool-radius`` of the builds (None: the default, 1.5 radii)
POOL_RADIUS: list[float | None] = [None]
_fit_locations = build_module.fit_locations


def _keep_samples(samples, params, **kwargs):
    SAMPLES[:] = samples
    with stage("fit"):
        return _fit_locations(samples, params, **kwargs)


build_module.fit_locations = _keep_samples


def build_table(
    name: str, read, step: float, radius: float, repeats: int, n_ref: int, ref_max: int
):
    """Best-of-``repeats`` stage times of read + build + save, then the reference on cells."""
    best: dict[str, float] = {}
    cpu = cpu_s()
    for _ in range(repeats):
        TIMES.clear()
        with stage("read"):
            observations = read()
        with stage("build"):
            flow_map = cliffmap.build_map(
                observations, step=step, radius=radius, pool_radius=POOL_RADIUS[0]
            )
        with tempfile.TemporaryDirectory() as tmp, stage("save"):
            flow_map.save(Path(tmp) / "map.nc")
        TIMES.setdefault("velocities", 0.0)
        TIMES["read"] -= TIMES["velocities"]
        TIMES["rest of fit (clusters, merging)"] = TIMES["fit"] - TIMES["mean shift"] - TIMES["EM"]
        TIMES["rest of build"] = (
            TIMES["build"] - TIMES["fit"] - TIMES["discretise"] - TIMES["assembly"]
        )
        TIMES["total"] = TIMES["read"] + TIMES["velocities"] + TIMES["build"] + TIMES["save"]
        best = {k: min(v, best.get(k, np.inf)) for k, v in TIMES.items()}
    cpu = (cpu_s() - cpu) / repeats
    fitted = int((flow_map.dataset["n_components"] > 0).sum())
    n_samples = sum(len(s) for s in SAMPLES)
    print(f"\n({name}) {len(observations)} velocities, {fitted} fitted locations, "
          f"{n_samples} (location, observation) pairs, step {step} m, radius {radius} m, "
          f"1 process, best of {repeats}")  # fmt: skip
    print("| stage | wall time [s] |\n|---|---|")
    for key in ("read", "velocities", "discretise", "mean shift", "EM",
                "rest of fit (clusters, merging)", "assembly", "rest of build", "save",
                "total"):  # fmt: skip
        print(f"| {key} | {best[key]:.2f} |")
    print(f"CPU time (user) per run: {cpu:.2f} s; peak memory: {peak_mb():.0f} MB")
    if n_ref:
        small = [s for s in SAMPLES if len(s) <= ref_max]
        cells = [small[i] for i in np.linspace(0, len(small) - 1, n_ref).astype(int)]
        compare(cells)


def _best_time(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def compare(cells: list[np.ndarray]) -> None:
    """``SWGMM().fit`` (both methods, the compiled path users run) against the reference."""
    print("| n | shrinkage [s] | paper [s] | reference [s] | speed-up shrinkage / paper "
          "| components shrinkage/paper/ref | max mean diff paper-ref (θ rad, ρ m/s) "
          "| mean log-lik shrinkage / paper / ref |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for X in cells:
        shrink, paper = cliffmap.SWGMM().fit(X), cliffmap.SWGMM(method="paper").fit(X)
        t_shrink = _best_time(lambda X=X: cliffmap.SWGMM().fit(X))
        t_paper = _best_time(lambda X=X: cliffmap.SWGMM(method="paper").fit(X))
        start = time.perf_counter()
        ref = reference_fit(X)
        reference = time.perf_counter() - start
        ll_ref = logpdf(X, *ref[:3]).mean()
        diff = "–"
        if paper.n_components_ == len(ref[0]):
            order = np.argsort(ref[1][:, 0])
            mine = paper.means_[np.argsort(paper.means_[:, 0])]
            d = np.abs(np.column_stack([angle_difference(mine[:, 0], ref[1][order, 0]),
                                        mine[:, 1] - ref[1][order, 1]]))  # fmt: skip
            diff = f"{d[:, 0].max():.3f}, {d[:, 1].max():.3f}"
        print(f"| {len(X)} | {t_shrink:.4f} | {t_paper:.4f} | {reference:.2f} "
              f"| {reference / t_shrink:.0f}x / {reference / t_paper:.0f}x "
              f"| {shrink.n_components_}/{paper.n_components_}/{len(ref[0])} | {diff} "
              f"| {shrink.score(X):.4f} / {paper.score(X):.4f} / {ll_ref:.4f} |")  # fmt: skip


def synthetic(n: int, seed: int = 0) -> pd.DataFrame:
    """``n`` observations of two crossing flows over a 20 m x 20 m floor, 10 Hz."""
    rng = np.random.default_rng(seed)
    right = rng.random(n) < 0.5
    frame = pd.DataFrame({
        "time": np.sort(rng.uniform(0, n / 50, n)),
        "x": rng.uniform(0, 20, n),
        "y": rng.uniform(0, 20, n),
        "theta": (np.where(right, 0.3, 2.0) + rng.normal(0, 0.3, n)) % (2 * np.pi),
        "speed": np.abs(np.where(right, 1.2, 0.8) + rng.normal(0, 0.2, n)),
    })  # fmt: skip
    frame.attrs.update(sensor="fixed", period=0.1)
    return frame


def one_location(sizes: list[int], ref_max: int) -> None:
    print("\n(d) one location, two flows (0.3 rad, 1.0 m/s) and (3.0 rad, 1.3 m/s)")
    rng = np.random.default_rng(0)
    samples = []
    for n in sizes:
        half = n // 2
        X = np.vstack([
            np.column_stack([rng.normal(0.3, 0.3, half), rng.normal(1.0, 0.2, half)]),
            np.column_stack([rng.normal(3.0, 0.5, n - half), rng.normal(1.3, 0.3, n - half)]),
        ])  # fmt: skip
        X[:, 0] %= 2 * np.pi
        X[:, 1] = np.abs(X[:, 1])  # speeds: a few normal draws fall below 0
        samples.append(X)
    compare([X for X in samples if len(X) <= ref_max])
    print("| n | fit [s] | components | peak memory [MB] |\n|---|---|---|---|")
    for X in samples:
        model = cliffmap.SWGMM().fit(X)
        seconds = _best_time(lambda X=X: cliffmap.SWGMM().fit(X))
        print(f"| {len(X)} | {seconds:.3f} | {model.n_components_} | {peak_mb():.0f} |")


def run_part(part: str, args: argparse.Namespace) -> None:
    ref = (args.reference_cells, args.reference_max)
    if part == "a":
        build_table("a", lambda: cliffmap.read(args.day), 0.5, 0.5, args.repeats, *ref)
    elif part == "b":
        files = sorted(args.atc.glob("*.csv"))
        build_table("b", lambda: concatenate([cliffmap.read(f) for f in files]), 1.0, 1.0,
                    args.repeats, *ref)  # fmt: skip
    elif part.startswith("c"):
        frame = synthetic(int(float(part[1:])))
        build_table(f"c, n = {len(frame)}", lambda: frame, 0.5, 0.5, 1, 0, 0)
    else:
        sizes = [int(float(s)) for s in args.sizes.split(",")]
        one_location(sizes, args.reference_max)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--day", type=Path, default=cliffmap.example_path())
    parser.add_argument("--atc", type=Path, help="folder of the ATC 1 Hz CSV files")
    parser.add_argument("--synthetic", default="1e4,1e5,1e6,1e7")
    parser.add_argument("--sizes", default="100,1000,2000,10000,100000")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pool-radius", type=float, help="of the builds (default 1.5 radii)")
    parser.add_argument("--reference-cells", type=int, default=4)
    parser.add_argument("--reference-max", type=int, default=2000)
    parser.add_argument("--only", help="one part: a, b, c<n> (e.g. c1e6) or d")
    args = parser.parse_args()
    POOL_RADIUS[0] = args.pool_radius
    if args.only:
        run_part(args.only, args)
        return
    parts = ["a"] + (["b"] if args.atc else [])
    parts += [f"c{n}" for n in args.synthetic.split(",") if n] + ["d"]
    for part in parts:
        subprocess.run([sys.executable, __file__, *sys.argv[1:], "--only", part], check=True)


if __name__ == "__main__":
    main()
