"""Online update against batch refit on the hourly ATC splits: held-out NLL and time.

    python benchmarks/eval_online.py [--data DIR] [--decays 1.0,0.5] [--csv OUT.csv]
    python benchmarks/eval_online.py --tables-from OUT.csv      # print the tables again

For the hours 9..19 of 24 Oct 2012, in order, every model folds in that hour's train split
and is scored on the *next* hour's test split (other people, split by person id):

* ``online λ`` — :func:`cliffmap.use.online.update` of the running map (decay λ), started
  from :func:`cliffmap.build_map` on hour 9;
* ``refit all`` — :func:`cliffmap.build_map` on every train split so far;
* ``refit hour`` — :func:`cliffmap.build_map` on that hour's train split alone;
* ``Zhu 2024`` — the online maps of Zhu et al. shipped with the data
  (``reference_cliffmaps_online/atc_1024_H_H+1.csv``, the map after hour H).

Hour 12's train split is not in the data set: at 12 the maps are not changed (nothing to
fold in), and ``refit hour`` has no map.  All our maps share one 1 m grid (radius 1 m, the
configuration of the reference maps).  The score is the negative log-likelihood per
moving observation (nats; speed 0 is "no motion", not in the SWGMM) at the nearest
location.  It is averaged over the observations that *every* model can score (its nearest
location has a mixture; for the reference maps, one within the grid cell, 0.71 m);
the median is given too, as a few over-confident components (the reference maps have
variances down to 1e-4) dominate a mean.  ``cover`` is the fraction of moving test
observations each model scores at all.  Times are the wall and CPU time of the update or
build alone (reading excluded), one process; CPU time is the steadier on a shared machine.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

import cliffmap
from cliffmap.grid import Grid
from cliffmap.io.maps import csv as map_csv
from cliffmap.observations import concatenate
from cliffmap.use import online

HOURS = range(9, 20)
STEP = RADIUS = 1.0
CELL = np.sqrt(0.5) * STEP + 1e-9


def read_split(root: Path, hour: int, part: str) -> pd.DataFrame | None:
    path = root / "split_data_random" / f"atc-1024-{hour}_{part}.csv"
    return cliffmap.read(path, format="atc") if path.is_file() else None


def timed(function, *args, **kwargs):
    """``function(...)``, its wall time and its CPU time (all threads of this process), s."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = function(*args, **kwargs)
    return result, (time.perf_counter() - wall, time.process_time() - cpu)


