"""``cliffmap.predict`` against CLiFF-LHMP's published code, with its parameters and protocol.

    python benchmarks/parity_lhmp.py [DATA_DIR] [--cache DIR] [--seeds N]
                                     [--published DIR] [--csv OUT]

The published code is ``test-bai-cpu/CLiFF-LHMP`` (``main.py``,
``trajectory_predictor.py``, ``evaluation.py``); its protocol, which this
script reproduces around our :func:`cliffmap.use.predict.predict`:

* **Persons**: every person id of the track file, its rows in time order.  A
  person is kept when it has more than ``8 + 1`` rows, its track goes on for
  at least Δt after row 8, and it is never idle: every two rows 10 apart are
  at least 1 m apart (``check_human_traj_data``).
* **Start**: row 8 (the 9th detection), its time and position; the velocity
  from rows 0–7, Gaussian weights by age in samples, σ = 1.5 samples
  (``_calculate_current_motion``).  Our ``history`` is 8.5 sampling periods and
  ``history_sigma`` 1.5 of them, so that the same rows and weights are used.
* **Horizon**: per person ``min(floor(t_last - t_8), H)`` s with H = 12 s on
  THÖR and 50 s on ATC (``set_planning_horizon``), in steps of Δt = 0.4 s
  (THÖR) and 1 s (ATC); 20 rollouts; β = 1; sampling radius 0.5 m (THÖR) and
  1 m (ATC), compared with the *squared* distance, i.e. a radius of √0.5 m and
  1 m.
* **Scores**: at step k the error of every rollout still running against the
  truth interpolated linearly in time; per person the mean over those
  rollouts of the ADE (mean error of steps 1..k) and of the FDE (error at k)
  (``evaluate_ADE_FDE_result``), then the mean over the persons with a
  rollout at k.

Maps: the one CLiFF-LHMP ships (*reference*) and ours (*ours*):
:func:`cliffmap.build_map` on the whole THÖR run (0.5 m grid and radius) or on
every ATC ``*_train.csv`` hour (1 m), written with
:func:`cliffmap.io.maps.csv.write_csv` and read back, the same file given to
both codes.  The tracks: the THÖR runs as shipped; the ATC day's
``*_test.csv`` hours (1 Hz), also written in CLiFF-LHMP's ATC layout
(``atc_tracks_lhmp.csv``: ms, mm) for its code.

Every variant is run with seeds ``0..N-1`` and the figures averaged over
seeds.  ``published`` is our code set to the published behaviour; each
``+ ...`` row changes one thing towards our default; ``ours`` is our default.
``--published DIR`` reads the published code's result files (its
``evaluate_ADE_FDE_result`` CSV, one per seed: ``{data}_{map}_s{seed}.csv``,
and ``{data}_cv.csv``) and adds them as rows ``CLiFF-LHMP code``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

import cliffmap
from cliffmap.io.maps.csv import read_csv, write_csv
from cliffmap.observations import concatenate
from cliffmap.use.predict import displacement_errors, predict, truth_at

N_OBSERVED = 8
"""``observed_tracklet_length``: rows of history before the start row."""
IDLE_ROWS, IDLE_METRES = 10, 1.0
"""``check_human_traj_data``: rows apart, and the least distance between them."""


@dataclass(frozen=True)
class Setting:
    """One data set as ``main_thor1`` / ``main_thor3`` / ``main_atc`` sets it."""

    name: str
    time_step: float
    radius: float
    max_horizon: float
    horizons: tuple[float, ...]


THOR = (1.2, 4.8, 8.0, 12.0)
SETTINGS = {
    "thor1": Setting("thor1", 0.4, 0.5, 12.0, THOR),
    "thor3": Setting("thor3", 0.4, 0.5, 12.0, THOR),
    "atc": Setting("atc", 1.0, 1.0, 50.0, (4.0, 12.0, 20.0, 50.0)),
}
PUBLISHED = {
    "include_last": False,
    "heading": "angles",
    "choose": "first",
    "outside": "stop",
    "squared_radius": True,
    "draw": "all",
}
"""The published code's behaviour, in our keywords."""
DIFFERENCES = {
    "+ last detection's velocity in the history": {"include_last": True},
    "+ heading from the mean velocity": {"heading": "velocity"},
    "+ radius a distance": {"squared_radius": False},
    "+ ties to the nearest location": {"choose": "best"},
    "+ flows only (the background not drawn)": {"draw": "sample"},
}
"""Our deliberate differences, each on its own (``cliffmap.use.predict`` docstring)."""
OURS = {key: value for change in DIFFERENCES.values() for key, value in change.items()}
"""Our default: the five differences; off the map the rollout stops, as published."""
NOT_DEFAULT = {"+ off the map: keep the heading (not the default)": {"outside": "constant"}}
"""Measured and rejected: the earlier default."""


