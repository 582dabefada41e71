"""Making and changing maps: ``build``, ``ingest`` and ``update``."""

from __future__ import annotations

import shutil
from pathlib import Path

import click

from cliffmap.cli._common import (
    MapFile,
    note,
    on_interrupt,
    output_path,
    parse_bounds,
    read_occupancy,
    user_errors,
)
from cliffmap.cli.options import (
    Reading,
    fraction_option,
    input_options,
    jobs_option,
    method_option,
    occupancy_option,
    output_option,
    quiet_option,
)
from cliffmap.errors import InputError

__all__ = ["build", "ingest", "update"]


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
@click.option(
    "--pool-radius",
    type=float,
    default=None,
    help="A location's fit also takes, at half weight, the observations out to this "
    "distance [m] (default 1.5 x --radius; --radius with --method paper: no pooling).",
)
@click.option("--bounds", default=None, help="Grid extent x_min,x_max,y_min,y_max [m].")
@click.option(
    "--max-locations",
    type=click.IntRange(min=1),
    default=None,
    help="Most grid locations to allocate; a larger grid is refused before any work "
    "(default 2000000, or CLIFFMAP_MAX_LOCATIONS).",
)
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
    "How each location's mixture is fitted: shrinkage (covariances widened towards the "
    "location's spread where few people were seen; chosen on held-out people) or paper "
    "(Sec. III-A: Silverman window, ridgeline merging).",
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
    reading: Reading,
    step: float,
    radius: float,
    pool_radius: float | None,
    bounds: str | None,
    max_locations: int | None,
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
    from cliffmap.build.checkpoint import checkpoint_dir
    from cliffmap.build.driver import DEFAULT_MIN_OBSERVATIONS
    from cliffmap.build.files import build_from_files, is_tiled
    from cliffmap.map import CliffMap
    from cliffmap.use.describe import occupancy_note, summary_line

    out = output_path(output, inputs)
    if window is not None and resume:
        raise InputError("--resume does not apply to --window builds (they keep no checkpoint)")
    occupancy = read_occupancy(occupancy_yaml)
    if window is None and not is_tiled(inputs, dask=use_dask, scheduler=scheduler, tile=tile):
        on_interrupt(lambda: _resume_hint(checkpoint_dir(out)))
    built = build_from_files(
        inputs,
        reading.fmt,
        reading.explicit,
        reading.given,
        method=method,
        jobs=jobs,
        progress=not quiet,
        tile=tile,
        dask=use_dask,
        scheduler=scheduler,
        checkpoint=checkpoint_dir(out),
        resume=resume,
        window=window,
        utc_offset=utc_offset,
        note=note,
        step=step,
        radius=radius,
        pool_radius=pool_radius,
        bounds=parse_bounds(bounds),
        max_locations=max_locations,
        locations="stations" if at_stations else None,
        min_observations=DEFAULT_MIN_OBSERVATIONS if min_observations is None else min_observations,
        sensor=sensor,
        occupancy=occupancy,
    )
    built.save(out)
    if not isinstance(built, CliffMap):  # the maps of a --window build
        click.echo(f"{out}: {built!r}", err=True)
        return
    shutil.rmtree(checkpoint_dir(out), ignore_errors=True)
    click.echo(f"{out}: {summary_line(built)}", err=True)
    if occupancy is not None:
        click.echo(f"cliffmap: note: {occupancy_note(built)}", err=True)


def _resume_hint(checkpoint: Path) -> str | None:
    """What an interrupted build says of its checkpoint: how to continue, if tiles were kept."""
    tiles = len(list(checkpoint.glob("tile-*.npz")))
    if not tiles:
        return None
    return (
        f"{tiles} finished tiles are kept in {checkpoint}; the same command with --resume "
        "fits only the rest"
    )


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
    reading: Reading,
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
    from cliffmap.io.inputs import moved_clocks_note
    from cliffmap.io.inputs import reader_options as options_for

    explicit = reading.explicit
    store = ingest_files(
        inputs,
        output,
        format=reading.fmt,
        options=[options_for(reading.fmt, p, reading.given, explicit) for p in inputs],
        chunk_rows=chunk_rows,
        cell=cell,
        progress=not quiet,
        reader_options=reading.recorded,
    )
    for path, session in zip(inputs, store.metadata["sessions"], strict=True):
        left_out = {k: v for k, v in session["dropped"].items() if v}
        if left_out:
            note(f"{path}: left out " + ", ".join(f"{v} {k}" for k, v in left_out.items()))
    if moved := moved_clocks_note(inputs, store.metadata["shifts"]):
        note(moved)
    cells = len(store.metadata["cells"])
    click.echo(f"{output}: {len(store)} observations in {cells} cells", err=True)


@click.command()
@click.argument("map_file", type=MapFile())
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@input_options
@fraction_option(
    "--decay", 1.0, "Weight of the map's old statistics (1: all observations alike; <1: forget)."
)
@jobs_option()
@quiet_option
@output_option("Updated map file (.nc).")
@user_errors
def update(
    map_file: str,
    inputs: tuple[str, ...],
    reading: Reading,
    decay: float,
    jobs: int,
    quiet: bool,
    output: str,
) -> None:
    """Fold the observations of INPUTS into MAP_FILE without refitting (cliffmap.use.online)."""
    from cliffmap.io.maps.netcdf import load
    from cliffmap.use.describe import summary_line
    from cliffmap.use.online import update_details

    out = output_path(output, inputs)  # MAP_FILE itself may be replaced (atomically)
    old = load(map_file)
    observations = reading.read(inputs)
    result = update_details(old, observations, decay=decay, jobs=jobs, progress=not quiet)
    result.map.save(out)
    click.echo(
        f"{out}: {summary_line(result.map)}; {result.n_new_components} components added, "
        f"{result.n_removed_components} removed",
        err=True,
    )
