"""Held out by person: CLiFF-LHMP and its variants against constant velocity (docs/prediction.md).

    python benchmarks/heldout_prediction.py [DATA_DIR] [--cache DIR] [--csv OUT]

* **THÖR1, THÖR3** (one run each): the persons in 5 folds (seed 0); each fold
  is predicted with a map built (:func:`cliffmap.build_map`, 0.5 m grid and
  radius) on the other four, so no predicted person is in its map.
* **ATC 24 Oct 2012** (1 Hz): the hours in two groups (even, odd start
  hour); each group's ``*_test.csv`` persons are predicted with the map built
  (1 m) on the other group's ``*_train.csv`` hours: other people, other hours.

Persons, start (row 8), per-person horizon cap and ADE/FDE are CLiFF-LHMP's
protocol (``benchmarks/parity_lhmp.py``); seed 0.  For each horizon and
variant: the persons scored, the mean ADE over them with a 95 % bootstrap
interval over persons (2000 resamples), and the mean of the per-person
difference to constant velocity (from the same start as the variant: ours or
the published one) with its interval; a negative difference whose interval
is below 0 beats constant velocity.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from eval_prediction import cached_map
from parity_lhmp import (
    OURS,
    PUBLISHED,
    SETTINGS,
    Setting,
    capped_truth,
    history_and_future,
    person_rows,
    predicted,
)

import cliffmap
from cliffmap.observations import concatenate
from cliffmap.use.predict import Rollouts, track_errors

SEED = 0
FOLDS = 5
RESAMPLES = 2000
HORIZONS = {"thor": (4.8, 8.0, 10.0, 12.0), "atc": (4.0, 8.0, 12.0, 20.0, 30.0, 50.0)}
DEFAULT = PUBLISHED | OURS
VARIANTS = {
    "CLiFF-LHMP as published": (PUBLISHED, "all"),
    "published, most likely of 20": (PUBLISHED, "most likely"),
    "published, mean of 20": (PUBLISHED, "mean"),
    "ours (default)": (DEFAULT, "all"),
    "ours, most likely of 20": (DEFAULT, "most likely"),
    "ours, mean of 20": (DEFAULT, "mean"),
    "ours, keep the heading off the map": (DEFAULT | {"outside": "constant"}, "all"),
    "ours, nearest location's mixture": (DEFAULT | {"choose": "nearest"}, "all"),
    "ours, speed blended with the map's": (DEFAULT | {"speed": "blend"}, "all"),
    "ours, nearest + speed blended, most likely": (
        DEFAULT | {"choose": "nearest", "speed": "blend"},
        "most likely",
    ),
    "ours, follow the nearest mode": (DEFAULT | {"draw": "mode"}, "all"),
    "ours, mean of 20, then CV off the map": (DEFAULT, "mean, then CV"),
    "published, mean of 20, then CV off the map": (PUBLISHED, "mean, then CV"),
}
"""name: (configuration as in parity_lhmp, what is scored: all rollouts, most likely, mean path)."""


def thor_parts(data: Path, cache: Path, run: str, trajectory: str):
    """(map, test tracks) per fold: each fold's persons with the map of the others."""
    tracks = cliffmap.read(data / "thor-cliff-lhmp" / "trajectories" / trajectory, format="thor")
    ids = np.random.default_rng(SEED).permutation(np.sort(tracks["track_id"].unique()))
    for fold, test_ids in enumerate(np.array_split(ids, FOLDS)):
        test = tracks["track_id"].isin(test_ids)
        yield cached_map(tracks[~test], cache, f"{run}_fold{fold}", 0.5), tracks[test]


def atc_parts(data: Path, cache: Path):
    """(map, test tracks) per hour group: even-hour test persons with the odd-hour map, and back."""
    split = data / "atc-20121024-1hz" / "split_data_random"

    def hour(path: Path) -> int:
        return int(path.name.split("-")[2].split("_")[0])

    for parity in (0, 1):
        train = [p for p in sorted(split.glob("*_train.csv")) if hour(p) % 2 != parity]
        test = [p for p in sorted(split.glob("*_test.csv")) if hour(p) % 2 == parity]
        built = concatenate([cliffmap.read(p, format="atc") for p in train])
        yield (
            cached_map(built, cache, f"atc_odd{1 - parity}", 1.0),
            concatenate([cliffmap.read(p, format="atc") for p in test]),
        )


def _scored(rollouts: Rollouts, scored: str, cv: Rollouts) -> Rollouts:
    """What a variant is scored on: every rollout, the most likely, the mean path (then CV)."""
    if scored == "most likely":
        return rollouts.most_likely()
    if scored == "mean":
        return rollouts.mean_path()
    if scored == "mean, then CV":
        return rollouts.mean_path().continued(cv)
    return rollouts