def person_rows(tracks: pd.DataFrame, time_step: float) -> pd.DataFrame:
    """The persons the published code predicts, each one's rows in time order."""
    frame = tracks.sort_values(["track_id", "time"], kind="stable")
    kept = [key for key, rows in frame.groupby("track_id", sort=False) if _kept(rows, time_step)]
    return frame[frame["track_id"].isin(kept)]


def _kept(rows: pd.DataFrame, time_step: float) -> bool:
    """``check_human_traj_data``: long enough, and never idle."""
    t = rows["time"].to_numpy()
    if t.size <= N_OBSERVED + 1 or t[-1] - t[N_OBSERVED] < time_step:
        return False
    xy = rows[["x", "y"]].to_numpy()
    return not np.any(np.hypot(*(xy[IDLE_ROWS:] - xy[:-IDLE_ROWS]).T) < IDLE_METRES)


def history_and_future(persons: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Rows 0..8 of each person (predicted from row 8) and rows 9.. (the truth)."""
    rank = persons.groupby("track_id", sort=False).cumcount().to_numpy()
    return persons[rank <= N_OBSERVED], persons[rank > N_OBSERVED]


def capped_truth(history, future, rollouts, setting: Setting) -> np.ndarray:
    """Truth at the predicted times, NaN after ``min(floor(t_last - t_8), H)`` s."""
    start = history.groupby("track_id", sort=True).tail(1)
    truth = truth_at(future, start, rollouts.time)
    last = future.groupby("track_id", sort=True)["time"].max().to_numpy()
    span = np.minimum(np.floor(last - start["time"].to_numpy()), setting.max_horizon)
    k_max = np.floor(span / setting.time_step + 1e-9)
    beyond = np.arange(rollouts.time.shape[1])[None, :] > k_max[:, None]
    truth[beyond] = np.nan
    return truth


def predicted(flow_map, history, setting: Setting, config: dict, seed: int, period: float):
    """Rollouts of one configuration from row 8 of each person (constant velocity: no map)."""
    radius = np.sqrt(setting.radius) if config["squared_radius"] else setting.radius
    options: dict = {"time_step": setting.time_step}
    if flow_map is not None:
        options.update(radius=radius, choose=config["choose"], outside=config["outside"],
                       speed=config.get("speed", "history"), draw=config.get("draw", "sample"),
                       random_state=seed)  # fmt: skip
    return predict(
        flow_map,
        history,
        setting.max_horizon,
        predictor="cliff" if flow_map is not None else "cv",
        history=(N_OBSERVED + 0.5) * period,
        history_sigma=1.5 * period,
        heading=config["heading"],
        include_last=config["include_last"],
        **options,
    )


def score(flow_map, persons, setting: Setting, config: dict, seed: int, period: float):
    """ADE/FDE per horizon of one configuration, published protocol."""
    history, future = history_and_future(persons)
    rollouts = predicted(flow_map, history, setting, config, seed, period)
    truth = capped_truth(history, future, rollouts, setting)
    return displacement_errors(rollouts, truth, np.array(setting.horizons), setting.time_step)


def _seed_mean(tables: list[pd.DataFrame]) -> pd.DataFrame:
    both = pd.concat(tables)
    return both.groupby("horizon", as_index=False).agg(
        tracks=("tracks", "mean"), ADE=("ADE", "mean"), FDE=("FDE", "mean")
    )


def published_results(folder: Path, stem: str, horizons) -> pd.DataFrame | None:
    """The published code's result files, averaged as its protocol does, then over seeds."""
    files = sorted(folder.glob(f"{stem}.csv")) + sorted(folder.glob(f"{stem}_s*.csv"))
    if not files:
        return None
    tables = []
    for path in files:
        rows = pd.read_csv(path)
        rows = rows[np.isin(rows["predict_horizon"].round(1), np.round(horizons, 1))]
        tables.append(
            rows.groupby("predict_horizon", as_index=False)
            .agg(
                tracks=("person_id", "nunique"), ADE=("ADE_mean", "mean"), FDE=("FDE_mean", "mean")
            )
            .rename(columns={"predict_horizon": "horizon"})
        )
    return _seed_mean(tables)


def load(data: Path, cache: Path, name: str):
    """Tracks, sampling period and the two maps of one data set."""
    root = data / "thor-cliff-lhmp"
    if name == "atc":
        split = data / "atc-20121024-1hz" / "split_data_random"
        hours = sorted(split.glob("*_test.csv"))
        test = concatenate([cliffmap.read(p, format="atc") for p in hours])
        _write_lhmp_atc(test, cache / "atc_tracks_lhmp.csv")
        train = [cliffmap.read(p, format="atc") for p in sorted(split.glob("*_train.csv"))]
        reference, tracks, built_from, step = "atc-20121024-cliff.csv", test, train, 1.0
    else:
        run = {"thor1": "thor1_exp-1-run-2.csv", "thor3": "thor3_exp-3-run-2.csv"}[name]
        tracks = cliffmap.read(root / "trajectories" / run, format="thor")
        reference, built_from, step = f"{name}_cliff.csv", [tracks], 0.5
    ours = cache / f"{name}_ours.csv"
    if not ours.is_file():
        built = cliffmap.build_map(concatenate(built_from), step=step, radius=step, jobs=1,
                                   progress=False)  # fmt: skip
        write_csv(built, ours)
    maps = {
        "reference": read_csv(root / "reference_cliffmaps" / reference, invalid="drop"),
        "ours": read_csv(ours, invalid="drop"),
    }
    period = float(tracks.groupby("track_id")["time"].diff().median())
    return tracks, period, maps


def _write_lhmp_atc(tracks: pd.DataFrame, path: Path) -> None:
    """CLiFF-LHMP's ATC layout: time, id, x, y, z [mm], speed [mm/s], motion angle, facing angle."""
    if path.is_file():
        return
    angle = np.angle(np.exp(1j * tracks["theta"].to_numpy()))  # (-π, π], as ATC gives it
    pd.DataFrame(
        {
            "time": tracks["time"].to_numpy(),
            "id": tracks["track_id"].to_numpy(),
            "x": tracks["x"].to_numpy() * 1000,
            "y": tracks["y"].to_numpy() * 1000,
            "z": 0.0,
            "speed": tracks["speed"].to_numpy() * 1000,
            "angle": angle,
            "facing": angle,
        }
    ).to_csv(path, header=False, index=False)


def run_setting(data, cache, name, seeds, published: Path | None) -> pd.DataFrame:
    setting = SETTINGS[name]
    tracks, period, maps = load(data, cache, name)
    persons = person_rows(tracks, setting.time_step)
    rows = []

    def add(map_name: str, variant: str, table: pd.DataFrame | None) -> None:
        if table is not None:
            rows.append(table.assign(data=name, map=map_name, variant=variant))

    cv = score(None, persons, setting, PUBLISHED, 0, period)
    add("-", "constant velocity (published start)", cv)
    add("-", "constant velocity (our start)", score(None, persons, setting, OURS, 0, period))
    if published is not None:
        add(
            "-",
            "CLiFF-LHMP code, constant velocity",
            published_results(published, f"{name}_cv", setting.horizons),
        )
    configs = {"published": PUBLISHED}
    configs |= {label: PUBLISHED | change for label, change in (DIFFERENCES | NOT_DEFAULT).items()}
    configs["ours (default: the five)"] = PUBLISHED | OURS
    for map_name, flow_map in maps.items():
        if published is not None:
            add(map_name, "CLiFF-LHMP code",
                published_results(published, f"{name}_{map_name}", setting.horizons))  # fmt: skip
        for label, config in configs.items():
            tables = [score(flow_map, persons, setting, config, s, period) for s in range(seeds)]
            add(map_name, label, _seed_mean(tables))
    return pd.concat(rows, ignore_index=True)


def markdown(table: pd.DataFrame) -> str:
    """One row per (data, map, variant), ``ADE / FDE (persons)`` per horizon."""
    table = table.assign(
        cell=[
            f"{a:.3f} / {f:.3f} ({t:.0f})"
            for a, f, t in zip(table["ADE"], table["FDE"], table["tracks"], strict=True)
        ]
    )
    lines = []
    for name, part in table.groupby("data", sort=False):
        wide = part.pivot_table(index=["map", "variant"], columns="horizon", values="cell",
                                aggfunc="first", sort=False)  # fmt: skip
        head = ["map", "variant", *(f"{h:g} s" for h in wide.columns)]
        lines += [f"\n**{name}** (ADE / FDE m, persons)\n", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]  # fmt: skip
        lines += ["| " + " | ".join([*key, *row]) + " |" for key, row in
                  zip(wide.index, wide.to_numpy().tolist(), strict=True)]  # fmt: skip
    return "\n".join(lines)


PAIRS = {
    "constant velocity": ("-", "CLiFF-LHMP code, constant velocity",
                          "constant velocity (published start)"),
    "shipped": ("reference", "CLiFF-LHMP code", "published"),
    "ours": ("ours", "CLiFF-LHMP code", "published"),
}  # fmt: skip
"""Parity rows: map shown, (map, the published code's row, ours set to the published behaviour)."""


def parity_markdown(table: pd.DataFrame) -> str:
    """Per data set, map and horizon: the published code's figures, ours, and their ratios."""
    lines = [
        "| data | map | horizon | CLiFF-LHMP code | ours, published behaviour | ratio ADE / FDE |",
        "|---|---|---|---|---|---|",
    ]
    for name, part in table.groupby("data", sort=False):
        for shown, (map_name, theirs, ours) in PAIRS.items():
            rows = part[part["map"] == map_name].set_index(["variant", "horizon"])
            if theirs not in rows.index.get_level_values(0):
                continue
            for h in sorted(rows.loc[theirs].index):
                a, b = rows.loc[(theirs, h)], rows.loc[(ours, h)]
                lines.append(
                    f"| {name} | {shown} | {h:g} s "
                    f"| {a['ADE']:.3f} / {a['FDE']:.3f} ({a['tracks']:.0f}) "
                    f"| {b['ADE']:.3f} / {b['FDE']:.3f} ({b['tracks']:.0f}) "
                    f"| {b['ADE'] / a['ADE']:.3f} / {b['FDE'] / a['FDE']:.3f} |"
                )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "data"
    parser.add_argument("data", nargs="?", type=Path, default=default)
    parser.add_argument(
        "--cache",
        type=Path,
        default=Path("parity-cache"),
        help="Where our maps and the ATC tracks in CLiFF-LHMP's layout go.",
    )
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument(
        "--published", type=Path, default=None, help="Folder of the published code's result files."
    )
    parser.add_argument("--only", choices=sorted(SETTINGS), action="append")
    parser.add_argument("--csv", type=Path, default=None)  # fmt: skip
    parser.add_argument("--tables", type=Path, nargs="+", default=None,
                        help="Print the tables of --csv files instead of running.")  # fmt: skip
    args = parser.parse_args(argv)
    if args.tables:
        files = [pd.read_csv(p, keep_default_na=False, na_values=[""]) for p in args.tables]
        table = pd.concat(files, ignore_index=True)
        print(parity_markdown(table), markdown(table), sep="\n")
        return 0
    started = time.perf_counter()
    args.cache.mkdir(parents=True, exist_ok=True)
    names = args.only or list(SETTINGS)
    table = pd.concat([run_setting(args.data, args.cache, n, args.seeds, args.published)
                       for n in names], ignore_index=True)  # fmt: skip
    if args.csv:
        table.to_csv(args.csv, index=False)
    print(parity_markdown(table), markdown(table), sep="\n")
    print(f"\n{time.perf_counter() - started:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
