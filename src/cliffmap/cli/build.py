"""Making and changing maps: ``build``, ``ingest`` and ``update``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import click

from cliffmap.cli._common import MapFile, output_path, parse_bounds, user_errors
from cliffmap.cli.inputs import (
    note_moved_clocks,
    parse_reader_options,
    read_inputs,
    reader_options_for,
)
from cliffmap.cli.options import (
    input_options,
    jobs_option,
    method_option,
    occupancy_option,
    output_option,
    quiet_option,
)
from cliffmap.errors import InputError

__all__ = ["build", "checkpoint_dir", "ingest", "update"]


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())  # a ROS2 bag is a folder
@input_options
@click.option("--step", type=float, default=0.5, show_default=True, help="Grid spacing [m].")
@click.option(
    "--radius",
    type=float,
    default=0.5,
    show_default=True,
    help="Observations within this distance [m] belong to a location.",
)
@click.option("--bounds", default=None, help="Grid extent x_min,x_max,y_min,y_max [m].")
@click.option(
    "--at-stations",
    is_flag=True,
    help="One location per measurement station (its mean position) instead of a grid.",
)
@click.option(
    "--min-observations",
    type=click.IntRange(min=0),
    default=None,
    help="Fewest moving observations to fit a location (default 10).",
)
@method_option(
    "How each location's mixture is fitted: cv (covariance prior chosen by "
    "cross-validation over tracks) or paper (Sec. III-A: Silverman window, ridgeline merging).",
)
@click.option(
    "--sensor",
    type=click.Choice(["fixed", "stations"]),
    default=None,
    help="Observation-time model for p and q (default: from the input format).",
)
@jobs_option("Parallel processes (-1: all cores).")
@quiet_option
@click.option(
    "--resume",
    is_flag=True,
    help="Continue an interrupted build of the same inputs and options from its checkpoint.",
)
@click.option(
    "--window",
    type=click.FloatRange(0, 86400, min_open=True),
    default=None,
    help="Time-of-day maps: one map per clock window of this many seconds, in one file.",
)
@click.option(
    "--utc-offset",
    type=float,
    default=0.0,
    show_default=True,
    help="With --window: seconds added to the input's time before taking the time of day "
    "(local time from Unix epoch times, e.g. 32400 for Osaka).",
)
@occupancy_option
@click.option("--dask", "use_dask", is_flag=True, help="Fit tiles on a local Dask cluster.")
@click.option(
    "--scheduler", default=None, metavar="ADDRESS", help="Fit tiles on this Dask cluster."
)
@click.option(
    "--tile",
    type=click.IntRange(min=1),
    default=None,
    help="Grid nodes per side of a tile with --dask or an observation store (default 32).",
)
@output_option("Map file (.nc).")
@user_errors
def build(
    inputs: tuple[str, ...],
    fmt: str,
    frame_rate: float | None,
    no_dequantize: bool,
    seed: int,
    reader_options: tuple[str, ...],
    step: float,
    radius: float,
    bounds: str | None,
    at_stations: bool,
    min_observations: int | None,
    method: str,
    sensor: str | None,
    jobs: int,
    quiet: bool,
    resume: bool,
    window: float | None,
    utc_offset: float,
    occupancy_yaml: str | None,
    use_dask: bool,
    scheduler: str | None,
    tile: int | None,
    output: str,
) -> None:
    """Build a CLiFF-map from observation files INPUTS and save it as netCDF.

    Finished tiles of locations are kept in a hidden folder beside the output
    (.MAP.nc.checkpoint) until the map is written; after an interruption,
    the same command with --resume fits only what is left.  With --window,
    one map per window of the clock is written (cliffmap.use.temporal), without
    checkpoints.

    INPUTS may instead be one observation store (`cliffmap ingest`): the map
    is then built tile by tile in bounded memory, with --jobs processes, or
    on Dask with --dask (a local cluster of --jobs workers) or --scheduler.
    The map is the same as from the files in memory.
    """
    from cliffmap.build.driver import DEFAULT_MIN_OBSERVATIONS, build_map
    from cliffmap.cli.maps import occupancy_note, read_occupancy, summary_line

    out = output_path(output)
    if window is not None and resume:
        raise InputError("--resume does not apply to --window builds (they keep no checkpoint)")
    occupancy = read_occupancy(occupancy_yaml)
    explicit = parse_reader_options(reader_options)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    options = {
        "step": step,
        "radius": radius,
        "bounds": parse_bounds(bounds),
        "locations": "stations" if at_stations else None,
        "min_observations": DEFAULT_MIN_OBSERVATIONS
        if min_observations is None
        else min_observations,
        "sensor": sensor,
        "occupancy": occupancy,
    }
    from cliffmap.io.store import is_store

    if any(is_store(p) for p in inputs) or use_dask or scheduler or tile:
        if resume or window is not None:
            raise InputError("--resume and --window are for builds in memory, not a store or Dask")
        run = {"jobs": jobs, "progress": not quiet, "dask": use_dask, "scheduler": scheduler}
        cliffmap, recorded = _build_in_tiles(
            inputs,
            fmt,
            (explicit, common),
            {**options, "fit_params": {"method": method}},
            {**run, "tile": tile},
        )
    else:
        observations = read_inputs(inputs, fmt, explicit, **common)
        if window is not None:
            from cliffmap.use.temporal import TimeOfDayMaps

            maps = TimeOfDayMaps.build(
                observations,
                window,
                utc_offset=utc_offset,
                **options,
                jobs=jobs,
                progress=not quiet,
                method=method,
            )
            maps.save(out)
            click.echo(f"{out}: {maps!r}", err=True)
            return
        cliffmap = build_map(
            observations,
            **options,
            jobs=jobs,
            progress=not quiet,
            checkpoint=checkpoint_dir(out),
            resume=resume,
            method=method,
        )
        recorded = json.dumps({**common, **explicit}, sort_keys=True)
    cliffmap.dataset.attrs["reader_options"] = recorded
    cliffmap.save(out)
    shutil.rmtree(checkpoint_dir(out), ignore_errors=True)
    click.echo(f"{out}: {summary_line(cliffmap)}", err=True)
    if occupancy is not None:
        click.echo(f"cliffmap: note: {occupancy_note(cliffmap)}", err=True)


def _build_in_tiles(
    inputs: tuple[str, ...],
    fmt: str,
    reader: tuple[dict[str, Any], dict[str, Any]],
    options: dict[str, Any],
    run: dict[str, Any],
) -> tuple[Any, str]:
    """``build`` tile by tile (a store, or Dask): the map and the reader options to record.

    ``reader`` are the explicit and common reader options, ``options`` the
    plan's, ``run`` says where the tiles run (``jobs``, ``progress``,
    ``dask``, ``scheduler``, ``tile``).
    """
    import os

    from cliffmap.build.distributed import client_for
    from cliffmap.build.driver import build_tiled, plan_for_store, plan_for_table
    from cliffmap.build.tiles import DEFAULT_TILE, TableSource
    from cliffmap.io.store import ObservationStore, is_store
    from cliffmap.observations import validate

    explicit, common = reader
    if is_store(inputs[0]) and len(inputs) == 1:
        defaults = {"frame_rate": None, "dequantize": True, "random_state": 0}
        if explicit or common != defaults or fmt != "auto":
            raise InputError("reader options were fixed at ingest; give none with a store")
        source: Any = ObservationStore.open(inputs[0])
        plan = plan_for_store(source, **options)
        recorded = str(source.metadata.get("reader_options", "{}"))
    elif any(is_store(p) for p in inputs):
        raise InputError("an observation store must be the only input")
    else:
        observations = validate(read_inputs(inputs, fmt, explicit, **common))
        plan = plan_for_table(observations, **options)
        source = TableSource(observations)
        recorded = json.dumps({**common, **explicit}, sort_keys=True)
    size, progress = run["tile"] or DEFAULT_TILE, run["progress"]
    if not (run["dask"] or run["scheduler"]):
        return build_tiled(plan, source, tile=size, jobs=run["jobs"], progress=progress), recorded
    workers = (os.cpu_count() or 1) if run["jobs"] == -1 else run["jobs"]
    with client_for(run["scheduler"], workers) as client:
        return build_tiled(plan, source, tile=size, progress=progress, client=client), recorded


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@input_options
@click.option(
    "--chunk-rows",
    type=click.IntRange(min=1),
    default=1_000_000,
    show_default=True,
    help="Lines read at a time from ATC and THÖR files (others are read one file at a time).",
)
@click.option(
    "--cell",
    type=click.FloatRange(min=0, min_open=True),
    default=10.0,
    show_default=True,
    help="Side of the store's square spatial partitions [m].",
)
@quiet_option
@output_option("Store folder.")
@user_errors
def ingest(
    inputs: tuple[str, ...],
    fmt: str,
    frame_rate: float | None,
    no_dequantize: bool,
    seed: int,
    reader_options: tuple[str, ...],
    chunk_rows: int,
    cell: float,
    quiet: bool,
    output: str,
) -> None:
    """Convert observation files INPUTS to an observation store (partitioned Parquet).

    Memory stays bounded by --chunk-rows (or by the largest file, for formats
    whose velocities come from differencing tracks).  `cliffmap build STORE`
    then builds the map the files would give, tile by tile.
    """
    from cliffmap.io.ingest import ingest as ingest_files

    explicit = parse_reader_options(reader_options)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    store = ingest_files(
        inputs,
        output,
        format=fmt,
        options=[reader_options_for(fmt, p, common, explicit) for p in inputs],
        chunk_rows=chunk_rows,
        cell=cell,
        progress=not quiet,
        reader_options=json.dumps({**common, **explicit}, sort_keys=True),
    )
    for path, session in zip(inputs, store.metadata["sessions"], strict=True):
        left_out = {k: v for k, v in session["dropped"].items() if v}
        if left_out:
            what = ", ".join(f"{v} {k}" for k, v in left_out.items())
            click.echo(f"cliffmap: note: {path}: left out {what}", err=True)
    note_moved_clocks(inputs, store.metadata["shifts"])
    cells = len(store.metadata["cells"])
    click.echo(f"{output}: {len(store)} observations in {cells} cells", err=True)


@click.command()
@click.argument("map_file", type=MapFile())
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@input_options
@click.option(
    "--decay",
    type=click.FloatRange(0, 1),
    default=1.0,
    show_default=True,
    help="Weight of the map's old statistics (1: all observations alike; <1: forget).",
)
@jobs_option()
@output_option("Updated map file (.nc).")
@user_errors
def update(
    map_file: str,
    inputs: tuple[str, ...],
    fmt: str,
    frame_rate: float | None,
    no_dequantize: bool,
    seed: int,
    reader_options: tuple[str, ...],
    decay: float,
    jobs: int,
    output: str,
) -> None:
    """Fold the observations of INPUTS into MAP_FILE without refitting (cliffmap.use.online)."""
    from cliffmap.cli.maps import summary_line
    from cliffmap.io.maps.netcdf import load
    from cliffmap.use.online import update_details

    out = output_path(output)
    old = load(map_file)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    observations = read_inputs(inputs, fmt, parse_reader_options(reader_options), **common)
    result = update_details(old, observations, decay=decay, jobs=jobs)
    result.map.save(out)
    click.echo(
        f"{out}: {summary_line(result.map)}; {result.n_new_components} components added, "
        f"{result.n_removed_components} removed",
        err=True,
    )


def checkpoint_dir(output: Path) -> Path:
    """The hidden checkpoint folder of a build writing ``output``."""
    return output.parent / f".{output.name}.checkpoint"
