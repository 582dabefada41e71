"""The ``cliffmap`` command line: a thin layer over the library.

Every user error (bad file, bad value, bad option) is one line on stderr,
``cliffmap: error: <file>, row <r>, column <c>: <what>``, and exit status 2;
no output file is written then (all writers are atomic).
"""

from __future__ import annotations

import functools
import inspect
import json
import os
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
import numpy as np

from cliffmap._version import __version__
from cliffmap.errors import InputError
from cliffmap.io import FORMAT_NAMES

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["main"]

MAP_EXPORTS = ("xml", "csv", "html")
FIGURE_TYPES = ("png", "pdf", "svg", "jpg", "jpeg", "eps", "tif", "tiff", "webp")
JOBS = click.IntRange(min=-1)  # -1 = all cores; 0 is refused in _jobs
LAYERS = ("modes", "motion", "trust", "observations", "location")


class _MapFile(click.Path):
    """A map file argument that must exist: checked before any heavy import, so that a
    mistyped name is a quick one-line error."""

    def __init__(self) -> None:
        super().__init__(dir_okay=False)

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        if not Path(value).is_file():
            self.fail(f"{value}: no such map file", param, ctx)
        return super().convert(value, param, ctx)


def _fail(message: str) -> None:
    click.echo(f"cliffmap: error: {message}", err=True)
    sys.exit(2)


def _interrupted() -> None:
    click.echo("cliffmap: interrupted; no output written", err=True)
    sys.exit(130)


def _quiet_exit_on_closed_pipe() -> None:
    """Leave without a message when stdout's reader has gone (Python docs, "Note on SIGPIPE")."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    sys.exit(141)  # 128 + SIGPIPE, as a program killed by it


def _from_interrupt(exc: BaseException) -> bool:
    """Whether Ctrl-C caused ``exc``: inside a compiled (Numba) loop it surfaces as a
    chain of ``SystemError``s ending in the ``KeyboardInterrupt``."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, KeyboardInterrupt):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def _user_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Turn library errors a user caused into one line and exit status 2."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except InputError as exc:
            _fail(str(exc))
        except BrokenPipeError:  # `cliffmap info map.nc | head`: the reader stopped reading
            _quiet_exit_on_closed_pipe()
        except OSError as exc:  # a file the user named cannot be read or written
            where = f"{exc.filename}: " if exc.filename else ""
            _fail(f"{where}{exc.strerror or exc}")
        except KeyboardInterrupt:
            _interrupted()
        except SystemError as exc:
            if _from_interrupt(exc):
                _interrupted()
            raise
        return None

    return wrapper


def _output_path(path: str) -> Path:
    """Check, before any work, that an output file can be created there."""
    out = Path(path)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError("output directory does not exist", parent)
    if out.is_dir():
        raise InputError("output path is a directory", out)
    return out


def _figure_path(path: str) -> Path:
    """An output path for a figure: checked like any output, of a type matplotlib writes.

    Also selects matplotlib's file-only backend (no display is needed or used).
    """
    import matplotlib

    matplotlib.use("Agg")
    out = _output_path(path)
    if out.suffix.lower().lstrip(".") not in FIGURE_TYPES:
        raise InputError(f"figure type must be one of {', '.join(FIGURE_TYPES)}", out)
    return out


def _numbers(text: str) -> tuple[float, ...]:
    """The comma-separated numbers of an option's value (none if one is not a number)."""
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        return ()