def per_person(parts, setting: Setting, horizons) -> pd.DataFrame:
    """Each person's ADE at each horizon, for every variant and both constant velocities."""
    rows = []
    for flow_map, tracks in parts:
        persons = person_rows(tracks, setting.time_step)
        history, future = history_and_future(persons)
        period = float(tracks.groupby("track_id")["time"].diff().median())
        runs = {
            "CV, published start": predicted(None, history, setting, PUBLISHED, SEED, period),
            "CV": predicted(None, history, setting, DEFAULT, SEED, period),
        }
        for name, (config, scored) in VARIANTS.items():
            rollouts = predicted(flow_map, history, setting, config, SEED, period)
            cv = runs["CV, published start" if config is PUBLISHED else "CV"]
            runs[name] = _scored(rollouts, scored, cv)
        for name, rollouts in runs.items():
            truth = capped_truth(history, future, rollouts, setting)
            for h in horizons:
                errors = track_errors(rollouts, truth, h, setting.time_step)
                rows.append(errors.assign(variant=name, horizon=h))
    return pd.concat(rows, ignore_index=True)


def _interval(values: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    means = values[rng.integers(0, values.size, (RESAMPLES, values.size))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def summary(errors: pd.DataFrame, data: str) -> pd.DataFrame:
    """Mean ADE with its interval, and the paired difference to constant velocity."""
    rng = np.random.default_rng(SEED)
    table = errors.pivot_table(index=["horizon", "track_id"], columns="variant", values="ADE")
    rows = []
    for h, part in table.groupby(level="horizon"):
        for variant in part.columns:
            base = "CV, published start" if "published" in variant else "CV"
            both = part[[variant, base]].dropna()
            own = part[variant].dropna().to_numpy()
            if own.size == 0:
                continue
            diff = (both[variant] - both[base]).to_numpy()
            rows.append(
                {
                    "data": data,
                    "horizon": h,
                    "variant": variant,
                    "persons": own.size,
                    "ADE": own.mean(),
                    "ADE 95%": _interval(own, rng),
                    "vs CV": diff.mean() if diff.size and variant != base else np.nan,
                    "vs CV 95%": _interval(diff, rng) if diff.size and variant != base else None,
                }
            )
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame) -> str:
    """Per data set, one row per variant: ``ADE [low, high] (persons); Δ vs CV [low, high]``."""

    def cell(row) -> str:
        low, high = row["ADE 95%"]
        text = f"{row['ADE']:.2f} [{low:.2f}, {high:.2f}] ({row['persons']})"
        if row["vs CV 95%"] is not None:
            low, high = row["vs CV 95%"]
            text += f"; {row['vs CV']:+.2f} [{low:+.2f}, {high:+.2f}]"
        return text

    lines = []
    for data, part in table.groupby("data", sort=False):
        horizons = sorted(part["horizon"].unique())
        lines += [f"\n**{data}** (ADE m [95 %] (persons); difference to CV [95 %])\n",
                  "| variant | " + " | ".join(f"{h:g} s" for h in horizons) + " |",
                  "|---|" + "---|" * len(horizons)]  # fmt: skip
        for variant, rows in part.groupby("variant", sort=False):
            cells = {r["horizon"]: cell(r) for _, r in rows.iterrows()}
            lines.append(f"| {variant} | " + " | ".join(cells.get(h, "") for h in horizons) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "data"
    parser.add_argument("data", nargs="?", type=Path, default=default)
    parser.add_argument("--cache", type=Path, default=Path("heldout-cache"),
                        help="Where the fold maps are kept (reused when present).")  # fmt: skip
    parser.add_argument("--only", choices=["thor1", "thor3", "atc"], action="append")
    parser.add_argument("--csv", type=Path, default=None, help="Per-person errors as CSV.")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    args.cache.mkdir(parents=True, exist_ok=True)
    sources = {
        "thor1": lambda: thor_parts(args.data, args.cache, "thor1", "thor1_exp-1-run-2.csv"),
        "thor3": lambda: thor_parts(args.data, args.cache, "thor3", "thor3_exp-3-run-2.csv"),
        "atc": lambda: atc_parts(args.data, args.cache),
    }
    tables, errors = [], []
    for name in args.only or list(sources):
        horizons = HORIZONS["atc" if name == "atc" else "thor"]
        person = per_person(sources[name](), SETTINGS[name], horizons).assign(data=name)
        errors.append(person)
        tables.append(summary(person, name))
    if args.csv:
        pd.concat(errors, ignore_index=True).to_csv(args.csv, index=False)
    print(markdown(pd.concat(tables, ignore_index=True)))
    print(f"\n{time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
