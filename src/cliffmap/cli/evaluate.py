"""Judging maps: ``evaluate`` (the paper's Sec. IV-A) and ``stability``."""

from __future__ import annotations

import math
from pathlib import Path

import click

from cliffmap.cli._common import (
    MapFile,
    figure_path,
    numbers,
    output_path,
    user_errors,
)
from cliffmap.cli.options import (
    Reading,
    dpi_option,
    input_options,
    jobs_option,
    method_option,
    old_spelling,
    output_option,
    quiet_option,
)
from cliffmap.errors import InputError

__all__ = ["evaluate", "stability"]


@click.command()
@click.argument("map_files", nargs=-1, required=True, type=MapFile())
@output_option("Figure file (.png, ...).")
@click.option(
    "--theta-bin",
    type=click.FloatRange(min=0, min_open=True),
    default=math.pi / 8,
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
@dpi_option(150)
@user_errors
def stability(
    map_files: tuple[str, ...],
    output: str,
    theta_bin: float,
    speed_bin: float,
    table: str | None,
    dpi: int,
) -> None:
    """Stability map of sessions' maps on one grid or of the same stations (paper eqs. 20-22).

    Lower is steadier.  Maps built --at-stations are compared station by station, each
    station within half the distance between two stations of where the first map has it.
    """

    from cliffmap.evaluate.stability import stability as stability_of
    from cliffmap.fileutil import atomic_path
    from cliffmap.io.maps.netcdf import load
    from cliffmap.plot import layers as plots

    out = figure_path(output)
    csv_out = output_path(table) if table else None
    maps = [load(path) for path in map_files]
    values = stability_of(maps, theta_bin=theta_bin, speed_bin=speed_bin)
    figure, ax = plots.map_figure(maps[0])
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
    import numpy as np

    values = numbers(text)
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise InputError(f"{option} must be positive sizes in metres, e.g. 1,4; got {text!r}")
    return values


def _day_name(path: str) -> str:
    """The name of a recording: its file name without the data suffixes (``tracks.24Aug``)."""
    name = Path(path).name
    for suffix in (".gz", ".bz2", ".xz", ".txt", ".csv", ".parquet"):
        name = name.removesuffix(suffix)
    return name


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@input_options
@click.option(
    "-o",
    "--output",
    "directory",
    type=click.Path(file_okay=False),
    default=None,
    help="Folder for the tables and figures (required).",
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
    "--min-samples",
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
@method_option(
    "How every mixture is fitted (see cliffmap build --help).",
)
@jobs_option()
@quiet_option
@dpi_option(120)
@old_spelling("--out", "--output", "directory", required=True, type=click.Path(file_okay=False))
@old_spelling("--samples", "--min-samples", "min_samples", type=click.IntRange(min=1))
@user_errors
def evaluate(
    inputs: tuple[str, ...],
    reading: Reading,
    directory: str,
    step: float,
    radius: float,
    spacings: str,
    kernels: str,
    table_kernel: float,
    theta_bin: float,
    speed_bin: float,
    k: int,
    min_samples: int,
    virtual_samples: int,
    min_observations: int | None,
    protocol: str,
    test_fraction: float,
    method: str,
    jobs: int,
    quiet: bool,
    dpi: int,
) -> None:
    """Rerun the paper's evaluation (Sec. IV-A, Table I) on each input day, into --output.

    Each INPUT is one recording (a day).  Every model is judged at every
    location by the paper's k-NN divergence (bits) and by the mean
    log-likelihood of the moving observations there (nats; held out, the
    judge that decides).  Writes divergence.csv (every location), summary.csv
    and Table I (in-sample, the paper's protocol, and held-out), REPORT.md,
    and per day the box plots of Fig. 9, the divergence maps of Figs. 6-8 and
    the reconstructions of Figs. 11-12.  --seed seeds the dithering and every
    draw of the evaluation.
    """
    import numpy as np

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
        min_samples=min_samples,
        virtual_samples=virtual_samples,
        min_observations=min_observations or DEFAULT_MIN_OBSERVATIONS,
        test_fraction=test_fraction,
        seed=reading.seed,
        method=method,
        protocols=PROTOCOLS if protocol == "both" else (protocol,),
    )
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise InputError("--output exists and is not a folder", out)
    evaluations, notes = {}, {}
    for path, name in zip(inputs, names, strict=True):
        observations = reading.read((path,))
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