def _parse_bounds(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    values = _numbers(text)
    if len(values) != 4:
        raise InputError(f"--bounds must be x_min,x_max,y_min,y_max in metres, got {text!r}")
    return values  # type: ignore[return-value]


def _location_index(cliffmap: Any, location: int | None, at: str | None) -> int:
    """The location ``--location`` or ``--at`` names (default the busiest), which has a mixture."""
    if location is not None and at is not None:
        raise InputError("give --location or --at, not both")
    n_components = cliffmap.dataset["n_components"].to_numpy()
    if at is not None:
        point = _numbers(at)
        if len(point) != 2:
            raise InputError(f"--at must be X,Y in metres, got {at!r}")
        index = int(np.ravel(cliffmap.nearest(*point))[0])
    elif location is None:
        index = int(np.argmax(cliffmap.dataset["n_moving"].to_numpy()))
    else:
        index = location
    if not 0 <= index < cliffmap.n_locations:
        raise InputError(f"--location must be in 0..{cliffmap.n_locations - 1}")
    if n_components[index] == 0:
        fitted = np.flatnonzero(n_components > 0)
        if fitted.size == 0:
            raise InputError("no location of this map has a fitted distribution")
        near = fitted[np.argmin(np.hypot(cliffmap.x[fitted] - cliffmap.x[index],
                                         cliffmap.y[fitted] - cliffmap.y[index]))]  # fmt: skip
        moving = int(cliffmap.dataset["n_moving"].to_numpy()[index])
        raise InputError(
            f"location {index} at ({cliffmap.x[index]:g}, {cliffmap.y[index]:g}) has no fitted "
            f"distribution ({moving} moving observations); the nearest that has one is "
            f"{near} at ({cliffmap.x[near]:g}, {cliffmap.y[near]:g})"
        )
    return index


def _parse_reader_options(pairs: tuple[str, ...]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs of ``--option``; numbers become floats."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise InputError(f"--option must be KEY=VALUE, got {pair!r}")
        try:
            options[key.strip().replace("-", "_")] = float(value)
        except ValueError:
            options[key.strip().replace("-", "_")] = value
    return options


def _reader_options(fmt: str, path: str, given: dict[str, Any], explicit: dict[str, Any]) -> dict:
    """The options for the reader of ``fmt`` (or of the detected format).

    ``given`` are the common command-line options, passed where the reader
    takes them; ``explicit`` are the user's ``--option KEY=VALUE``, which must
    all be known to the reader.
    """
    from cliffmap.io import FORMATS, detect_format

    name = detect_format(path) if fmt == "auto" else fmt
    accepted = inspect.signature(FORMATS[name]).parameters
    unknown = sorted(set(explicit) - set(accepted))
    if unknown:
        known = ", ".join(p for p in accepted if p != "path") or "none"
        raise InputError(f"the {name} reader has no option {', '.join(unknown)} (options: {known})")
    if given.get("frame_rate") is not None and "frame_rate" not in accepted:
        raise InputError(
            f"--frame-rate does not apply to the {name} format (its times are seconds)"
        )
    options = {k: v for k, v in given.items() if v is not None and k in accepted}
    options.update(explicit)
    return options


def read_inputs(
    paths: tuple[str, ...], fmt: str, explicit: dict[str, Any] | None = None, **given: Any
) -> pd.DataFrame:
    """Read and concatenate every input file (sessions joined by ``concatenate``).

    Files with Unix epoch times keep them; a note on stderr names the files
    whose clock was moved to follow the inputs before them.
    """
    from cliffmap.io import read
    from cliffmap.observations import concatenate

    explicit = explicit or {}
    frames = [read(p, format=fmt, **_reader_options(fmt, p, given, explicit)) for p in paths]
    for path, frame in zip(paths, frames, strict=True):
        left_out = {k: v for k, v in frame.attrs.get("dropped", {}).items() if v}
        if left_out:
            what = ", ".join(f"{v} {k}" for k, v in left_out.items())
            click.echo(f"cliffmap: note: {path}: left out {what}", err=True)
    observations = concatenate(frames)
    if len(frames) > 1:
        _note_moved_clocks(paths, observations.attrs["shifts"])
    return observations


def _note_moved_clocks(paths: Sequence[str], shifts: Sequence[float]) -> None:
    """One line on stderr naming the inputs whose times were shifted, if any.

    Parameters
    ----------
    paths : sequence of str
        The input files, in order.
    shifts : sequence of float
        The shift of each file's times, s
        (:func:`cliffmap.observations.session_shifts`).
    """
    moved = [str(p) for p, shift in zip(paths, shifts, strict=True) if shift]
    if moved:
        click.echo(
            f"cliffmap: note: {', '.join(moved)}: times are not Unix epoch times; shifted to "
            "follow the other inputs (each starting one period after the latest end before it)",
            err=True,
        )


class _Commands(click.Group):
    """A click group whose usage errors are one line and exit status 2, like ours."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        kwargs["standalone_mode"] = False
        try:
            code = super().main(*args, **kwargs)
        except click.ClickException as exc:
            _fail(exc.format_message().replace("\n", " "))
        except click.Abort:  # an interrupt while click parses, before any command runs
            _interrupted()
        if isinstance(code, int) and code:
            sys.exit(code)
        return code


@click.group(
    cls=_Commands,
    context_settings={"help_option_names": ["-h", "--help"]},
    invoke_without_command=True,
)
@click.version_option(__version__, prog_name="cliffmap")
@click.pass_context
def cli(ctx: click.Context) -> None:
    """CLiFF-map: probabilistic flow maps from people tracks and wind measurements.

    Build a map from observations, inspect it, draw it, export it.  Run
    `cliffmap demo` for a first map from the bundled example.
    """
    if ctx.invoked_subcommand is None:
        click.echo(ctx.get_help())


def _input_options(command: Callable[..., Any]) -> Callable[..., Any]:
    for option in reversed(
        [
            click.option(
                "--format",
                "fmt",
                type=click.Choice(sorted(FORMAT_NAMES)),
                default="auto",
                show_default=True,
                help="Input format.",
            ),
            click.option(
                "--frame-rate",
                type=click.FloatRange(min=0, min_open=True),
                default=None,
                help="Frames per second for frame-indexed formats (Edinburgh: 9).",
            ),
            click.option(
                "--no-dequantize",
                is_flag=True,
                help="Do not dither whole-pixel positions before differencing.",
            ),
            click.option(
                "--seed",
                type=int,
                default=0,
                show_default=True,
                help="Seed of the dithering of whole-pixel positions.",
            ),
            click.option(
                "--option",
                "reader_options",
                multiple=True,
                metavar="KEY=VALUE",
                help="Reader option, repeatable: e.g. for --format csv "
                "--option vx=u --option vy=v --option time_unit=ms. The keys: csv: x, y, "
                "t (default t or time), vx, vy, speed, angle, track, delimiter, position_unit, "
                "speed_unit, time_unit, frame_rate, angle_unit, angle_convention, max_speed; "
                "edinburgh: pixel_size, frame_rate, dequantize, random_state, max_speed; "
                "atc, thor, lhmp: max_speed; thor-magni: max_speed, max_gap; eth-ucy: "
                "frame_rate; station: time_unit, resolution, dequantize, random_state; "
                "rosbag: topics, time, velocity, max_speed, max_gap (README, docs/interop.md).",
            ),
        ]
    ):
        command = option(command)
    return command


def _occupancy_option(command: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--occupancy",
        "occupancy_yaml",
        type=click.Path(dir_okay=False),
        default=None,
        metavar="MAP.yaml",
        help="ROS map_server occupancy map: skip locations in walls, use only what is in sight.",
    )(command)


def _window_option(command: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--window",
        default=None,
        metavar="LABEL_OR_INDEX",
        help="Of a time-of-day map file (build --window): the window's map to use, by label "
        "(09:00-10:00), its start (09:00) or index (0, 1, ...).",
    )(command)


def _read_occupancy(path: str | None) -> Any:
    """The occupancy grid of ``--occupancy`` (None without it)."""
    from cliffmap.occupancy import OccupancyGrid

    return None if path is None else OccupancyGrid.from_yaml(path)


def occupancy_note(cliffmap: Any) -> str | None:
    """How many locations an occupancy grid skipped (occupied) or left unknown, or None."""
    from cliffmap.occupancy import OCCUPIED, UNKNOWN

    if "occupancy" not in cliffmap.dataset:
        return None
    state = cliffmap.dataset["occupancy"].to_numpy()
    return (
        f"{int((state == OCCUPIED).sum())} locations in occupied cells skipped, "
        f"{int((state == UNKNOWN).sum())} in unknown cells (treated as free)"
    )


@cli.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())  # a ROS2 bag is a folder
@_input_options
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
@click.option(
    "--method",
    type=click.Choice(["cv", "paper"]),
    default="cv",
    show_default=True,
    help="How each location's mixture is fitted: cv (covariance prior chosen by "
    "cross-validation over tracks) or paper (Sec. III-A: Silverman window, ridgeline merging).",
)
@click.option(
    "--sensor",
    type=click.Choice(["fixed", "stations"]),
    default=None,
    help="Observation-time model for p and q (default: from the input format).",
)
@click.option(
    "--jobs",
    "-j",
    type=JOBS,
    default=1,
    show_default=True,
    help="Parallel processes (-1: all cores).",
)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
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
@_occupancy_option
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
@click.option("-o", "--output", required=True, type=click.Path(), help="Map file (.nc).")
@_user_errors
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

    out = _output_path(output)
    if window is not None and resume:
        raise InputError("--resume does not apply to --window builds (they keep no checkpoint)")
    occupancy = _read_occupancy(occupancy_yaml)
    explicit = _parse_reader_options(reader_options)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    options = {
        "step": step,
        "radius": radius,
        "bounds": _parse_bounds(bounds),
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


@cli.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@_input_options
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
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@click.option("-o", "--output", required=True, type=click.Path(), help="Store folder.")
@_user_errors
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

    explicit = _parse_reader_options(reader_options)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    store = ingest_files(
        inputs,
        output,
        format=fmt,
        options=[_reader_options(fmt, p, common, explicit) for p in inputs],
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
    _note_moved_clocks(inputs, store.metadata["shifts"])
    cells = len(store.metadata["cells"])
    click.echo(f"{output}: {len(store)} observations in {cells} cells", err=True)


def checkpoint_dir(output: Path) -> Path:
    """The hidden checkpoint folder of a build writing ``output``."""
    return output.parent / f".{output.name}.checkpoint"


def summary_line(cliffmap: Any) -> str:
    """One line: locations, fitted locations, components."""
    n = cliffmap.dataset["n_components"].to_numpy()
    fitted = n[n > 0]
    mean = float(fitted.mean()) if fitted.size else 0.0
    return (
        f"{n.size} locations, {fitted.size} with a distribution, "
        f"{mean:.2f} components per fitted location"
    )


def describe(cliffmap: Any) -> dict[str, Any]:
    """The facts `cliffmap info` prints, as a dictionary."""
    ds = cliffmap.dataset
    n = ds["n_components"].to_numpy()
    p = ds["motion_probability"].to_numpy()
    q = ds["observation_ratio"].to_numpy()
    counts = np.bincount(n)
    shape = cliffmap.grid_shape
    step = ds.attrs.get("step")
    step = None if step is None or not np.isfinite(float(step)) else float(step)
    return {
        "locations": int(n.size),
        "grid": "none (explicit locations)" if shape is None else f"{shape[1]} x {shape[0]}",
        "step_m": step,
        "radius_m": ds.attrs.get("radius"),
        "x_range_m": [float(cliffmap.x.min()), float(cliffmap.x.max())],
        "y_range_m": [float(cliffmap.y.min()), float(cliffmap.y.max())],
        "fitted_locations": int((n > 0).sum()),
        "components_per_location": {str(k): int(c) for k, c in enumerate(counts) if c},
        "mean_components_per_fitted_location": float(n[n > 0].mean()) if (n > 0).any() else 0.0,
        "motion_probability_range": [float(np.nanmin(p)), float(np.nanmax(p))],
        "observation_ratio_range": [float(np.nanmin(q)), float(np.nanmax(q))],
        # an observation within the radius of several locations counts at each
        "observations_at_locations": int(ds["n_observations"].to_numpy().clip(0).sum()),
        "sensor": ds.attrs.get("sensor"),
        "total_time_s": ds.attrs.get("total_time"),
        "dequantized": bool(ds.attrs.get("dequantized", 0)),
        "source": ds.attrs.get("source"),
        "format_version": ds.attrs.get("format_version"),
    }


def _short(value: Any) -> str:
    """A fact as `info` prints it: floats to 6 significant digits (0.4, not 0.39999999999999997)."""
    if isinstance(value, float | np.floating):
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_short(v)}" for k, v in value.items()) + "}"
    return str(value)


def describe_windows(maps: Any) -> dict[str, Any]:
    """The facts `cliffmap info` prints of a time-of-day map file, as a dictionary.

    Parameters
    ----------
    maps : cliffmap.use.temporal.TimeOfDayMaps

    Returns
    -------
    dict
        What all windows share (grid, step, ...; :func:`describe`), the
        overall observations and time, and under ``"windows"`` each window's
        index, label, start and the rest of its :func:`describe`.
    """
    per_window = [describe(maps.map_at_index(k)) for k in range(len(maps.window_starts))]
    shared = ("locations", "grid", "step_m", "radius_m", "x_range_m", "y_range_m")
    shared += ("sensor", "dequantized", "source", "format_version")
    return {
        "format": "time-of-day maps",
        "window_s": float(maps.dataset.attrs["window"]),
        "utc_offset_s": float(maps.dataset.attrs["utc_offset"]),
        "time_base": maps.dataset.attrs.get("time_base"),
        **{key: per_window[0][key] for key in shared},
        "observations_at_locations": sum(f["observations_at_locations"] for f in per_window),
        "total_time_s": float(sum(facts["total_time_s"] for facts in per_window)),
        "windows": [
            {
                "index": k,
                "label": label,
                "window_start_s": float(start),
                **{key: v for key, v in facts.items() if key not in shared},
            }
            for k, (label, start, facts) in enumerate(
                zip(maps.labels, maps.window_starts, per_window, strict=True)
            )
        ],
    }


def _window_map(loaded: Any, window: str | None, path: str) -> Any:
    """The one map a command works on: ``loaded`` itself, or its window ``window``.

    Parameters
    ----------
    loaded : CliffMap or TimeOfDayMaps
        What :func:`cliffmap.use.temporal.load_any` read from ``path``.
    window : str or None
        ``--window``: a window's label (``09:00-10:00``), start (``09:00``)
        or index; required for, and only for, a time-of-day file.
    path : str
        The file, for the messages.

    Raises
    ------
    InputError
        No ``--window`` for a time-of-day file, one that names no window
        (both list the windows), or ``--window`` for a single map.
    """
    from cliffmap.use.temporal import TimeOfDayMaps

    if not isinstance(loaded, TimeOfDayMaps):
        if window is not None:
            raise InputError("--window is for time-of-day map files; this file is one map", path)
        return loaded
    labels = loaded.labels
    available = ", ".join(f"{k} ({label})" for k, label in enumerate(labels))
    if window is None:
        raise InputError(
            f"a time-of-day map file of {len(labels)} windows; pick one with --window "
            f"(windows: {available})",
            path,
        )
    index = _window_number(window.strip(), labels, loaded.window_starts)
    if index is None:
        raise InputError(f"no window {window!r} (windows: {available})", path)
    return loaded.map_at_index(index)


def _window_number(text: str, labels: list[str], starts: Any) -> int | None:
    """Index of the window ``text`` names (index, label or start ``H:MM[:SS]``), or None."""
    if text.isascii() and text.isdigit():
        return int(text) if int(text) < len(labels) else None
    if text in labels:
        return labels.index(text)
    parts = text.split(":")
    try:
        values = [float(part) for part in parts]
    except ValueError:
        return None
    if not 2 <= len(values) <= 3:
        return None
    seconds = sum(v * unit for v, unit in zip(values, (3600, 60, 1), strict=False))
    hits = np.flatnonzero(np.isclose(starts, seconds, rtol=0, atol=1e-6))
    return int(hits[0]) if hits.size else None


def _load_map(path: str, window: str | None) -> Any:
    """The map of a map file, or of the ``--window`` of a time-of-day file (:func:`_window_map`)."""
    from cliffmap.use.temporal import load_any

    return _window_map(load_any(path), window, path)


@cli.command()
@click.argument("map_file", type=_MapFile())
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@_input_options
@click.option(
    "--decay",
    type=click.FloatRange(0, 1),
    default=1.0,
    show_default=True,
    help="Weight of the map's old statistics (1: all observations alike; <1: forget).",
)
@click.option("--jobs", "-j", type=JOBS, default=1, show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(), help="Updated map file (.nc).")
@_user_errors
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
    from cliffmap.io.maps.netcdf import load
    from cliffmap.use.online import update_details

    out = _output_path(output)
    old = load(map_file)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    observations = read_inputs(inputs, fmt, _parse_reader_options(reader_options), **common)
    result = update_details(old, observations, decay=decay, jobs=jobs)
    result.map.save(out)
    click.echo(
        f"{out}: {summary_line(result.map)}; {result.n_new_components} components added, "
        f"{result.n_removed_components} removed",
        err=True,
    )


@cli.command()
@click.argument("map_file", type=_MapFile())
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
@_window_option
@_user_errors
def info(map_file: str, as_json: bool, window: str | None) -> None:
    """Describe a map: grid, fitted locations, components per location, p range.

    Of a time-of-day map file: its windows, each with its label and summary
    (or, with --window, that window's map as a map is described).
    """
    from cliffmap.use.temporal import TimeOfDayMaps, load_any

    loaded = load_any(map_file)
    if isinstance(loaded, TimeOfDayMaps) and window is None:
        facts = describe_windows(loaded)
    else:
        facts = describe(_window_map(loaded, window, map_file))
    if as_json:
        click.echo(json.dumps(facts, indent=2, default=lambda v: v.item()))
        return
    for key, value in facts.items():
        if key != "windows" and value is not None:
            click.echo(f"{key.replace('_', ' ')}: {_short(value)}")
    for w in facts.get("windows", []):
        click.echo(
            f"window {w['index']} ({w['label']}): {w['fitted_locations']} locations with a "
            f"distribution, {w['mean_components_per_fitted_location']:.2f} components per "
            f"fitted location, {w['observations_at_locations']} observations at locations, "
            f"total time {w['total_time_s']:g} s"
        )


def _observations_for(map_ds: Any, data: tuple[str, ...], fmt: str | None) -> pd.DataFrame:
    """The observation files the user passed with ``--data``, read as the map's inputs were.

    A map never makes cliffmap open a file: its ``source`` attribute is a name
    for people, not a path to follow.  Without ``--fmt`` the files are read
    with the format and reader options the map recorded.
    """
    if not data:
        raise InputError("this layer draws observations: pass their file with --data FILE")
    if fmt is not None:
        return read_inputs(data, fmt)
    built_with = str(map_ds.attrs.get("input_format") or "auto")
    try:
        options = json.loads(str(map_ds.attrs.get("reader_options", "{}")))
    except json.JSONDecodeError:
        options = None
    if not isinstance(options, dict) or built_with not in FORMAT_NAMES:
        return read_inputs(data, "auto")
    # the reader accepted these when the map was built; pass each where it is taken
    return read_inputs(data, built_with, **options)


@cli.command()
@click.argument("map_file", type=_MapFile())
@click.option(
    "-o", "--output", required=True, type=click.Path(), help="Figure file (.png, .pdf, .svg)."
)
@click.option(
    "--layer",
    type=click.Choice(LAYERS),
    default="modes",
    show_default=True,
    help="What to draw (paper Fig. 10a-c, Fig. 1).",
)
@click.option(
    "--min-weight",
    type=click.FloatRange(0, 1),
    default=0.05,
    show_default=True,
    help="Modes layer: smallest mixing factor drawn.",
)
@click.option(
    "--location",
    "location",
    type=int,
    default=None,
    help="Location layer: index of the location (default: the busiest).",
)
@click.option(
    "--at",
    "at",
    default=None,
    metavar="X,Y",
    help="Location layer: the location nearest to this point, m (instead of --location).",
)
@click.option(
    "--data",
    multiple=True,
    type=click.Path(),  # a ROS2 bag is a folder
    help="Observation file(s) for the observations layer (required) and the location layer "
    "(optional: its data points); read as the map's inputs were unless --format is given.",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(sorted(FORMAT_NAMES)),
    default=None,
    help="Format of --data (default: as built).",
)
@click.option("--dpi", type=click.IntRange(10, 1200), default=150, show_default=True)
@_window_option
@_user_errors
def plot(
    map_file: str,
    output: str,
    layer: str,
    min_weight: float,
    location: int | None,
    at: str | None,
    data: tuple[str, ...],
    fmt: str | None,
    dpi: int,
    window: str | None,
) -> None:
    """Draw a map layer to a figure file."""
    import matplotlib.pyplot as plt

    from cliffmap.grid import Grid, associate
    from cliffmap.occupancy import OccupancyGrid
    from cliffmap.plot import layers as plots

    out = _figure_path(output)
    cliffmap = _load_map(map_file, window)
    walls = OccupancyGrid.from_dataset(cliffmap.dataset)
    if layer == "location":
        index = _location_index(cliffmap, location, at)
        samples = None
        if data:
            obs = _observations_for(cliffmap.dataset, data, fmt)
            here = Grid.points(cliffmap.x[[index]], cliffmap.y[[index]])
            _, idx = associate(
                here,
                obs["x"].to_numpy(),
                obs["y"].to_numpy(),
                float(cliffmap.dataset.attrs.get("radius", np.nan)),
                visible=None if walls is None else walls.line_of_sight,
            )
            moving = obs.iloc[idx]
            moving = moving[moving["speed"] > 0]
            samples = moving[["theta", "speed"]].to_numpy()
        figure = plots.plot_location(cliffmap, index, samples)
    else:
        figure, ax = plt.subplots(figsize=(9, 6.5), layout="constrained")
        if layer == "modes":
            plots.plot_modes(cliffmap, ax, min_weight=min_weight)
        elif layer == "motion":
            plots.plot_motion(cliffmap, ax)
        elif layer == "trust":
            plots.plot_trust(cliffmap, ax)
        else:
            plots.plot_observations(_observations_for(cliffmap.dataset, data, fmt), ax)
        if walls is not None:  # under arrows; over heat maps, which would hide it
            plots.plot_occupancy(walls, ax, zorder=3 if layer in ("motion", "trust") else 0)
    plots.save_figure(figure, out, dpi=dpi)
    click.echo(f"{out}: {layer}", err=True)


@cli.command()
@click.argument("map_file", type=_MapFile())
@click.option(
    "--to",
    "target",
    type=click.Choice(MAP_EXPORTS),
    required=True,
    help="xml: CLiFF-map MATLAB / ROS cliffmap_ros; csv: 11 columns of CLiFF-LHMP; "
    "html: interactive page (needs plotly).",
)
@click.option("-o", "--output", required=True, type=click.Path(), help="Output file.")
@_window_option
@_user_errors
def export(map_file: str, target: str, output: str, window: str | None) -> None:
    """Export a map for other tools (ROS cliffmap_ros XML, CLiFF-LHMP CSV, HTML page)."""
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import html as map_html
    from cliffmap.io.maps import xml as map_xml

    out = _output_path(output)
    cliffmap = _load_map(map_file, window)
    writers = {"xml": map_xml.write_xml, "csv": map_csv.write_csv, "html": map_html.write_html}
    writers[target](cliffmap, out)
    click.echo(f"{out}: {target}", err=True)


@cli.command()
@click.argument("sparse_file", type=_MapFile())
@click.option(
    "--method",
    type=click.Choice(["mc", "nw"]),
    default="mc",
    show_default=True,
    help="Monte Carlo (keeps several flows) or Nadaraya-Watson (averages them).",
)
@click.option(
    "--kernel",
    type=click.FloatRange(min=0, min_open=True),
    default=0.5,
    show_default=True,
    help="Gaussian kernel size sigma [m].",
)
@click.option(
    "--step",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Dense grid spacing [m] (default: the step of the map the sparse one came from).",
)
@click.option(
    "--sparse",
    "spacing",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="First keep only the locations on this sub-grid [m] (the paper: 1 and 4).",
)
@click.option("--bounds", default=None, help="Dense grid extent x_min,x_max,y_min,y_max [m].")
@click.option(
    "--samples",
    type=click.IntRange(min=10),
    default=500,
    show_default=True,
    help="Virtual velocities fitted at each imputed location.",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--jobs", "-j", type=JOBS, default=1, show_default=True)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@_occupancy_option
@click.option("-o", "--output", required=True, type=click.Path(), help="Dense map file (.nc).")
@_user_errors
def impute(
    sparse_file: str,
    method: str,
    kernel: float,
    step: float | None,
    spacing: float | None,
    bounds: str | None,
    samples: int,
    seed: int,
    jobs: int,
    quiet: bool,
    occupancy_yaml: str | None,
    output: str,
) -> None:
    """Rebuild a dense map from a sparse one (paper Sec. III-D), with trust factors."""
    from cliffmap.io.maps.netcdf import load
    from cliffmap.use.impute import impute as impute_map
    from cliffmap.use.impute import sparse_map

    out = _output_path(output)
    occupancy = _read_occupancy(occupancy_yaml)
    sparse = load(sparse_file)
    if spacing is not None:
        sparse = sparse_map(sparse, spacing)
    dense = impute_map(
        sparse,
        method,
        kernel,
        step=step,
        bounds=_parse_bounds(bounds),
        n_samples=samples,
        random_state=seed,
        jobs=jobs,
        progress=not quiet,
        occupancy=occupancy,
    )
    dense.save(out)
    click.echo(f"{out}: {summary_line(dense)}", err=True)
    if occupancy is not None:
        click.echo(f"cliffmap: note: {occupancy_note(dense)}", err=True)


@cli.command()
@click.argument("map_files", nargs=-1, required=True, type=_MapFile())
@click.option("-o", "--output", required=True, type=click.Path(), help="Figure file (.png, ...).")
@click.option(
    "--theta-bin",
    type=click.FloatRange(min=0, min_open=True),
    default=float(np.pi / 8),
    show_default="π/8",
    help="Orientation bin of the state space [rad].",
)
@click.option(
    "--speed-bin",
    type=click.FloatRange(min=0, min_open=True),
    default=0.05,
    show_default=True,
    help="Speed bin of the state space [m/s].",
)
@click.option(
    "--csv", "table", type=click.Path(), default=None, help="Also write x, y, I per location."
)
@click.option("--dpi", type=click.IntRange(10, 1200), default=150, show_default=True)
@_user_errors
def stability(
    map_files: tuple[str, ...],
    output: str,
    theta_bin: float,
    speed_bin: float,
    table: str | None,
    dpi: int,
) -> None:
    """Stability map of several sessions' maps on one grid (paper eqs. 20-22): lower is steadier."""
    import matplotlib.pyplot as plt

    from cliffmap.evaluate.stability import stability as stability_of
    from cliffmap.fileutil import atomic_path
    from cliffmap.io.maps.netcdf import load
    from cliffmap.plot import layers as plots

    out = _figure_path(output)
    csv_out = _output_path(table) if table else None
    maps = [load(path) for path in map_files]
    values = stability_of(maps, theta_bin=theta_bin, speed_bin=speed_bin)
    figure, ax = plt.subplots(figsize=(9, 6.5), layout="constrained")
    plots.plot_values(
        maps[0],
        values,
        ax,
        cmap="magma_r",
        label="summed pairwise sKLD [nats]",
        title=f"stability over {len(maps)} sessions (lower is steadier)",
    )
    plots.save_figure(figure, out, dpi=dpi)
    if csv_out is not None:
        import pandas as pd

        frame = pd.DataFrame({"x": maps[0].x, "y": maps[0].y, "stability": values})
        with atomic_path(csv_out) as tmp:
            frame.to_csv(tmp, index=False)
    click.echo(f"{out}: stability of {len(maps)} maps", err=True)


def _parse_sizes(text: str, option: str) -> tuple[float, ...]:
    """A comma-separated list of positive sizes in metres."""
    values = _numbers(text)
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise InputError(f"{option} must be positive sizes in metres, e.g. 1,4; got {text!r}")
    return values


def _day_name(path: str) -> str:
    """The name of a recording: its file name without the data suffixes (``tracks.24Aug``)."""
    name = Path(path).name
    for suffix in (".gz", ".bz2", ".xz", ".txt", ".csv", ".parquet"):
        name = name.removesuffix(suffix)
    return name


@cli.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@_input_options
@click.option(
    "--out",
    "directory",
    required=True,
    type=click.Path(file_okay=False),
    help="Folder for the tables and figures.",
)
@click.option("--step", type=float, default=0.5, show_default=True, help="Dense grid step [m].")
@click.option("--radius", type=float, default=0.5, show_default=True, help="Radius [m].")
@click.option("--spacings", default="1,4", show_default=True, help="Sparse sub-grids [m].")
@click.option(
    "--kernels",
    default="0.25,0.5,1,2",
    show_default=True,
    help="Kernel sizes of the imputation sweep [m].",
)
@click.option(
    "--table-kernel",
    type=float,
    default=1.0,
    show_default=True,
    help="Kernel of Table I's MC and NW columns (one of --kernels) [m].",
)
@click.option(
    "--theta-bin",
    type=click.FloatRange(min=0, min_open=True),
    default=0.12,
    show_default=True,
    help="Histogram bin in orientation [rad].",
)
@click.option(
    "--speed-bin",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="Histogram bin in speed [m/s].",
)
@click.option(
    "--k",
    "k",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Neighbour order of the divergence estimator.",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1),
    default=500,
    show_default=True,
    help="Fewest samples drawn from a model per location (m = max(n, this)).",
)
@click.option(
    "--virtual-samples",
    type=click.IntRange(min=1),
    default=500,
    show_default=True,
    help="Virtual observations per imputed location.",
)
@click.option(
    "--min-observations",
    type=click.IntRange(min=1),
    default=None,
    help="Fewest observations to fit and score a location (default 10).",
)
@click.option(
    "--protocol",
    type=click.Choice(["both", "in-sample", "held-out"]),
    default="both",
    show_default=True,
    help="in-sample: the paper's; held-out: fit on some tracks, score on the others.",
)
@click.option(
    "--test-fraction",
    type=click.FloatRange(0, 1, min_open=True, max_open=True),
    default=0.5,
    show_default=True,
    help="Share of tracks scored when held out.",
)
@click.option(
    "--method",
    type=click.Choice(["cv", "paper"]),
    default="cv",
    show_default=True,
    help="How every mixture is fitted (see cliffmap build --help).",
)
@click.option("--jobs", "-j", type=JOBS, default=1, show_default=True)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@click.option("--dpi", type=click.IntRange(10, 1200), default=120, show_default=True)
@_user_errors
def evaluate(
    inputs: tuple[str, ...],
    fmt: str,
    frame_rate: float | None,
    no_dequantize: bool,
    seed: int,
    reader_options: tuple[str, ...],
    directory: str,
    step: float,
    radius: float,
    spacings: str,
    kernels: str,
    table_kernel: float,
    theta_bin: float,
    speed_bin: float,
    k: int,
    samples: int,
    virtual_samples: int,
    min_observations: int | None,
    protocol: str,
    test_fraction: float,
    method: str,
    jobs: int,
    quiet: bool,
    dpi: int,
) -> None:
    """Rerun the paper's evaluation (Sec. IV-A, Table I) on each input day, into --out.

    Each INPUT is one recording (a day).  Every model is judged at every
    location by the paper's k-NN divergence (bits) and by the mean
    log-likelihood of the moving observations there (nats; held out, the
    judge that decides).  Writes divergence.csv (every location), summary.csv
    and Table I (in-sample, the paper's protocol, and held-out), REPORT.md,
    and per day the box plots of Fig. 9, the divergence maps of Figs. 6-8 and
    the reconstructions of Figs. 11-12.  --seed seeds the dithering and every
    draw of the evaluation.
    """
    from cliffmap.build.driver import DEFAULT_MIN_OBSERVATIONS
    from cliffmap.evaluate.protocol import PROTOCOLS, Protocol, evaluate_day
    from cliffmap.evaluate.report import write_report

    names = [_day_name(p) for p in inputs]
    if len(set(names)) != len(names):
        raise InputError("two inputs have the same day name; give each day once")
    kernel_sizes = _parse_sizes(kernels, "--kernels")
    if not any(np.isclose(table_kernel, kernel_sizes)):
        raise InputError(f"--table-kernel {table_kernel:g} is not one of --kernels {kernels}")
    settings = Protocol(
        step=step,
        radius=radius,
        spacings=_parse_sizes(spacings, "--spacings"),
        kernels=kernel_sizes,
        theta_bin=theta_bin,
        speed_bin=speed_bin,
        k=k,
        min_samples=samples,
        virtual_samples=virtual_samples,
        min_observations=min_observations or DEFAULT_MIN_OBSERVATIONS,
        test_fraction=test_fraction,
        seed=seed,
        method=method,
        protocols=PROTOCOLS if protocol == "both" else (protocol,),
    )
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise InputError("--out exists and is not a folder", out)
    explicit = _parse_reader_options(reader_options)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    evaluations, notes = {}, {}
    for path, name in zip(inputs, names, strict=True):
        observations = read_inputs((path,), fmt, explicit, **common)
        dequantized = bool(observations.attrs.get("dequantized", False))
        notes[name] = (
            f"{len(observations)} observations, "
            f"{'dequantized (±½ px)' if dequantized else 'not dequantized'}"
        )
        evaluations[name] = evaluate_day(
            observations, settings, day=name, jobs=jobs, progress=not quiet
        )
        click.echo(f"cliffmap: {name}: evaluated in {evaluations[name].seconds:.1f} s", err=True)
    write_report(out, evaluations, settings, table_kernel=table_kernel, notes=notes, dpi=dpi)
    click.echo(str(out / "REPORT.md"))


@cli.command()
@click.option(
    "-o",
    "--output",
    "directory",
    type=click.Path(file_okay=False),
    default="cliffmap-demo",
    show_default=True,
    help="Folder for the results.",
)
@click.option("--jobs", "-j", type=JOBS, default=1, show_default=True)
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
@_user_errors
def demo(directory: str, jobs: int, quiet: bool) -> None:
    """Build, draw and export a map of the bundled Edinburgh example day."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    figure_path = _figure_path(str(out / "map.png"))
    import matplotlib.pyplot as plt

    from cliffmap.build.driver import build_map
    from cliffmap.datasets import example_path
    from cliffmap.io import read
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import xml as map_xml
    from cliffmap.plot import layers as plots

    source = example_path()
    click.echo(f"reading {source.name} (Edinburgh Informatics Forum, Majecka 2009)", err=True)
    observations = read(source, format="edinburgh")
    cliffmap = build_map(observations, step=0.5, radius=0.5, jobs=jobs, progress=not quiet)
    cliffmap.save(out / "map.nc")
    map_xml.write_xml(cliffmap, out / "map.xml")
    map_csv.write_csv(cliffmap, out / "map.csv")
    figure, axes = plt.subplots(1, 3, figsize=(24, 6.5), layout="constrained")
    plots.plot_observations(observations, axes[0])
    plots.plot_modes(cliffmap, axes[1])
    plots.plot_motion(cliffmap, axes[2])
    plots.save_figure(figure, figure_path, dpi=110)
    click.echo(f"{out / 'map.nc'}: {summary_line(cliffmap)}", err=True)
    for name in ("map.nc", "map.xml", "map.csv", "map.png"):
        click.echo(str(out / name))


def _read_any_map(path: str, window: str | None = None) -> Any:
    """A map from netCDF (ours), CSV (CLiFF-LHMP/online-mod) or XML (cliffmap_ros/MATLAB).

    Foreign maps are read with ``invalid="drop"``: the published ones carry
    rounded, singular covariances (``cliffmap.io.maps.csv``).  Of a
    time-of-day file, the map of ``window`` (:func:`_window_map`).
    """
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import xml as map_xml

    suffix = Path(path).suffix.lower()
    if suffix in (".csv", ".xml") and window is not None:
        raise InputError("--window is for time-of-day map files; this file is one map", path)
    if suffix == ".csv":
        return map_csv.read_csv(path, invalid="drop")
    if suffix == ".xml":
        return map_xml.read_xml(path, invalid="drop")
    return _load_map(path, window)


@cli.command()
@click.argument("map_file", type=_MapFile())
@click.argument("tracks", nargs=-1, required=True, type=click.Path())  # a ROS2 bag is a folder
@_input_options
@click.option(
    "--horizon",
    type=click.FloatRange(min=0, min_open=True),
    default=12.0,
    show_default=True,
    help="How far ahead to predict [s].",
)
@click.option(
    "--method",
    type=click.Choice(["cliff", "cv"]),
    default="cliff",
    show_default=True,
    help="cliff: CLiFF-LHMP rollouts (Zhu et al. 2023); cv: constant velocity.",
)
@click.option("--samples", type=click.IntRange(min=1), default=20, show_default=True)
@click.option(
    "--step",
    type=click.FloatRange(min=0, min_open=True),
    default=0.4,
    show_default=True,
    help="Prediction time step [s].",
)
@click.option(
    "--history",
    type=click.FloatRange(min=0, min_open=True),
    default=3.2,
    show_default=True,
    help="Observation time the current velocity is estimated from [s].",
)
@click.option(
    "--beta",
    type=click.FloatRange(min=0),
    default=1.0,
    show_default=True,
    help="Kernel that blends the sampled and the current orientation.",
)
@click.option(
    "--radius",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Sampling radius [m] (default: the map's step).",
)
@click.option(
    "--outside",
    type=click.Choice(["constant", "stop"]),
    default="constant",
    show_default=True,
    help="Where no map location is within the radius: keep the heading, or end the rollout.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(),
    help="CSV: track_id, sample, step, time, x, y.",
)
@_window_option
@_user_errors
def predict(
    map_file: str,
    tracks: tuple[str, ...],
    fmt: str,
    frame_rate: float | None,
    no_dequantize: bool,
    seed: int,
    reader_options: tuple[str, ...],
    horizon: float,
    method: str,
    samples: int,
    step: float,
    history: float,
    beta: float,
    radius: float | None,
    outside: str,
    output: str,
    window: str | None,
) -> None:
    """Predict where the people of TRACKS go next, from the end of each track.

    MAP_FILE is a map (.nc, or a CLiFF-LHMP .csv / cliffmap_ros .xml), or a
    time-of-day map file with --window.  The seed (--seed) also seeds the
    rollouts.
    """
    from cliffmap.fileutil import atomic_path
    from cliffmap.use.predict import NO_DISTRIBUTION
    from cliffmap.use.predict import predict as predict_tracks

    out = _output_path(output)
    cliffmap = _read_any_map(map_file, window)
    if method == "cliff" and not (cliffmap.dataset["n_components"] > 0).any():
        raise InputError(NO_DISTRIBUTION, map_file)
    explicit = _parse_reader_options(reader_options)
    common = {"frame_rate": frame_rate, "dequantize": not no_dequantize, "random_state": seed}
    observations = read_inputs(tracks, fmt, explicit, **common)
    if "track_id" not in observations.columns:
        raise InputError("the input has no tracks (no track ids): nothing to predict", tracks[0])
    options: dict[str, Any] = {"step": step}
    if method == "cliff":
        options.update(
            n_samples=samples, beta=beta, radius=radius, outside=outside, random_state=seed
        )
    try:
        rollouts = predict_tracks(
            cliffmap, observations, horizon, method=method, history=history, **options
        )
    except ValueError as exc:  # a parameter the map or the tracks cannot serve
        raise InputError(str(exc)) from None
    with atomic_path(out) as tmp:
        rollouts.to_frame().to_csv(tmp, index=False)
    n_tracks = len(rollouts.track_id)
    if rollouts.guided is not None and (unguided := int((rollouts.guided.max(axis=1) == 0).sum())):
        then = "stopped there" if outside == "stop" else "kept their heading"
        click.echo(
            f"cliffmap: note: {unguided} of {n_tracks} tracks never came within the sampling "
            f"radius of a map location with a distribution: they {then}",
            err=True,
        )
    click.echo(f"{out}: {n_tracks} tracks, {rollouts.xy.shape[1]} samples, {method}", err=True)


def main() -> None:
    """Entry point of the ``cliffmap`` console script."""
    cli(prog_name="cliffmap")
