"""Dense maps from sparse ones: ``impute`` (paper Sec. III-D)."""

from __future__ import annotations

import click

from cliffmap.cli._common import MapFile, output_path, parse_bounds, read_occupancy, user_errors
from cliffmap.cli.options import (
    jobs_option,
    occupancy_option,
    old_spelling,
    output_option,
    quiet_option,
)

__all__ = ["impute"]


@click.command()
@click.argument("sparse_file", type=MapFile())
@click.option(
    "--imputer",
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
    "--spacing",
    "spacing",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="First keep only the locations on this sub-grid [m] (the paper: 1 and 4).",
)
@click.option("--bounds", default=None, help="Dense grid extent x_min,x_max,y_min,y_max [m].")
@click.option(
    "--virtual-samples",
    type=click.IntRange(min=10),
    default=500,
    show_default=True,
    help="Virtual velocities fitted at each imputed location.",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@jobs_option()
@quiet_option
@occupancy_option
@output_option("Dense map file (.nc).")
@old_spelling("--method", "--imputer", "imputer", type=click.Choice(["mc", "nw"]))
@old_spelling("--sparse", "--spacing", "spacing", type=click.FloatRange(min=0, min_open=True))
@old_spelling("--samples", "--virtual-samples", "virtual_samples", type=click.IntRange(min=10))
@user_errors
def impute(
    sparse_file: str,
    imputer: str,
    kernel: float,
    step: float | None,
    spacing: float | None,
    bounds: str | None,
    virtual_samples: int,
    seed: int,
    jobs: int,
    quiet: bool,
    occupancy_yaml: str | None,
    output: str,
) -> None:
    """Rebuild a dense map from a sparse one (paper Sec. III-D), with trust factors."""
    from cliffmap.io.maps.netcdf import load
    from cliffmap.use.describe import occupancy_note, summary_line
    from cliffmap.use.impute import impute as impute_map
    from cliffmap.use.impute import sparse_map

    out = output_path(output, (sparse_file,))
    occupancy = read_occupancy(occupancy_yaml)
    sparse = load(sparse_file)
    if spacing is not None:
        sparse = sparse_map(sparse, spacing)
    dense = impute_map(
        sparse,
        imputer,
        kernel,
        step=step,
        bounds=parse_bounds(bounds),
        n_samples=virtual_samples,
        random_state=seed,
        jobs=jobs,
        progress=not quiet,
        occupancy=occupancy,
    )
    dense.save(out)
    click.echo(f"{out}: {summary_line(dense)}", err=True)
    if occupancy is not None:
        click.echo(f"cliffmap: note: {occupancy_note(dense)}", err=True)
