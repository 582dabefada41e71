"""Reader of a generic CSV file with a header, mapped to observations by options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cliffmap.errors import InputError
from cliffmap.io.observations._common import choice, finish, positive
from cliffmap.io.observations.tables import column_namer, read_table, require, sniff_delimiter
from cliffmap.io.observations.text import read_text
from cliffmap.observations import estimate_period, from_velocity_components, velocities_from_tracks

__all__ = ["read_generic_csv"]

POSITION_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
SPEED_UNITS = {"m/s": 1.0, "mm/s": 1e-3, "km/h": 1 / 3.6}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180}
#: Time columns looked for, in order, when the ``t`` option does not name one.
TIME_COLUMNS = ("t", "time")
ANGLE_CONVENTIONS = {"ccw-from-x": (0.0, 1.0), "cw-from-north": (np.pi / 2, -1.0)}
"""``theta = offset + sign * angle``: compass bearings (0 = +y, 90° = +x) to ccw from +x."""


def _pair(names: dict[str, str | None], path: object) -> bool:
    """Whether both options of a pair are given; InputError if only one is."""
    given = [name for name, value in names.items() if value is not None]
    if len(given) == 1:
        missing = next(name for name in names if name not in given)
        raise InputError(f"option {given[0]} is given but not {missing}", path)
    return bool(given)


def read_generic_csv(
    path: str | Path,
    *,
    x: str = "x",
    y: str = "y",
    t: str | None = None,
    vx: str | None = None,
    vy: str | None = None,
    speed: str | None = None,
    angle: str | None = None,
    track: str | None = None,
    delimiter: str | None = None,
    position_unit: str = "m",
    speed_unit: str = "m/s",
    time_unit: str = "s",
    frame_rate: float | None = None,
    angle_unit: str = "rad",
    angle_convention: str = "ccw-from-x",
    max_speed: float | None = None,
) -> pd.DataFrame:
    """Read a CSV file with a header, naming its columns by options.

    Velocities come from velocity components (``vx`` and ``vy``), or from
    speed and angle (``speed`` and ``angle``), or, when neither pair is given,
    by differencing consecutive positions of each ``track``
    (:func:`~cliffmap.observations.velocities_from_tracks`).

    Parameters
    ----------
    path : str or pathlib.Path
        The file; line 1 is the header.
    x, y : str
        Columns of the position (x right, y up).
    t : str, optional
        Column of the time; default ``t``, else ``time`` (:data:`TIME_COLUMNS`).
    vx, vy : str, optional
        Columns of the velocity components.
    speed, angle : str, optional
        Columns of the speed and the direction of motion.
    track : str, optional
        Column of the track id (kept as text in ``track_id``); needed when
        no velocity columns are given.
    delimiter : str, optional
        Field separator; default: sniffed among ``, ; <tab> |``.
    position_unit : {"m", "cm", "mm"}
    speed_unit : {"m/s", "mm/s", "km/h"}
        Unit of ``speed``, ``vx`` and ``vy``.
    time_unit : {"s", "ms", "us", "ns"}
    frame_rate : float, optional
        The time column counts video frames at this rate (frames per second):
        ``time = t / frame_rate``; not with ``time_unit``.
    angle_unit : {"rad", "deg"}
        Angles outside ±2π rad (±360°) are an error.
    angle_convention : {"ccw-from-x", "cw-from-north"}
        ``"ccw-from-x"``: mathematical, counter-clockwise from +x;
        ``"cw-from-north"``: compass bearing, clockwise from +y.
    max_speed : float, optional
        When differencing tracks: steps faster than this (m/s) are jumps and
        give no velocity.

    Returns
    -------
    pandas.DataFrame
        Validated observations (SI units, ``theta`` in ``[0, 2π)`` ccw from
        +x), index = line in the file, ``period`` = median time step within a
        track (or between distinct times without ``track``).

    Raises
    ------
    InputError
        Unknown unit or convention, inconsistent options, a missing column,
        bad line, non-number, non-finite value, negative speed or out-of-range
        angle, naming the file, row and column.
    """
    metres = choice("position_unit", position_unit, POSITION_UNITS, path)
    metres_per_second = choice("speed_unit", speed_unit, SPEED_UNITS, path)
    seconds = choice("time_unit", time_unit, TIME_UNITS, path)
    if frame_rate is not None:
        if time_unit != "s":
            raise InputError("give frame_rate or time_unit, not both", path)
        seconds = 1.0 / positive("frame_rate", frame_rate, path)
    radians = choice("angle_unit", angle_unit, ANGLE_UNITS, path)
    offset, sign = choice("angle_convention", angle_convention, ANGLE_CONVENTIONS, path)
    components = _pair({"vx": vx, "vy": vy}, path)
    polar = _pair({"speed": speed, "angle": angle}, path)
    if components and polar:
        raise InputError("give either vx and vy or speed and angle, not both", path)
    if not (components or polar or track):
        raise InputError(
            "no velocity: give vx and vy, or speed and angle, or a track column to difference",
            path,
        )
    if max_speed is not None:
        max_speed = positive("max_speed", max_speed, path)
    pair = (vx, vy) if components else (speed, angle) if polar else ()
    velocity = [name for name in pair if name is not None]  # both or neither (_pair)
    text = read_text(
        path, lambda before: column_namer(delimiter or sniff_delimiter(before))(before)
    )
    if t is None:  # the first of TIME_COLUMNS the header has (else the reader names "t")
        header = text.split("\n", 1)[0].split(delimiter or sniff_delimiter(text))
        t = next((c for c in TIME_COLUMNS if c in {h.strip() for h in header}), TIME_COLUMNS[0])
    numeric = [t, x, y, *velocity]
    table = read_table(
        text,
        path,
        required=numeric + ([track] if track else []),
        numeric=numeric,
        delimiter=delimiter or sniff_delimiter(text),
    )
    frame = pd.DataFrame(
        {"time": table[t] * seconds, "x": table[x] * metres, "y": table[y] * metres},
        index=table.index,
    )
    if track:
        frame["track_id"] = table[track]
    if components:
        frame["theta"], frame["speed"] = from_velocity_components(
            table[vx] * metres_per_second, table[vy] * metres_per_second
        )
        return finish(frame, path, "csv")
    if polar:
        assert speed is not None  # _pair: both or neither
        assert angle is not None
        limit = 2 * np.pi / radians
        require(
            np.abs(table[angle].to_numpy()) <= limit,
            table,
            path,
            angle,
            f"angle outside ±{limit:.6g} {angle_unit} (wrong angle_unit?)",
        )
        require(table[speed].to_numpy() >= 0, table, path, speed, "negative speed")
        frame["theta"] = offset + sign * table[angle] * radians
        frame["speed"] = table[speed] * metres_per_second
        return finish(frame, path, "csv")
    period = estimate_period(frame["time"].to_numpy(), frame["track_id"].to_numpy())
    observations = velocities_from_tracks(frame, max_speed=max_speed)
    return finish(observations, path, "csv", period=period)
