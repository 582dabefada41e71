"""Using a map: ``predict`` (CLiFF-LHMP rollouts, Zhu et al. 2023)."""

from __future__ import annotations

from typing import Any

import click

from cliffmap.cli._common import MapFile, output_path, user_errors
from cliffmap.cli.options import (
    Reading,
    input_options,
    map_window_option,
    old_spelling,
    output_option,
)
from cliffmap.errors import InputError

__all__ = ["predict"]


@click.command()
@click.argument("map_file", type=MapFile())
@click.argument("tracks", nargs=-1, required=True, type=click.Path())  # a ROS2 bag is a folder
@input_options
@click.option(
    "--horizon",
    type=click.FloatRange(min=0, min_open=True),
    default=12.0,
    show_default=True,
    help="How far ahead to predict [s].",
)
@click.option(
    "--predictor",
    type=click.Choice(["cliff", "cv"]),
    default="cliff",
    show_default=True,
    help="cliff: CLiFF-LHMP rollouts (Zhu et al. 2023); cv: constant velocity.",
)
@click.option(
    "--samples",
    type=click.IntRange(min=1),
    default=20,
    show_default=True,
    help="Rollouts drawn per track (cliff).",
)
@click.option(
    "--time-step",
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
    type=click.Choice(["stop", "constant"]),
    default="stop",
    show_default=True,
    help="Where no map location is within the radius: end the rollout, or keep the heading.",
)
@output_option("CSV: track_id, sample, step, time, x, y.")
@map_window_option
@old_spelling("--method", "--predictor", "predictor", type=click.Choice(["cliff", "cv"]))
@old_spelling("--step", "--time-step", "time_step", type=click.FloatRange(min=0, min_open=True))
@user_errors
def predict(
    map_file: str,
    tracks: tuple[str, ...],
    reading: Reading,
    horizon: float,
    predictor: str,
    samples: int,
    time_step: float,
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
    from cliffmap.io.maps.dispatch import read_map
    from cliffmap.use.predict import NO_DISTRIBUTION
    from cliffmap.use.predict import predict as predict_tracks

    out = output_path(output, (map_file, *tracks))
    cliffmap = read_map(map_file, window)
    if predictor == "cliff" and not (cliffmap.dataset["n_components"] > 0).any():
        raise InputError(NO_DISTRIBUTION, map_file)
    observations = reading.read(tracks)
    if "track_id" not in observations.columns:
        raise InputError("the input has no tracks (no track ids): nothing to predict", tracks[0])
    options: dict[str, Any] = {"time_step": time_step}
    if predictor == "cliff":
        options.update(
            n_samples=samples, beta=beta, radius=radius, outside=outside, random_state=reading.seed
        )
    try:
        rollouts = predict_tracks(
            cliffmap, observations, horizon, predictor=predictor, history=history, **options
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
    click.echo(f"{out}: {n_tracks} tracks, {rollouts.xy.shape[1]} samples, {predictor}", err=True)
