"""ADE/FDE of CLiFF-LHMP against constant velocity on THÖR and ATC (docs/prediction.md).

    python benchmarks/eval_prediction.py [DATA_DIR] [--cache DIR] [--csv OUT]

DATA_DIR is the shared data folder (default ``../shared/data`` beside the
repository).  For each data set two maps are used: one built here with
:func:`cliffmap.build_map` from training tracks, and the reference map that
CLiFF-LHMP ships.  Predictions start 3.2 s into each test track
(:func:`cliffmap.use.predict.split_tracks`), 20 rollouts per track, seed 0.

* THÖR1 / THÖR3 (one run each, 2.5 Hz): track ids split 50/50 at random
  (seed 0); the map is built from one half (0.5 m grid, 0.5 m radius, as the
  reference maps), both maps are scored on the other half.
* ATC 24 Oct 2012 (1 Hz): the map is built from every hourly ``*_train.csv``
  (1 m grid, 1 m radius, as online-mod), scored on 400 track ids drawn at
  random (seed 0) from the ``*_test.csv`` files (split by person upstream).

The prediction step is CLiFF-LHMP's (``main.py``): Δt = 0.4 s on THÖR, 1 s
on ATC (``main_atc``: ``delta_t = 1``).  Built maps are cached in
``--cache`` (default a temporary folder, removed at the end).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

import cliffmap
from cliffmap.io.maps.csv import read_csv
from cliffmap.observations import concatenate
from cliffmap.use.predict import evaluate

SEED = 0
ATC_TEST_TRACKS = 400
THOR_HORIZONS = np.array([2.0, 4.0, 6.0, 8.0, 10.0, 12.0])
ATC_HORIZONS = np.array([2.0, 4.0, 8.0, 12.0, 16.0, 20.0])
THOR_STEP, ATC_STEP = 0.4, 1.0
"""Δt, s: CLiFF-LHMP ``main_thor1``/``main_thor3`` and ``main_atc``."""


def cached_map(
    observations: pd.DataFrame, cache: Path, name: str, step: float
) -> cliffmap.CliffMap:
    """The map ``cache/NAME.nc``, built if absent (grid step = radius = ``step``)."""
    path = cache / f"{name}.nc"
    if path.is_file():
        return cliffmap.load(path)
    flow_map = cliffmap.build_map(observations, step=step, radius=step, jobs=1, progress=False)
    flow_map.save(path)
    return flow_map


def _score(
    maps: dict[str, cliffmap.CliffMap], tracks: pd.DataFrame, horizons, step: float
) -> pd.DataFrame:
    tables = []
    for name, flow_map in maps.items():
        table = evaluate(flow_map, tracks, horizons, time_step=step, random_state=SEED)
        table.loc[table["method"] == "cliff", "method"] = f"CLiFF-LHMP ({name} map)"
        tables.append(table if not tables else table[table["method"] != "cv"])
    out = pd.concat(tables, ignore_index=True)
    out.loc[out["method"] == "cv", "method"] = "constant velocity"
    return out


def thor(data: Path, cache: Path, run: str, trajectory: str) -> pd.DataFrame:
    root = data / "thor-cliff-lhmp"
    tracks = cliffmap.read(root / "trajectories" / trajectory, format="thor")
    ids = np.sort(tracks["track_id"].unique())
    rng = np.random.default_rng(SEED)
    train_ids = rng.choice(ids, size=ids.size // 2, replace=False)
    train = tracks[tracks["track_id"].isin(train_ids)]
    test = tracks[~tracks["track_id"].isin(train_ids)]
    maps = {
        "built": cached_map(train, cache, f"{run}_train", 0.5),
        "reference": read_csv(root / "reference_cliffmaps" / f"{run}_cliff.csv", invalid="drop"),
    }
    return _score(maps, test, THOR_HORIZONS, THOR_STEP).assign(data=run.upper())


def atc(data: Path, cache: Path) -> pd.DataFrame:
    split = data / "atc-20121024-1hz" / "split_data_random"
    train = concatenate([cliffmap.read(p, format="atc") for p in sorted(split.glob("*_train.csv"))])
    test = pd.concat([cliffmap.read(p, format="atc") for p in sorted(split.glob("*_test.csv"))])
    ids = np.sort(test["track_id"].unique())
    chosen = np.random.default_rng(SEED).choice(ids, size=ATC_TEST_TRACKS, replace=False)
    reference = data / "thor-cliff-lhmp" / "reference_cliffmaps" / "atc-20121024-cliff.csv"
    maps = {
        "built": cached_map(train, cache, "atc_train", 1.0),
        "reference": read_csv(reference, invalid="drop"),
    }
    chosen_tracks = test[test["track_id"].isin(chosen)]
    return _score(maps, chosen_tracks, ATC_HORIZONS, ATC_STEP).assign(data="ATC")


def wrapping(data: Path) -> pd.DataFrame:
    """Unwrapped over wrapped DTC cost of motions 0.25 rad either side of each dominant flow."""
    rows = []
    for name in ("thor1_cliff", "thor3_cliff", "atc-20121024-cliff"):
        flow_map = read_csv(data / "thor-cliff-lhmp" / "reference_cliffmaps" / f"{name}.csv",
                            invalid="drop")  # fmt: skip
        theta, speed, _ = flow_map.dominant_flow(flow_map.x, flow_map.y)
        fitted = np.isfinite(theta)
        x, y, theta, speed = (a[fitted] for a in (flow_map.x, flow_map.y, theta, speed))
        motion = theta[:, None] + np.array([-0.25, 0.25])
        costs = [
            flow_map.flow_cost(x[:, None], y[:, None], motion, speed[:, None], wrap=wrap)
            for wrap in (True, False)
        ]
        ratio = costs[1] / costs[0]
        doubled = ratio > 2.0
        rows.append(
            {
                "map": name,
                "motions": ratio.size,
                "unwrapped > 2x wrapped": int(doubled.sum()),
                "median ratio there": float(np.median(ratio[doubled])) if doubled.any() else np.nan,
                "largest ratio": float(ratio.max()),
            }
        )
    return pd.DataFrame(rows)


def _markdown(table: pd.DataFrame) -> str:
    """A GitHub table, metres to 2 decimals."""
    cells = [[f"{v:.2f}" if isinstance(v, float) else str(v) for v in row] for row in table.values]
    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cells])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "data"
    parser.add_argument("data", nargs="?", type=Path, default=default)
    parser.add_argument("--cache", type=Path, default=None)
    parser.add_argument("--csv", type=Path, default=None, help="Also write the table as CSV.")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    with contextlib.ExitStack() as stack:
        cache = args.cache or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        cache.mkdir(parents=True, exist_ok=True)
        table = pd.concat(
            [
                thor(args.data, cache, "thor1", "thor1_exp-1-run-2.csv"),
                thor(args.data, cache, "thor3", "thor3_exp-3-run-2.csv"),
                atc(args.data, cache),
            ],
            ignore_index=True,
        )
    columns = ["data", "method", "horizon", "tracks", "samples", "ADE", "FDE", "minADE", "minFDE"]
    table = table[columns]
    if args.csv:
        table.to_csv(args.csv, index=False)
    print(_markdown(table))
    print("\nDTC cost of motions at the dominant flow ± 0.25 rad of every location,")
    print("unwrapped (public C++) over wrapped:\n")
    print(_markdown(wrapping(args.data)))
    print(f"\n{time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
