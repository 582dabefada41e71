"""Readers of the fixed-layout observation files, and :func:`read`, which picks one.

Every reader returns a validated observations table (see
:mod:`cliffmap.observations`): ``time [s], x, y [m], theta [rad, [0, 2π) ccw
from +x], speed [m/s]`` plus ``track_id`` or ``station_id``, indexed by the
1-based line of the file (``"row"``), with ``attrs`` ``sensor``, ``period``
[s], ``dequantized``, ``format`` and ``source``.  Every problem with the file
is an :class:`~cliffmap.errors.InputError` naming the file, row and column.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from cliffmap.errors import InputError
from cliffmap.io.observations._common import (
    PEDESTRIAN_MAX_SPEED,
    choice,
    finish,
    flag,
    positive,
    seed,
)
from cliffmap.io.observations.detect import detect_format, refuse_map
from cliffmap.io.observations.edinburgh import read_edinburgh
from cliffmap.io.observations.generic import read_generic_csv
from cliffmap.io.observations.rosbag import read_rosbag
from cliffmap.io.observations.tables import (
    column_namer,
    first_line,
    pick_layout,
    read_table,
    require,
    whole_numbers,
)
from cliffmap.io.observations.text import read_text
from cliffmap.observations import dequantize as dequantize_values
from cliffmap.observations import estimate_period, from_velocity_components, velocities_from_tracks

__all__ = [
    "FORMATS",
    "read",
    "read_atc",
    "read_eth_ucy",
    "read_station",
    "read_thor",
    "read_thor_magni",
]

SPEED_ANGLE = ("time", "person_id", "x", "y", "speed", "motion_angle")
"""ATC 1 Hz and THÖR / CLiFF-LHMP: s, integer id, m, m, m/s, rad."""

ATC_FULL = ("time", "person_id", "x", "y", "z", "velocity", "motion_angle", "facing_angle")
"""Original ATC files: s, integer id, mm, mm, mm, mm/s, rad, rad."""

OBSMAT = ("frame", "pedestrian_id", "pos_x", "pos_z", "pos_y", "v_x", "v_z", "v_y")
"""ETH/UCY ``obsmat.txt``: frame, id, m, m, m, m/s, m/s, m/s (z is height, unused)."""

STATION = ("time", "x", "y", "u", "v", "location_id")
"""Wind stations (Wada et al. 2010): time, m, m, m/s, m/s, integer id."""

MAGNI = ("Time", "ag_id", "x", "y", "speed", "x_speed", "y_speed")
"""The THÖR-MAGNI columns used (of its header): s, id, m, m, m/s, m/s, m/s."""

ANNOTATION_STEP = 0.4
"""ETH/UCY annotation interval in s (2.5 fps, per the datasets' ``info.txt``)."""


def _headerless(
    path: str | Path, layouts: Sequence[Sequence[str]], delimiter: str | None = ","
) -> pd.DataFrame:
    """A headerless table whose layout is chosen by the field count of its first line."""
    text = read_text(path, column_namer(delimiter, layouts))
    names = pick_layout(first_line(text), layouts, delimiter)
    return read_table(text, path, names=names, delimiter=delimiter)


def _from_speed_angle(
    table: pd.DataFrame,
    path: object,
    fmt: str,
    *,
    speed: str = "speed",
    metres_per_unit: float = 1.0,
    max_speed: object = PEDESTRIAN_MAX_SPEED,
) -> pd.DataFrame:
    """Observations from a table with the file's own speed and motion angle columns."""
    angle = table["motion_angle"].to_numpy()
    require(
        np.abs(angle) <= 2 * np.pi,
        table,
        path,
        "motion_angle",
        "angle outside [-2π, 2π] rad (degrees?)",
    )
    require(table[speed].to_numpy() >= 0, table, path, speed, "negative speed")
    frame = pd.DataFrame(
        {
            "time": table["time"],
            "x": table["x"] * metres_per_unit,
            "y": table["y"] * metres_per_unit,
            "theta": angle,
            "speed": table[speed] * metres_per_unit,
            "track_id": whole_numbers(table, "person_id", path),
        },
        index=table.index,
    )
    return finish(frame, path, fmt, max_speed=positive("max_speed", max_speed, path))


def read_atc(path: str | Path, *, max_speed: float = PEDESTRIAN_MAX_SPEED) -> pd.DataFrame:
    """Read an ATC shopping-centre tracking file (Brščić et al. 2013), headerless CSV.

    Two layouts, told apart by the number of fields of the first line:

    * 6 fields, the 1 Hz subsets: ``time [s], person_id, x [m], y [m],
      speed [m/s], motion_angle [rad]``;
    * 8 fields, the original files: ``time [s], person_id, x, y, z [mm],
      velocity [mm/s], motion_angle, facing_angle [rad]``.

    The file's own speed and motion angle are used (no differencing); the
    angle (``atan2`` convention, counter-clockwise from +x) is wrapped to
    ``[0, 2π)``.  ``track_id`` is the person id, ``period`` the median time
    step within a track.  Rows faster than ``max_speed`` (m/s) are tracker
    glitches: dropped, and counted in ``attrs["dropped"]``.

    Parameters
    ----------
    path : str or pathlib.Path
        The file (``.gz`` is decompressed).
    max_speed : float
        Faster rows (m/s) are dropped as tracker glitches.

    Raises
    ------
    InputError
        Bad line, non-number, non-finite value, negative speed, an angle outside
        ``[-2π, 2π]`` (degrees) or a non-integer id, naming file, row and column.
    """
    table = _headerless(path, (SPEED_ANGLE, ATC_FULL))
    if "velocity" in table:
        return _from_speed_angle(
            table, path, "atc", speed="velocity", metres_per_unit=1e-3, max_speed=max_speed
        )
    return _from_speed_angle(table, path, "atc", max_speed=max_speed)


def read_thor(path: str | Path, *, max_speed: float = PEDESTRIAN_MAX_SPEED) -> pd.DataFrame:
    """Read a THÖR trajectory file as pre-processed by CLiFF-LHMP, headerless CSV.

    Columns ``time [s from run start], person_id, x [m], y [m], speed [m/s],
    motion_angle [rad]`` (the layout of the ATC 1 Hz files; rows may be
    grouped by person rather than sorted by time).  Zero speed rows ("standing
    still") are kept; rows faster than ``max_speed`` are dropped, as in
    :func:`read_atc` (the THÖR3 run has two, at 432 and 189 m/s).  Errors as
    :func:`read_atc`.

    Parameters
    ----------
    path, max_speed
        As in :func:`read_atc`.
    """
    table = _headerless(path, (SPEED_ANGLE,))
    return _from_speed_angle(table, path, "thor", max_speed=max_speed)


MAGNI_MAX_SPEED = 4.5
"""Default jump threshold of THÖR-MAGNI, m/s (as for Edinburgh: walking stays below)."""

MAGNI_MAX_GAP = 1.0
"""Default gap (s) that ends a THÖR-MAGNI track: 2.5 samples at 2.5 Hz."""


def read_thor_magni(
    path: str | Path, *, max_speed: float = MAGNI_MAX_SPEED, max_gap: float = MAGNI_MAX_GAP
) -> pd.DataFrame:
    """Read a THÖR-MAGNI CSV (Schreiter et al. 2024) with a header.

    Uses the columns ``Time [s], ag_id, x, y [m]``; the others (``speed``,
    ``x_speed``, ``y_speed``, ``theta_delta``, ``data_label``) are checked
    but not used.  The file's velocity is the backward difference
    ``(p_i - p_{i-1}) / dt`` placed at ``p_i``, and each recording's first
    row of an agent carries a made-up zero velocity; so velocities are
    recomputed by :func:`~cliffmap.observations.velocities_from_tracks`
    (the same differences, placed at the midpoint of the step as for every
    other format), per agent and recording.  The recordings of several days
    share one clock and the helmet ids, joined by steps of 0.01 s: a step
    shorter than half the sampling period or longer than ``max_gap`` starts
    a new track.  ``track_id`` is the agent id and the track's number
    (e.g. ``"Helmet_1:3"``).

    Parameters
    ----------
    path : str or pathlib.Path
        The file (``.gz`` is decompressed).
    max_speed : float
        Steps faster than this (m/s) are tracking jumps and give no velocity
        (the files hold steps of up to 14 m/s).
    max_gap : float
        Longer steps (s) end a track and give no velocity.

    Raises
    ------
    InputError
        A missing column, bad line, non-number, non-finite value or negative
        speed, naming file, row and column.
    """
    text = read_text(path, column_namer(","))
    numeric = [name for name in MAGNI if name != "ag_id"]
    table = read_table(text, path, required=MAGNI, numeric=numeric)
    require(table["speed"].to_numpy() >= 0, table, path, "speed", "negative speed")
    tracks = pd.DataFrame(
        {"track_id": table["ag_id"], "time": table["Time"], "x": table["x"], "y": table["y"]},
        index=table.index,
    ).sort_values(["track_id", "time"], kind="stable")
    period = estimate_period(tracks["time"], tracks["track_id"])
    step = tracks.groupby("track_id", sort=False)["time"].diff().to_numpy()
    gap = positive("max_gap", max_gap, path)
    new_segment = ~((step >= 0.5 * period) & (step <= gap))  # NaN (first row) starts one too
    segment = np.cumsum(new_segment)
    tracks["track_id"] = tracks["track_id"].astype(str) + ":" + segment.astype(str)
    frame = velocities_from_tracks(tracks, max_speed=positive("max_speed", max_speed, path))
    if len(frame) == 0:
        raise InputError("no two consecutive rows of one agent: no velocity", path)
    return finish(frame.sort_index(), path, "thor-magni", period=period)


def read_eth_ucy(path: str | Path, *, frame_rate: float | None = None) -> pd.DataFrame:
    """Read an ETH/UCY ``obsmat.txt`` (whitespace separated, metres, m/s).

    Columns ``frame, pedestrian_id, pos_x, pos_z, pos_y, v_x, v_z, v_y``;
    ``x = pos_x``, ``y = pos_y``, velocity ``(v_x, v_y)`` (z is the height,
    unused).

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    frame_rate : float, optional
        Video frames per second; ``time = frame / frame_rate``.  Default:
        inferred so that the median frame step within a pedestrian is the
        0.4 s annotation interval (15 fps for ``seq_eth``, 25 elsewhere).

    Raises
    ------
    InputError
        Bad line, non-number, non-finite value or non-integer id, naming file,
        row and column; or a bad ``frame_rate``.
    """
    table = _headerless(path, (OBSMAT,), delimiter=None)
    pedestrian = whole_numbers(table, "pedestrian_id", path)
    frames = table["frame"].to_numpy()
    if frame_rate is None:
        frame_rate = estimate_period(frames, pedestrian) / ANNOTATION_STEP
    frame_rate = positive("frame_rate", frame_rate, path)
    theta, speed = from_velocity_components(table["v_x"], table["v_y"])
    frame = pd.DataFrame(
        {
            "time": frames / frame_rate,
            "x": table["pos_x"],
            "y": table["pos_y"],
            "theta": theta,
            "speed": speed,
            "track_id": pedestrian,
        },
        index=table.index,
    )
    return finish(frame, path, "eth-ucy")


def read_station(
    path: str | Path,
    *,
    time_unit: str = "ms",
    resolution: float = 0.01,
    dequantize: bool = True,
    random_state: int | np.random.Generator | None = 0,
) -> pd.DataFrame:
    """Read wind measurements at fixed stations (Wada et al. 2010), headerless CSV.

    Columns ``time, x [m], y [m], u [m/s], v [m/s], location_id``; ``theta``,
    ``speed`` from ``(u, v)``; ``station_id`` is the location id;
    ``attrs["sensor"] = "stations"`` (each station is observed only while it
    is measured), ``period`` the median time step within a station.

    The anemometer reports u and v in steps of 0.01 m/s, with typical speeds
    of 0.05 m/s: undithered, the (θ, ρ) pairs sit on a coarse polar lattice
    and EM fits its points.  So u and v are dithered by uniform ±½
    ``resolution`` (:ref:`def-quantization`, ``docs/definitions.md``); a reading of exactly
    (0, 0) stays "no motion".

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    time_unit : {"ms", "s"}
        Unit of the time column.
    resolution : float
        Step of the u and v readings, m/s.
    dequantize : bool
        Dither u and v (``attrs["dequantized"]`` records it).
    random_state : int or numpy.random.Generator
        Seed of the dithering.

    Raises
    ------
    InputError
        Bad line, non-number, non-finite value or non-integer id, naming file,
        row and column; or an unknown ``time_unit``.
    """
    seconds = choice("time_unit", time_unit, {"s": 1.0, "ms": 1e-3}, path)
    step = positive("resolution", resolution, path)
    dither = flag("dequantize", dequantize, path)
    table = _headerless(path, (STATION,))
    u, v = table["u"].to_numpy(dtype=float), table["v"].to_numpy(dtype=float)
    if dither:
        calm = (u == 0) & (v == 0)
        rng = np.random.default_rng(seed("random_state", random_state, path))
        u, v = dequantize_values(u, step, rng), dequantize_values(v, step, rng)
        u[calm] = v[calm] = 0.0
    theta, speed = from_velocity_components(u, v)
    frame = pd.DataFrame(
        {
            "time": table["time"] * seconds,
            "x": table["x"],
            "y": table["y"],
            "theta": theta,
            "speed": speed,
            "station_id": whole_numbers(table, "location_id", path),
        },
        index=table.index,
    )
    return finish(frame, path, "station", sensor="stations", dequantized=dither)


_READERS: dict[str, Callable[..., pd.DataFrame]] = {
    "csv": read_generic_csv,
    "edinburgh": read_edinburgh,
    "atc": read_atc,
    "thor": read_thor,
    "thor-magni": read_thor_magni,
    "lhmp": read_thor,
    "eth-ucy": read_eth_ucy,
    "station": read_station,
    "rosbag": read_rosbag,
}


def read(path: str | Path, format: str = "auto", **options: object) -> pd.DataFrame:
    """Read an observations file.

    Parameters
    ----------
    path : str or pathlib.Path
        The file (``.gz`` is decompressed transparently).
    format : str
        A key of :data:`FORMATS`; ``"auto"`` detects it (:func:`detect_format`).
    **options
        Options of the format's reader, e.g. ``frame_rate`` for
        ``"edinburgh"`` and ``"eth-ucy"``, the column names and units for
        ``"csv"``, ``time_unit`` for ``"station"``.

    Returns
    -------
    pandas.DataFrame
        A validated observations table (:mod:`cliffmap.observations`), index
        = source line (``"row"``), ``attrs["format"]`` the format used.

    Raises
    ------
    InputError
        Unknown format or option, a map file instead of observations, an
        undetectable format, or any problem in the file.
    """
    if format == "auto":
        format = detect_format(path)
    elif format in _READERS:
        refuse_map(path)
    else:
        raise InputError(f"unknown format {format!r}; choose one of {', '.join(FORMATS)}", path)
    reader = _READERS[format]
    allowed = [
        name
        for name, parameter in inspect.signature(reader).parameters.items()
        if parameter.kind is inspect.Parameter.KEYWORD_ONLY
    ]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise InputError(
            f"format {format!r} has no option {', '.join(unknown)}; "
            f"its options are: {', '.join(allowed) or 'none'}",
            path,
        )
    observations = reader(path, **options)
    observations.attrs["format"] = format
    return observations


FORMATS = {"auto": read, **_READERS}
"""Format name → reader (``"auto"``: :func:`read` itself, which detects it).

``"lhmp"`` is another name for ``"thor"``.  The readers' keyword-only
parameters are the options :func:`read` accepts for that format.
"""
