"""Looking at a map: ``info``, ``plot`` and ``export``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from cliffmap.cli._common import MapFile, figure_path, note, numbers, output_path, user_errors
from cliffmap.cli.options import dpi_option, fraction_option, map_window_option, output_option
from cliffmap.errors import InputError
from cliffmap.io import FORMAT_NAMES

__all__ = ["export", "info", "plot"]

MAP_EXPORTS = ("xml", "csv", "html")
LAYERS = ("modes", "motion", "trust", "observations", "location")


@click.command()
@click.argument("map_file", type=MapFile())
@click.option("--json", "as_json", is_flag=True, help="Print as JSON.")
@map_window_option
@user_errors
def info(map_file: str, as_json: bool, window: str | None) -> None:
    """Describe a map: grid, fitted locations, components per location, p range.

    Of a time-of-day map file: its windows, each with its label and summary
    (or, with --window, that window's map as a map is described).
    """
    from cliffmap.io.maps.dispatch import FOREIGN_SUFFIXES, read_map
    from cliffmap.use.describe import describe, describe_windows
    from cliffmap.use.temporal import TimeOfDayMaps, load_any, pick_window

    foreign = Path(map_file).suffix.lower() in FOREIGN_SUFFIXES
    loaded = read_map(map_file, window) if foreign else load_any(map_file)
    if isinstance(loaded, TimeOfDayMaps) and window is None:
        facts = describe_windows(loaded)
    else:
        facts = describe(pick_window(loaded, window, map_file))
    if as_json:
        click.echo(json.dumps(facts, indent=2, default=lambda v: v.item()))
        return
    for key, value in facts.items():
        if key != "windows" and value is not None:
            click.echo(f"{key.replace('_', ' ')}: {short(value)}")
    for w in facts.get("windows", []):
        click.echo(
            f"window {w['index']} ({w['label']}): {w['fitted_locations']} locations with a "
            f"distribution, {w['mean_components_per_fitted_location']:.2f} components per "
            f"fitted location, {w['observations_at_locations']} observations at locations, "
            f"total time {w['total_time_s']:g} s"
        )


@click.command()
@click.argument("map_file", type=MapFile())
@output_option("Figure file (.png, .pdf, .svg).")
@click.option(
    "--layer",
    type=click.Choice(LAYERS),
    default="modes",
    show_default=True,
    help="What to draw (paper Fig. 10a-c, Fig. 1).",
)
@fraction_option("--min-weight", 0.05, "Modes layer: smallest mixing factor drawn.")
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
@dpi_option(150)
@map_window_option
@user_errors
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

    from cliffmap.io.inputs import read_like_map
    from cliffmap.io.maps.dispatch import read_map
    from cliffmap.occupancy import OccupancyGrid
    from cliffmap.plot import layers as plots
    from cliffmap.use.query import samples_at

    def observations() -> Any:
        if not data:
            raise InputError("this layer draws observations: pass their file with --data FILE")
        return read_like_map(cliffmap.dataset.attrs, data, fmt, note=note)

    out = figure_path(output)
    cliffmap = read_map(map_file, window)
    walls = OccupancyGrid.from_dataset(cliffmap.dataset)
    if layer == "location":
        index = location_index(cliffmap, location, at)
        samples = samples_at(cliffmap, index, observations()) if data else None
        figure = plots.plot_location(cliffmap, index, samples)
    else:
        figure, ax = plots.map_figure(cliffmap)
        if layer == "modes":
            plots.plot_modes(cliffmap, ax, min_weight=min_weight)
        elif layer == "motion":
            plots.plot_motion(cliffmap, ax)
        elif layer == "trust":
            plots.plot_trust(cliffmap, ax)
        else:
            plots.plot_observations(observations(), ax)
        if walls is not None:  # under arrows; over heat maps, which would hide it
            plots.plot_occupancy(walls, ax, zorder=3 if layer in ("motion", "trust") else 0)
    plots.save_figure(figure, out, dpi=dpi)
    click.echo(f"{out}: {layer}", err=True)


@click.command()
@click.argument("map_file", type=MapFile())
@click.option(
    "--to",
    "target",
    type=click.Choice(MAP_EXPORTS),
    required=True,
    help="xml: CLiFF-map MATLAB / ROS cliffmap_ros; csv: 11 columns of CLiFF-LHMP; "
    "html: interactive page (needs plotly).",
)
@output_option("Output file.")
@map_window_option
@user_errors
def export(map_file: str, target: str, output: str, window: str | None) -> None:
    """Export a map for other tools (ROS cliffmap_ros XML, CLiFF-LHMP CSV, HTML page)."""
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import html as map_html
    from cliffmap.io.maps import xml as map_xml
    from cliffmap.io.maps.dispatch import read_map

    out = output_path(output, (map_file,))
    cliffmap = read_map(map_file, window)
    writers = {"xml": map_xml.write_xml, "csv": map_csv.write_csv, "html": map_html.write_html}
    writers[target](cliffmap, out)
    click.echo(f"{out}: {target}", err=True)


def short(value: Any) -> str:
    """A fact as `info` prints it: floats to 6 significant digits (0.4, not 0.39999999999999997)."""
    import numpy as np

    if isinstance(value, float | np.floating):
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(short(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {short(v)}" for k, v in value.items()) + "}"
    return str(value)


def location_index(cliffmap: Any, location: int | None, at: str | None) -> int:
    """The location ``--location`` or ``--at`` names (default the busiest), which has a mixture."""
    import numpy as np

    if location is not None and at is not None:
        raise InputError("give --location or --at, not both")
    n_components = cliffmap.dataset["n_components"].to_numpy()
    if at is not None:
        point = numbers(at)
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
