"""Looking at a map: ``info``, ``plot`` and ``export``."""

from __future__ import annotations

import json

import click

from cliffmap.cli._common import MapFile, figure_path, output_path, user_errors
from cliffmap.cli.options import dpi_option, map_window_option, output_option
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
    from cliffmap.cli.maps import describe, describe_windows, short, window_map
    from cliffmap.use.temporal import TimeOfDayMaps, load_any

    loaded = load_any(map_file)
    if isinstance(loaded, TimeOfDayMaps) and window is None:
        facts = describe_windows(loaded)
    else:
        facts = describe(window_map(loaded, window, map_file))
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
    import matplotlib.pyplot as plt
    import numpy as np

    from cliffmap.cli.maps import load_map, location_index, observations_for
    from cliffmap.grid import Grid, associate
    from cliffmap.occupancy import OccupancyGrid
    from cliffmap.plot import layers as plots

    out = figure_path(output)
    cliffmap = load_map(map_file, window)
    walls = OccupancyGrid.from_dataset(cliffmap.dataset)
    if layer == "location":
        index = location_index(cliffmap, location, at)
        samples = None
        if data:
            obs = observations_for(cliffmap.dataset, data, fmt)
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
            plots.plot_observations(observations_for(cliffmap.dataset, data, fmt), ax)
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
    from cliffmap.cli.maps import load_map
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import html as map_html
    from cliffmap.io.maps import xml as map_xml

    out = output_path(output)
    cliffmap = load_map(map_file, window)
    writers = {"xml": map_xml.write_xml, "csv": map_csv.write_csv, "html": map_html.write_html}
    writers[target](cliffmap, out)
    click.echo(f"{out}: {target}", err=True)