def scores(model: cliffmap.CliffMap | None, test: pd.DataFrame, within: float) -> np.ndarray:
    """Log-likelihood of each test observation; NaN where the model has no answer."""
    if model is None:
        return np.full(len(test), np.nan)
    out = model.logpdf(test.x, test.y, test.theta, test.speed)
    nearest = model.nearest(test.x.to_numpy(), test.y.to_numpy())
    far = np.hypot(model.x[nearest] - test.x, model.y[nearest] - test.y) > within
    return np.where(far, np.nan, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=Path("/work/shared/data/atc-20121024-1hz"))
    parser.add_argument("--decays", default="1.0,0.5")
    parser.add_argument("--csv", type=Path, default=None)
    parser.add_argument("--tables-from", type=Path, default=None, help="Only print the tables.")
    args = parser.parse_args()
    if args.tables_from:
        print_tables(pd.read_csv(args.tables_from))
        return
    decays = [float(d) for d in args.decays.split(",")]

    train = {h: read_split(args.data, h, "train") for h in HOURS}
    tests = {h + 1: read_split(args.data, h + 1, "test") for h in HOURS}
    everything = concatenate([f for f in [*train.values(), *tests.values()] if f is not None])
    grid = Grid.covering(everything.x.to_numpy(), everything.y.to_numpy(), STEP)
    bounds = (grid.x.min(), grid.x.max(), grid.y.min(), grid.y.max())

    def build(frame: pd.DataFrame):
        return timed(cliffmap.build_map, frame, STEP, RADIUS, bounds=bounds)

    first, first_time = build(train[HOURS[0]])
    running = {f"online {d:g}": first for d in decays}
    rows = []
    for hour in HOURS:
        batch, test = train[hour], tests[hour + 1]
        test = test[test.speed > 0]
        times: dict[str, float] = {}
        if hour == HOURS[0]:
            refit_all = refit_hour = first
            times = dict.fromkeys([*running, "refit all", "refit hour"], first_time)
        elif batch is not None:
            for d in decays:
                name = f"online {d:g}"
                running[name], times[name] = timed(online.update, running[name], batch, decay=d)
            so_far = concatenate([train[h] for h in HOURS if h <= hour and train[h] is not None])
            refit_all, times["refit all"] = build(so_far)
            refit_hour, times["refit hour"] = build(batch)
        else:
            refit_hour = None
        reference_path = (
            args.data / "reference_cliffmaps_online" / f"atc_1024_{hour}_{hour + 1}.csv"
        )
        reference = map_csv.read_csv(reference_path, layout="online", invalid="drop")
        models = {
            **running,
            "refit all": refit_all,
            "refit hour": refit_hour,
            "Zhu 2024": reference,
        }
        ll = {name: scores(m, test, CELL) for name, m in models.items()}
        common = np.all([np.isfinite(v) for v in ll.values() if np.isfinite(v).any()], axis=0)
        for name, values in ll.items():
            rows.append(
                {
                    "hour": hour,
                    "model": name,
                    "nll": -float(values[common].mean()) if np.isfinite(values).any() else np.nan,
                    "median_nll": -float(np.median(values[common]))
                    if np.isfinite(values).any()
                    else np.nan,
                    "cover": float(np.isfinite(values).mean()),
                    "n_scored": int(common.sum()),
                    "seconds": times.get(name, (np.nan, np.nan))[0],
                    "cpu_seconds": times.get(name, (np.nan, np.nan))[1],
                    "components": int(models[name].dataset["n_components"].sum())
                    if models[name] is not None
                    else 0,
                }
            )
        print(pd.DataFrame(rows[-len(models) :]).to_string(index=False), flush=True)
    table = pd.DataFrame(rows)
    if args.csv:
        table.to_csv(args.csv, index=False)
    print_tables(table)


def print_tables(table: pd.DataFrame) -> None:
    """Per-hour NLL, median NLL and time; averages over the hours after the first."""
    nll = table.pivot(index="hour", columns="model", values="nll")
    seconds = table.pivot(index="hour", columns="model", values="seconds")
    print(markdown(nll, "{:.3f}", "NLL [nats] on the next hour's test split"))
    median = table.pivot(index="hour", columns="model", values="median_nll")
    print(markdown(median, "{:.3f}", "median NLL [nats]"))
    print(markdown(seconds, "{:.1f}", "wall time of the step [s]"))
    cpu = table.pivot(index="hour", columns="model", values="cpu_seconds")
    print(markdown(cpu, "{:.1f}", "CPU time of the step [s]"))
    later = table[table.hour > HOURS[0]]  # at the first hour all our maps are the same fit
    summary = later.groupby("model").agg(
        nll=("nll", "mean"),
        median_nll=("median_nll", "mean"),
        cover=("cover", "mean"),
        seconds=("seconds", lambda s: s.sum(min_count=1)),
        cpu_seconds=("cpu_seconds", lambda s: s.sum(min_count=1)),
    )
    title = f"hours {HOURS[0] + 1}..{HOURS[-1]}: mean of the hourly values; total seconds"
    print(markdown(summary, "{:.3f}", title))


def markdown(frame: pd.DataFrame, number: str, title: str) -> str:
    """A markdown table of ``frame`` (index first), numbers formatted with ``number``."""
    head = [str(frame.index.name or ""), *map(str, frame.columns)]
    lines = [f"\n{title}\n", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, row in frame.iterrows():
        cells = ["" if pd.isna(v) else number.format(v) for v in row]
        lines.append("| " + " | ".join([str(key), *cells]) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
