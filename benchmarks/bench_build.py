"""Benchmark: per-stage wall time and peak memory of builds, and fits against the O(n²) reference.

    python benchmarks/bench_build.py --day tracks.24Aug.txt --atc DIR/split_data_random

(a) one Edinburgh day at 0.5 m step and radius, (b) the whole ATC 1 Hz day at 1 m (every
CSV of DIR), (c) synthetic maps of 10^4..10^7 observations, (d) one location of 10^2..10^5
observations.  Each build prints read, discretise, mean shift, EM, the rest of the fit and
save, best of ``--repeats`` runs (the machine is shared), with the peak resident memory of
this process.  On a sample of the same cells, the reference of ``tests/reference.py``
(per-point O(n²) mean shift, then EM in probability space, as the original code) is
timed too, with the number of modes, the largest mean difference and both mean
log-likelihoods.  The reference mean shift runs only up to ``--reference-max`` observations.
Not part of the test suite.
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
import pandas as pd

import cliffmap
from cliffmap import build as build_module
from cliffmap.circular import angle_difference
from cliffmap.fit import batch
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


timed(batch, "mean_shift_many", "mean shift")
timed(batch, "expectation_maximisation_many", "EM")
SAMPLES: list[np.ndarray] = []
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
    for _ in range(repeats):
        TIMES.clear()
        with stage("read + velocities"):
            observations = read()
        with stage("build"):
            flow_map = cliffmap.build_map(observations, step=step, radius=radius)
        with tempfile.TemporaryDirectory() as tmp, stage("save"):
            flow_map.save(Path(tmp) / "map.nc")
        TIMES["discretise, p/q, assembly"] = TIMES["build"] - TIMES["fit"]
        TIMES["ridgeline, clusters, rest of fit"] = TIMES["fit"] - TIMES["mean shift"] - TIMES["EM"]
        TIMES["total"] = TIMES["read + velocities"] + TIMES["build"] + TIMES["save"]
        best = {k: min(v, best.get(k, np.inf)) for k, v in TIMES.items()}
    fitted = int((flow_map.dataset["n_components"] > 0).sum())
    n_samples = sum(len(s) for s in SAMPLES)
    print(f"\n({name}) {len(observations)} velocities, {fitted} fitted locations, "
          f"{n_samples} (location, observation) pairs, step {step} m, radius {radius} m, "
          f"1 process, best of {repeats}")  # fmt: skip
    print("| stage | wall time [s] |\n|---|---|")
    for key in ("read + velocities", "discretise, p/q, assembly", "mean shift", "EM",
                "ridgeline, clusters, rest of fit", "save", "total"):  # fmt: skip
        print(f"| {key} | {best[key]:.2f} |")
    print(f"peak memory: {peak_mb():.0f} MB")
    if n_ref:
        small = [s for s in SAMPLES if len(s) <= ref_max]
        cells = [small[i] for i in np.linspace(0, len(small) - 1, n_ref).astype(int)]
        compare(cells, best["fit"] / max(len(SAMPLES), 1))


def compare(cells: list[np.ndarray], ours_per_location: float | None = None) -> None:
    """Our fit against the reference on the same cells."""
    print("| n | ours [s] | reference [s] | speed-up | modes ours/ref | components ours/ref "
          "| max mean diff (θ rad, ρ m/s) | mean log-lik ours/ref |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for X in cells:
        start = time.perf_counter()
        model = cliffmap.SWGMM().fit(X)  # the per-location path (modes_ for the table)
        single = time.perf_counter() - start
        ((w, mu, cov),) = batch.fit_many([X], {})
        ours = single if ours_per_location is None else ours_per_location
        start = time.perf_counter()
        ref = reference_fit(X)
        reference = time.perf_counter() - start
        ll_ours = logpdf(X, w, mu, cov).mean()
        ll_ref = logpdf(X, *ref[:3]).mean()
        diff = "–"
        if len(w) == len(ref[0]):
            order = np.argsort(ref[1][:, 0])
            mine = mu[np.argsort(mu[:, 0])]
            d = np.abs(np.column_stack([angle_difference(mine[:, 0], ref[1][order, 0]),
                                        mine[:, 1] - ref[1][order, 1]]))  # fmt: skip
            diff = f"{d[:, 0].max():.3f}, {d[:, 1].max():.3f}"
        print(f"| {len(X)} | {ours:.4f} | {reference:.2f} | {reference / ours:.0f}x "
              f"| {len(model.modes_)}/{ref[3]} | {len(w)}/{len(ref[0])} | {diff} "
              f"| {ll_ours:.4f}/{ll_ref:.4f} |")  # fmt: skip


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
        samples.append(X)
    compare([X for X in samples if len(X) <= ref_max])
    print("| n | fit [s] | components | peak memory [MB] |\n|---|---|---|---|")
    for X in samples:
        start = time.perf_counter()
        ((w, _, _),) = batch.fit_many([X], {})
        print(f"| {len(X)} | {time.perf_counter() - start:.3f} | {len(w)} | {peak_mb():.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--day", type=Path, default=cliffmap.example_path())
    parser.add_argument("--atc", type=Path, help="folder of the ATC 1 Hz CSV files")
    parser.add_argument("--synthetic", default="10000,100000,1000000,10000000")
    parser.add_argument("--sizes", default="100,1000,2000,10000,100000")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-cells", type=int, default=4)
    parser.add_argument("--reference-max", type=int, default=2000)
    args = parser.parse_args()
    ref = (args.reference_cells, args.reference_max)
    build_table("a", lambda: cliffmap.read(args.day), 0.5, 0.5, args.repeats, *ref)
    if args.atc:
        files = sorted(args.atc.glob("*.csv"))
        build_table("b", lambda: concatenate([cliffmap.read(f) for f in files]), 1.0, 1.0,
                    args.repeats, *ref)  # fmt: skip
    for n in [int(float(s)) for s in args.synthetic.split(",") if s]:
        frame = synthetic(n)
        build_table(f"c, n = {n}", lambda f=frame: f, 0.5, 0.5, 1, 0, 0)
    one_location([int(s) for s in args.sizes.split(",")], args.reference_max)


if __name__ == "__main__":
    main()
