"""The ``cliffmap`` command line: a thin layer over the library.

Every user error (bad file, bad value, bad option) is one line on stderr,
``cliffmap: error: <file>, row <r>, column <c>: <what>``, and exit status 2;
no output file is written then (all writers are atomic).
"""

from __future__ import annotations

import functools
import inspect
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click
import numpy as np
import pandas as pd

from cliffmap._version import __version__
from cliffmap.errors import InputError
from cliffmap.io import FORMATS

__all__ = ["main"]

MAP_EXPORTS = ("xml", "csv")
FIGURE_TYPES = ("png", "pdf", "svg", "jpg", "jpeg", "eps", "tif", "tiff", "webp")
JOBS = click.IntRange(min=-1)  # -1 = all cores; 0 is refused in _jobs
LAYERS = ("modes", "motion", "trust", "observations", "location")


def _fail(message: str) -> None:
    click.echo(f"cliffmap: error: {message}", err=True)
    sys.exit(2)


def _interrupted() -> None:
    click.echo("cliffmap: interrupted; no output written", err=True)
    sys.exit(130)


def _user_errors(command: Callable[..., Any]) -> Callable[..., Any]:
    """Turn library errors a user caused into one line and exit status 2."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except InputError as exc:
            _fail(str(exc))
        except OSError as exc:  # a file the user named cannot be read or written
            where = f"{exc.filename}: " if exc.filename else ""
            _fail(f"{where}{exc.strerror or exc}")
        except KeyboardInterrupt:
            _interrupted()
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


def _parse_bounds(text: str | None) -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise InputError(f"--bounds must be x_min,x_max,y_min,y_max in metres, got {text!r}")
    return values  # type: ignore[return-value]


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
    from cliffmap.io import detect_format

    name = detect_format(path) if fmt == "auto" else fmt
    accepted = inspect.signature(FORMATS[name]).parameters
    unknown = sorted(set(explicit) - set(accepted))
    if unknown:
        known = ", ".join(p for p in accepted if p != "path") or "none"
        raise InputError(f"the {name} reader has no option {', '.join(unknown)} (options: {known})")
    options = {k: v for k, v in given.items() if v is not None and k in accepted}
    options.update(explicit)
    return options


def read_inputs(
    paths: tuple[str, ...], fmt: str, explicit: dict[str, Any] | None = None, **given: Any
) -> pd.DataFrame:
    """Read and concatenate every input file (sessions placed one after another)."""
    from cliffmap.io import read
    from cliffmap.observations import concatenate

    explicit = explicit or {}
    frames = [read(p, format=fmt, **_reader_options(fmt, p, given, explicit)) for p in paths]
    for path, frame in zip(paths, frames, strict=True):
        left_out = {k: v for k, v in frame.attrs.get("dropped", {}).items() if v}
        if left_out:
            what = ", ".join(f"{v} {k}" for k, v in left_out.items())
            click.echo(f"cliffmap: note: {path}: left out {what}", err=True)
    return concatenate(frames)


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
                type=click.Choice(sorted(FORMATS)),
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
                "--option vx=u --option vy=v --option time_unit=ms.",
            ),
        ]
    ):
        command = option(command)
    return command


@cli.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path())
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
    "--selection",
    type=click.Choice(["ridgeline", "bic", "none"]),
    default="ridgeline",
    show_default=True,
    help="How the number of components is decided.",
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
    selection: str,
    sensor: str | None,
    jobs: int,
    quiet: bool,
    resume: bool,
    use_dask: bool,
    scheduler: str | None,
    tile: int | None,
    output: str,
) -> None:
    """Build a CLiFF-map from observation files INPUTS and save it as netCDF.

    Finished tiles of locations are kept in a hidden folder beside the output
    (.MAP.nc.checkpoint) until the map is written; after an interruption,
    the same command with --resume fits only what is left.

    INPUTS may instead be one observation store (`cliffmap ingest`): the map
    is then built tile by tile in bounded memory, with --jobs processes, or
    on Dask with --dask (a local cluster of --jobs workers) or --scheduler.
    The map is the same as from the files in memory.
    """
    from cliffmap.build import DEFAULT_MIN_OBSERVATIONS, build_map

    out = _output_path(output)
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
    }
    from cliffmap.store import is_store

    if any(is_store(p) for p in inputs) or use_dask or scheduler or tile:
        if resume:
            raise InputError("--resume is for builds in memory, not with a store or Dask")
        run = {"jobs": jobs, "progress": not quiet, "dask": use_dask, "scheduler": scheduler}
        cliffmap, recorded = _build_in_tiles(
            inputs,
            fmt,
            (explicit, common),
            {**options, "fit_params": {"selection": selection}},
            {**run, "tile": tile},
        )
    else:
        observations = read_inputs(inputs, fmt, explicit, **common)
        cliffmap = build_map(
            observations,
            **options,
            jobs=jobs,
            progress=not quiet,
            checkpoint=checkpoint_dir(out),
            resume=resume,
            selection=selection,
        )
        recorded = json.dumps({**common, **explicit}, sort_keys=True)
    cliffmap.dataset.attrs["reader_options"] = recorded
    cliffmap.save(out)
    shutil.rmtree(checkpoint_dir(out), ignore_errors=True)
    click.echo(f"{out}: {summary_line(cliffmap)}", err=True)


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

    from cliffmap.build import build_tiled, plan_for_store, plan_for_table
    from cliffmap.distributed import client_for
    from cliffmap.observations import validate
    from cliffmap.store import ObservationStore, is_store
    from cliffmap.tiles import DEFAULT_TILE, TableSource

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
    from cliffmap.ingest import ingest as ingest_files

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
    return {
        "locations": int(n.size),
        "grid": None if shape is None else f"{shape[1]} x {shape[0]}",
        "step_m": ds.attrs.get("step"),
        "radius_m": ds.attrs.get("radius"),
        "x_range_m": [float(cliffmap.x.min()), float(cliffmap.x.max())],
        "y_range_m": [float(cliffmap.y.min()), float(cliffmap.y.max())],
        "fitted_locations": int((n > 0).sum()),
        "components_per_location": {str(k): int(c) for k, c in enumerate(counts) if c},
        "mean_components_per_fitted_location": float(n[n > 0].mean()) if (n > 0).any() else 0.0,
        "motion_probability_range": [float(np.nanmin(p)), float(np.nanmax(p))],
        "observation_ratio_range": [float(np.nanmin(q)), float(np.nanmax(q))],
        "observations": int(ds["n_observations"].to_numpy().clip(0).sum()),
        "sensor": ds.attrs.get("sensor"),
        "total_time_s": ds.attrs.get("total_time"),
        "dequantized": bool(ds.attrs.get("dequantized", 0)),
        "source": ds.attrs.get("source"),
        "format_version": ds.attrs.get("format_version"),
    }


@cli.command()
@click.argument("map_file", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
@_user_errors
def info(map_file: str, as_json: bool) -> None:
    """Describe a map: grid, fitted locations, components per location, p range."""
    from cliffmap.cliffmap import load

    facts = describe(load(map_file))
    if as_json:
        click.echo(json.dumps(facts, indent=2, default=lambda v: v.item()))
        return
    for key, value in facts.items():
        click.echo(f"{key.replace('_', ' ')}: {value}")


def _observations_for(map_ds: Any, data: tuple[str, ...], fmt: str | None) -> pd.DataFrame:
    paths = data or tuple(p for p in str(map_ds.attrs.get("source", "")).split(";") if p)
    if not paths:
        raise InputError("the map does not name its input; pass it with --data")
    if data:
        return read_inputs(paths, fmt or "auto")
    built_with = str(map_ds.attrs.get("input_format") or "auto")
    try:
        options = json.loads(str(map_ds.attrs.get("reader_options", "{}")))
    except json.JSONDecodeError:
        options = None
    if not isinstance(options, dict) or built_with not in FORMATS:
        raise InputError("the map's record of its input is damaged; pass the input with --data")
    # the reader accepted these when the map was built; pass each where it is taken
    return read_inputs(paths, built_with, **options)


@cli.command()
@click.argument("map_file", type=click.Path(dir_okay=False))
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
    "--data",
    multiple=True,
    type=click.Path(dir_okay=False),
    help="Observation file(s) for the observations/location layers (default: the map's own input).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(sorted(FORMATS)),
    default=None,
    help="Format of --data (default: as built).",
)
@click.option("--dpi", type=click.IntRange(10, 1200), default=150, show_default=True)
@_user_errors
def plot(
    map_file: str,
    output: str,
    layer: str,
    min_weight: float,
    location: int | None,
    data: tuple[str, ...],
    fmt: str | None,
    dpi: int,
) -> None:
    """Draw a map layer to a figure file."""
    import matplotlib.pyplot as plt

    from cliffmap import plot as plots
    from cliffmap.cliffmap import load
    from cliffmap.grid import Grid, associate

    out = _figure_path(output)
    cliffmap = load(map_file)
    if layer == "location":
        n_moving = cliffmap.dataset["n_moving"].to_numpy()
        index = int(np.argmax(n_moving)) if location is None else location
        if not 0 <= index < cliffmap.n_locations:
            raise InputError(f"--location must be in 0..{cliffmap.n_locations - 1}")
        samples = None
        if data or cliffmap.dataset.attrs.get("source"):
            obs = _observations_for(cliffmap.dataset, data, fmt)
            here = Grid.points(cliffmap.x[[index]], cliffmap.y[[index]])
            _, idx = associate(
                here,
                obs["x"].to_numpy(),
                obs["y"].to_numpy(),
                float(cliffmap.dataset.attrs.get("radius", np.nan)),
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
    plots.save_figure(figure, out, dpi=dpi)
    click.echo(f"{out}: {layer}", err=True)


@cli.command()
@click.argument("map_file", type=click.Path(dir_okay=False))
@click.option(
    "--to",
    "target",
    type=click.Choice(MAP_EXPORTS),
    required=True,
    help="xml: CLiFF-map MATLAB / ROS cliffmap_ros; csv: 11 columns of CLiFF-LHMP.",
)
@click.option("-o", "--output", required=True, type=click.Path(), help="Output file.")
@_user_errors
def export(map_file: str, target: str, output: str) -> None:
    """Export a map for other tools (ROS cliffmap_ros XML, CLiFF-LHMP CSV)."""
    from cliffmap.cliffmap import load
    from cliffmap.io import map_csv, map_xml

    out = _output_path(output)
    cliffmap = load(map_file)
    (map_xml.write_xml if target == "xml" else map_csv.write_csv)(cliffmap, out)
    click.echo(f"{out}: {target}", err=True)


@cli.command()
@click.argument("sparse_file", type=click.Path(dir_okay=False))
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
    output: str,
) -> None:
    """Rebuild a dense map from a sparse one (paper Sec. III-D), with trust factors."""
    from cliffmap.cliffmap import load
    from cliffmap.impute import impute as impute_map
    from cliffmap.impute import sparse_map

    out = _output_path(output)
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
    )
    dense.save(out)
    click.echo(f"{out}: {summary_line(dense)}", err=True)


@cli.command()
@click.argument("map_files", nargs=-1, required=True, type=click.Path(dir_okay=False))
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

    from cliffmap import plot as plots
    from cliffmap.cliffmap import load
    from cliffmap.evaluate.stability import stability as stability_of
    from cliffmap.fileutil import atomic_path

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
        frame = pd.DataFrame({"x": maps[0].x, "y": maps[0].y, "stability": values})
        with atomic_path(csv_out) as tmp:
            frame.to_csv(tmp, index=False)
    click.echo(f"{out}: stability of {len(maps)} maps", err=True)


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

    from cliffmap import plot as plots
    from cliffmap.build import build_map
    from cliffmap.datasets import example_path
    from cliffmap.io import map_csv, map_xml, read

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


def main() -> None:
    """Entry point of the ``cliffmap`` console script."""
    cli(prog_name="cliffmap")
