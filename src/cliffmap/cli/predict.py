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
@click.option(
    "--truth",
    type=click.Path(),
    default=None,
    help="Tracks that go on after TRACKS (same ids): print ADE/FDE per horizon [m].",
)
@click.option(
    "--plot",
    "plot_file",
    type=click.Path(),
    default=None,
    help="Also draw the observed part, the rollouts over the map and the truth (.png/.pdf/.svg).",
)
@output_option("CSV: track_id, sample, rank (1: the most likely), step, time, x, y.")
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
    truth: str | None,
    plot_file: str | None,
    output: str,
    window: str | None,
) -> None:
    """Predict where the people of TRACKS go next, from the end of each track.

    MAP_FILE is a map (.nc, or a CLiFF-LHMP .csv / cliffmap_ros .xml), or a
    time-of-day map file with --window.  The seed (--seed) also seeds the
    rollouts.  Rank 1 in the output is each track's most likely rollout under
    the map (MoD-LHMP's ranking).  With --truth, the ADE and FDE of the
    rollouts (mean and best of --samples, of the most likely one, of their
    mean path, and of the mean path continued at constant velocity where every
    rollout stopped) at a quarter, half, three quarters and all of the horizon
    go to stdout.
    """
    from cliffmap.fileutil import atomic_path
    from cliffmap.io.maps.dispatch import read_map
    from cliffmap.use.predict import NO_DISTRIBUTION
    from cliffmap.use.predict import predict as predict_tracks

    out = output_path(output, (map_file, *tracks))
    figure_out = output_path(plot_file, (map_file, *tracks)) if plot_file else None
    cliffmap = read_map(map_file, window)
    if predictor == "cliff" and not (cliffmap.dataset["n_components"] > 0).any():
        raise InputError(NO_DISTRIBUTION, map_file)
    observations = reading.read(tracks)
    if "track_id" not in observations.columns:
        raise InputError("the input has no tracks (no track ids): nothing to predict", tracks[0])
    truth_tracks = _truth_tracks(reading, truth) if truth else None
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
    scores = None
    if truth_tracks is not None:  # scored before anything is written: a bad truth leaves nothing
        cv = None
        if predictor == "cliff":
            cv = predict_tracks(cliffmap, observations, horizon, predictor="cv",
                                history=history, time_step=time_step)  # fmt: skip
        scores = _scores(rollouts, cv, observations, truth_tracks, horizon, time_step, str(truth))
    with atomic_path(out) as tmp:
        rollouts.to_frame().to_csv(tmp, index=False)
    if scores is not None:
        _print_scores(scores, rollouts.xy.shape[1])
    if figure_out is not None:
        _plot(cliffmap, observations, rollouts, truth_tracks, figure_out)
    n_tracks = len(rollouts.track_id)
    if rollouts.guided is not None and (unguided := int((rollouts.guided.max(axis=1) == 0).sum())):
        then = "stopped there" if outside == "stop" else "kept their heading"
        click.echo(
            f"cliffmap: note: {unguided} of {n_tracks} tracks never came within the sampling "
            f"radius of a map location with a distribution: they {then}",
            err=True,
        )
    click.echo(f"{out}: {n_tracks} tracks, {rollouts.xy.shape[1]} samples, {predictor}", err=True)


def _truth_tracks(reading: Reading, truth: str) -> Any:
    """The --truth tracks, read as TRACKS are; a file without track ids is refused."""
    frame = reading.read((truth,))
    if "track_id" not in frame.columns:
        raise InputError("the truth has no tracks (no track ids): nothing to score against", truth)
    return frame


def _scores(rollouts: Any, cv: Any, observed: Any, truth: Any, horizon: float, step: float,
            truth_file: str) -> Any:  # fmt: skip
    """ADE/FDE per horizon (:func:`cliffmap.use.predict.against_truth`); InputError on the truth.

    ``cv``: constant velocity from the same starts, which continues the mean
    path where every rollout stopped (None for the cv predictor).
    """
    from cliffmap.use.predict import against_truth, score_horizons

    try:
        return against_truth(rollouts, observed, truth, score_horizons(horizon, step), step, cv)
    except ValueError as exc:
        raise InputError(str(exc), truth_file) from None


_SINGLES = {"most likely": "most likely", "mean path": "mean path",
            "mean path, then baseline": "mean path, then CV"}  # fmt: skip
"""The single predictions of the --truth table: ``against_truth``'s name, the header's."""


def _print_scores(table: Any, n_samples: int) -> None:
    """The --truth table to stdout, one row per horizon."""
    singles = [name for name in _SINGLES if f"ADE ({name})" in table.columns]
    click.echo(
        f"horizon [s]  tracks  ADE [m]  FDE [m]  best-of-{n_samples} ADE  FDE"
        + "".join(f"  {_SINGLES[name]} ADE  FDE" for name in singles)
    )
    columns = ["ADE", "FDE", "minADE", "minFDE"]
    columns += [f"{m} ({name})" for name in singles for m in ("ADE", "FDE")]
    for horizon, tracks, values in zip(table["horizon"], table["tracks"],
                                       table[columns].to_numpy(), strict=True):  # fmt: skip
        cells = "  ".join(f"{v:7.3f}" for v in values)
        click.echo(f"{horizon:11.1f}  {tracks:6d}  {cells}")


def _plot(cliffmap: Any, observed: Any, rollouts: Any, truth: Any, path: Any) -> None:
    """The --plot figure (:func:`cliffmap.plot.layers.plot_prediction`)."""
    from cliffmap.plot import layers

    figure, ax = layers.map_figure(cliffmap)
    layers.plot_prediction(cliffmap, observed, rollouts, truth, ax)
    layers.save_figure(figure, path)
