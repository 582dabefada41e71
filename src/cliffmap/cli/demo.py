"""A first map: ``demo``."""

from __future__ import annotations

from pathlib import Path

import click

from cliffmap.cli._common import figure_path, user_errors
from cliffmap.cli.options import jobs_option, quiet_option

__all__ = ["demo"]


@click.command()
@click.option(
    "-o",
    "--output",
    "directory",
    type=click.Path(file_okay=False),
    default="cliffmap-demo",
    show_default=True,
    help="Folder for the results.",
)
@jobs_option()
@quiet_option
@user_errors
def demo(directory: str, jobs: int, quiet: bool) -> None:
    """Build, draw and export a map of the bundled Edinburgh example day."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    figure_file = figure_path(str(out / "map.png"))
    import matplotlib.pyplot as plt

    from cliffmap.build.driver import build_map
    from cliffmap.datasets import example_path
    from cliffmap.io import read
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import xml as map_xml
    from cliffmap.plot import layers as plots
    from cliffmap.use.describe import summary_line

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
    plots.save_figure(figure, figure_file, dpi=110)
    click.echo(f"{out / 'map.nc'}: {summary_line(cliffmap)}", err=True)
    for name in ("map.nc", "map.xml", "map.csv", "map.png"):
        click.echo(str(out / name))
