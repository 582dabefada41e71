"""The options several commands share, each declared once.

A command takes them as decorators (``@input_options``, ``@quiet_option``,
``@output_option("Map file (.nc).")``); the command's own options stay in
its module.  Nothing here imports more than click: ``cliffmap --help`` reads
every command's options.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import click
from click.core import ParameterSource

from cliffmap.cli._common import note, parse_reader_options
from cliffmap.io import FORMAT_NAMES

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "JOBS",
    "Reading",
    "dpi_option",
    "fraction_option",
    "input_options",
    "jobs_option",
    "map_window_option",
    "method_option",
    "occupancy_option",
    "old_spelling",
    "output_option",
    "quiet_option",
]

Decorator = Callable[[Callable[..., Any]], Callable[..., Any]]

JOBS = click.IntRange(min=-1)  # -1 = all cores; 0 is refused by the library

#: ``--quiet`` / ``-q``: no progress display.
quiet_option: Decorator = click.option("--quiet", "-q", is_flag=True, help="No progress bar.")


def _at_most_the_cpus(_ctx: click.Context, _param: click.Parameter, value: int) -> int:
    """``--jobs`` above the CPU count is that count, with a note (more processes only contend)."""
    cpus = os.cpu_count() or 1
    if value > cpus:
        click.echo(
            f"cliffmap: note: --jobs {value} is more than the {cpus} CPUs here; using {cpus}",
            err=True,
        )
        return cpus
    return value


def jobs_option(help: str | None = None) -> Decorator:
    """``--jobs`` / ``-j``: parallel processes (``-1``: all cores; at most the CPU count)."""
    return click.option(
        "--jobs",
        "-j",
        type=JOBS,
        default=1,
        show_default=True,
        callback=_at_most_the_cpus,
        help=help,
    )


def output_option(help: str) -> Decorator:
    """``-o`` / ``--output``: the one output file a command writes (required)."""
    return click.option("-o", "--output", required=True, type=click.Path(), help=help)


def dpi_option(default: int) -> Decorator:
    """``--dpi``: resolution of a figure."""
    return click.option("--dpi", type=click.IntRange(10, 1200), default=default, show_default=True)


def fraction_option(flag: str, default: float, help: str) -> Decorator:
    """An option taking a number in [0, 1] (a weight, a share), its default shown.

    Parameters
    ----------
    flag : str
        The option, e.g. ``"--decay"``.
    default : float
        Its value when not given.
    help : str
        Its line in ``--help``.
    """
    return click.option(
        flag, type=click.FloatRange(0, 1), default=default, show_default=True, help=help
    )


def method_option(help: str) -> Decorator:
    """``--method``: how each location's mixture is fitted (the estimator's ``method``)."""
    return click.option(
        "--method",
        # "cv", the name of "shrinkage" in 0.3, is still accepted but not shown
        type=click.Choice(["shrinkage", "paper", "cv"]),
        metavar="[shrinkage|paper]",
        default="shrinkage",
        show_default=True,
        callback=lambda _ctx, _param, value: "shrinkage" if value == "cv" else value,
        help=help,
    )


@dataclass(frozen=True)
class Reading:
    """How a command reads its observation files: what :func:`input_options` gathered."""

    fmt: str
    frame_rate: float | None
    dequantize: bool
    seed: int
    pairs: tuple[str, ...]

    @property
    def explicit(self) -> dict[str, Any]:
        """The ``--option KEY=VALUE`` pairs (checked here: an error is the command's)."""
        return parse_reader_options(self.pairs)

    @property
    def given(self) -> dict[str, Any]:
        """The options passed to each reader that takes them (``frame_rate``, ...)."""
        return {
            "frame_rate": self.frame_rate,
            "dequantize": self.dequantize,
            "random_state": self.seed,
        }

    @property
    def recorded(self) -> str:
        """All the reader options as a map records them (JSON)."""
        return json.dumps({**self.given, **self.explicit}, sort_keys=True)

    def read(self, paths: Sequence[str]) -> pd.DataFrame:
        """The observations of ``paths`` (:func:`~cliffmap.io.inputs.read_inputs`), noted."""
        from cliffmap.io.inputs import read_inputs

        return read_inputs(paths, self.fmt, self.explicit, note=note, **self.given)


def input_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """The options of reading observation files: ``--format``, ``--frame-rate``,
    ``--no-dequantize``, ``--seed`` and ``--option KEY=VALUE``, given to the command
    as one ``reading`` (:class:`Reading`)."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        kwargs["reading"] = Reading(
            kwargs.pop("fmt"),
            kwargs.pop("frame_rate"),
            not kwargs.pop("no_dequantize"),
            kwargs.pop("seed"),
            kwargs.pop("reader_options"),
        )
        return command(*args, **kwargs)

    decorated: Callable[..., Any] = wrapper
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
        decorated = option(decorated)
    return decorated


def occupancy_option(command: Callable[..., Any]) -> Callable[..., Any]:
    """``--occupancy MAP.yaml``: a ROS map_server occupancy map."""
    return click.option(
        "--occupancy",
        "occupancy_yaml",
        type=click.Path(dir_okay=False),
        default=None,
        metavar="MAP.yaml",
        help="ROS map_server occupancy map: skip locations in walls, use only what is in sight.",
    )(command)


def map_window_option(command: Callable[..., Any]) -> Callable[..., Any]:
    """``--window``, of a command that reads a map: which window of a time-of-day file."""
    return click.option(
        "--window",
        default=None,
        metavar="LABEL_OR_INDEX",
        help="Of a time-of-day map file (build --window): the window's map to use, by label "
        "(09:00-10:00), its start (09:00) or index (0, 1, ...).",
    )(command)


def old_spelling(
    old: str, new: str, dest: str, *, required: bool = False, **attrs: Any
) -> Decorator:
    """The spelling ``old`` of option ``new``, kept hidden for one release (CHANGELOG.md).

    Given, it sets the command's ``dest`` as ``new`` would, and a note on
    stderr gives the new name; giving both is a usage error.  ``attrs`` (the
    type) are those of ``new``, so the value is checked alike.  Place it
    above ``@user_errors``.  A ``required`` ``new`` is declared not required
    (either spelling may give it) and checked here.
    """
    hidden = "old_" + old.lstrip("-").replace("-", "_")

    def decorator(command: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(command)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            value = kwargs.pop(hidden)
            if value is not None:
                source = click.get_current_context().get_parameter_source(dest)
                if source in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT):
                    raise click.UsageError(f"give {new} or {old} (its old name), not both")
                click.echo(
                    f"cliffmap: note: {old} is now {new}; the old name goes in the next release",
                    err=True,
                )
                kwargs[dest] = value
            if required and kwargs[dest] is None:
                ctx = click.get_current_context()
                param = next(p for p in ctx.command.params if p.name == dest)
                raise click.MissingParameter(ctx=ctx, param=param)
            return command(*args, **kwargs)

        return click.option(old, hidden, hidden=True, default=None, **attrs)(wrapper)

    return decorator
