"""Velocity observations: the table every reader produces and every map is built from.

An observations table is a :class:`pandas.DataFrame` with the columns

==============  =====  =====================================================
column          unit   meaning
==============  =====  =====================================================
``time``        s      when the velocity was observed
``x``, ``y``    m      where (x right, y up)
``theta``       rad    orientation of motion, ``[0, 2π)``, counter-clockwise
                       from +x
``speed``       m/s    ``>= 0``; ``0`` means "observed, no motion"
``track_id``           optional: the tracked object the velocity belongs to
``station_id``         optional: the fixed measurement point (wind data)
==============  =====  =====================================================

Its index holds the 1-based line of the source file the row came from (name
``"row"``), so that every later check can point at the offending line.  Its
``attrs`` carry what the map needs to know about the sensor:

``sensor``
    ``"fixed"``: one sensor sees the whole area for the whole recording
    (a camera, a lidar; the default for tracks); ``"stations"``: each
    ``station_id`` is observed only while a measurement is being taken there.
``period``
    sampling period of the sensor in s (used to turn sample counts into
    durations for p̄ and q̄, paper eqs. 6–7).
``dequantized``
    whether whole-pixel positions were dithered before differencing.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from cliffmap.circular import wrap_angle
from cliffmap.errors import InputError

__all__ = [
    "ABSURD_POSITION",
    "ABSURD_SPEED",
    "ABSURD_TIME",
    "COLUMNS",
    "EPOCH_START",
    "OPTIONAL_COLUMNS",
    "concatenate",
    "dequantize",
    "estimate_period",
    "from_velocity_components",
    "session_shifts",
    "validate",
    "velocities_from_tracks",
]

COLUMNS = ("time", "x", "y", "theta", "speed")

#: Speeds above this (m/s) are refused by every reader as a unit mistake
#: (mm/s read as m/s, say): nothing this library maps moves that fast.
ABSURD_SPEED = 100.0

#: Coordinates (m) and times (s) beyond these are refused by every reader as a
#: unit or parsing mistake: a billion metres is 25 times around the Earth, and
#: 10¹³ s is 300 000 years (Unix epoch times in ms, 1.7·10¹², are below it).
ABSURD_POSITION = 1e9
ABSURD_TIME = 1e13
OPTIONAL_COLUMNS = ("track_id", "station_id")

#: A session whose first time is at least this (s; 1973-03-03 as a Unix epoch
#: time) has absolute, Unix epoch times; earlier first times are taken as
#: counted from the start of the recording (frame counters, run clocks).
EPOCH_START = 1e8


def _first_bad(mask: np.ndarray, frame: pd.DataFrame) -> int | None:
    """Source row of the first ``True`` in ``mask``, or None."""
    bad = np.flatnonzero(mask)
    if bad.size == 0:
        return None
    return int(frame.index[bad[0]]) if frame.index.name == "row" else int(bad[0]) + 1


def validate(
    frame: pd.DataFrame,
    path: object | None = None,
    *,
    max_speed: float | None = None,
) -> pd.DataFrame:
    """Check an observations table and return it in canonical form.

    Canonical form: the columns of :data:`COLUMNS` as float64 (plus the optional
    id columns present), ``theta`` wrapped to ``[0, 2π)``.

    Parameters
    ----------
    frame : pandas.DataFrame
        Table with at least the columns of :data:`COLUMNS`.
    path : str, optional
        The file the table came from, for error messages.
    max_speed : float, optional
        Speeds above this (m/s) are reported as errors.

    Returns
    -------
    pandas.DataFrame
        A new, validated table; ``frame.attrs`` are kept.

    Raises
    ------
    InputError
        Missing column, empty table, a non-finite value or a negative (or too
        large) speed, naming the file, row and column.
    """
    missing = [c for c in COLUMNS if c not in frame.columns]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)}", path)
    if len(frame) == 0:
        raise InputError("no observations", path)
    out = pd.DataFrame(index=frame.index)
    for name in COLUMNS:
        values = pd.to_numeric(frame[name], errors="coerce").to_numpy(dtype=float)
        row = _first_bad(~np.isfinite(values), frame)
        if row is not None:
            raise InputError("value is missing, not a number or infinite", path, row, name)
        out[name] = values
    limits = [("time", ABSURD_TIME, "s"), ("x", ABSURD_POSITION, "m"), ("y", ABSURD_POSITION, "m")]
    for name, limit, unit in limits:
        values = out[name].to_numpy()
        row = _first_bad(np.abs(values) > limit, frame)
        if row is not None:
            value = values[np.flatnonzero(np.abs(values) > limit)[0]]
            raise InputError(
                f"{value:g} {unit} is beyond ±{limit:g} (wrong units?)", path, row, name
            )
    row = _first_bad(out["speed"].to_numpy() < 0, frame)
    if row is not None:
        raise InputError("negative speed", path, row, "speed")
    if max_speed is not None:
        row = _first_bad(out["speed"].to_numpy() > max_speed, frame)
        if row is not None:
            raise InputError(f"speed above {max_speed:g} m/s (wrong units?)", path, row, "speed")
    out["theta"] = wrap_angle(out["theta"].to_numpy())
    for name in OPTIONAL_COLUMNS:
        if name in frame.columns:
            out[name] = frame[name].to_numpy()
    out.attrs = dict(frame.attrs)
    return out


def estimate_period(time: np.ndarray, group: np.ndarray | None = None) -> float:
    """Sampling period: the median positive step between consecutive samples.

    Parameters
    ----------
    time : array_like
        Sample times in s.
    group : array_like, optional
        Track or station id; steps are taken within each group only.

    Returns
    -------
    float
        The period in s, or ``1.0`` when no positive step exists (a single
        sample per group).
    """
    time = np.asarray(time, dtype=float)
    if group is None:
        steps = np.diff(np.unique(time))
    else:
        order = np.lexsort((time, np.asarray(group)))
        t, g = time[order], np.asarray(group)[order]
        steps = np.diff(t)[g[1:] == g[:-1]]
        steps = steps[steps > 0]
    return float(np.median(steps)) if steps.size else 1.0


def dequantize(values: np.ndarray, resolution: float, rng: np.random.Generator) -> np.ndarray:
    """Undo rounding to a grid of ``resolution`` by adding uniform noise of ±½ step.

    Whole-pixel positions make one-frame velocities take few distinct values;
    dithering restores a continuous distribution (:ref:`def-quantization`, ``docs/definitions.md``).

    Parameters
    ----------
    values : ndarray
        Rounded values (e.g. pixel coordinates).
    resolution : float
        Their rounding step, in the same unit.
    rng : numpy.random.Generator
        Source of the noise.
    """
    return values + rng.uniform(-0.5 * resolution, 0.5 * resolution, size=np.shape(values))


def from_velocity_components(vx: np.ndarray, vy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orientation in ``[0, 2π)`` and speed of velocity vectors (``cart2pol``).

    Parameters
    ----------
    vx, vy : ndarray
        Velocity components, m/s.
    """
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    return wrap_angle(np.arctan2(vy, vx)), np.hypot(vx, vy)


def velocities_from_tracks(
    tracks: pd.DataFrame,
    *,
    max_speed: float | None = None,
    max_gap: float | None = None,
    resolution: float | None = None,
    random_state: int | np.random.Generator | None = None,
) -> pd.DataFrame:
    """Velocities by finite differences of consecutive detections of each track.

    For consecutive detections ``(t0, x0, y0)`` and ``(t1, x1, y1)`` of one
    track, the velocity ``((x1 - x0) / (t1 - t0), (y1 - y0) / (t1 - t0))`` is
    placed at the midpoint ``((t0 + t1) / 2, (x0 + x1) / 2, (y0 + y1) / 2)``;
    the real time step is used, so skipped frames do not bias the speed.

    Parameters
    ----------
    tracks : pandas.DataFrame
        Columns ``track_id, time, x, y``; any order of rows.  Its index is the
        source row.
    max_speed : float, optional
        A step faster than this (m/s) is a tracking jump: it gives no velocity.
    max_gap : float, optional
        A step longer than this (s) is a lost track: it gives no velocity.
    resolution : float, optional
        Positions are whole multiples of this (m), e.g. one pixel: each
        coordinate is dithered by uniform ±½ ``resolution`` before
        differencing (:func:`dequantize`).  A step whose raw displacement is
        exactly zero stays a zero-speed ("no motion") observation.
    random_state : int or numpy.random.Generator, optional
        Seed of the dithering.

    Returns
    -------
    pandas.DataFrame
        Observations (``time, x, y, theta, speed, track_id``), index = source
        row of the later detection.  ``attrs["dropped"]`` counts what was left
        out: duplicate detections, zero time steps, jumps and gaps.

    Notes
    -----
    Duplicate detections (same track, same time, same place) are dropped;
    two detections of one track at the same time but in different places
    (a zero time step) give no velocity between them.
    """
    frame = tracks.reset_index()
    row_name = frame.columns[0]
    duplicate = frame.duplicated(subset=["track_id", "time", "x", "y"]).to_numpy()
    frame = frame.loc[~duplicate]
    order = np.lexsort((frame["time"].to_numpy(), frame["track_id"].to_numpy()))
    frame = frame.iloc[order].reset_index(drop=True)
    tid = frame["track_id"].to_numpy()
    t = frame["time"].to_numpy(dtype=float)
    x = frame["x"].to_numpy(dtype=float)
    y = frame["y"].to_numpy(dtype=float)
    same = tid[1:] == tid[:-1]
    dt = np.diff(t)
    dx, dy = np.diff(x), np.diff(y)
    still = (dx == 0) & (dy == 0)
    if resolution is not None:
        rng = np.random.default_rng(random_state)
        x = dequantize(x, resolution, rng)
        y = dequantize(y, resolution, rng)
        dx, dy = np.diff(x), np.diff(y)
    zero_step = same & (dt == 0)
    keep = same & (dt > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        vx, vy = dx / dt, dy / dt
    speed = np.hypot(vx, vy)
    jump = keep & (speed > (np.inf if max_speed is None else max_speed))
    gap = keep & (dt > (np.inf if max_gap is None else max_gap))
    keep &= ~jump & ~gap
    theta, speed = from_velocity_components(vx[keep], vy[keep])
    if resolution is not None:
        speed[still[keep]] = 0.0
        theta[still[keep]] = 0.0
    out = pd.DataFrame(
        {
            "time": 0.5 * (t[1:] + t[:-1])[keep],
            "x": 0.5 * (x[1:] + x[:-1])[keep],
            "y": 0.5 * (y[1:] + y[:-1])[keep],
            "theta": theta,
            "speed": speed,
            "track_id": tid[1:][keep],
        },
        index=pd.Index(frame[row_name].to_numpy()[1:][keep], name="row"),
    )
    out.attrs = dict(tracks.attrs)
    out.attrs["dropped"] = {
        "duplicate detections": int(duplicate.sum()),
        "zero time steps": int(zero_step.sum()),
        "jumps": int(jump.sum()),
        "gaps": int(gap.sum()),
    }
    return out


def session_shifts(spans: list[tuple[float, float]], periods: list[float]) -> list[float]:
    """How much :func:`concatenate` moves the clock of each session.

    Sessions with Unix epoch times (first time at least :data:`EPOCH_START`)
    keep them: they share one clock, so overlapping sessions (the train and
    test halves of one hour) stay together and the time of day stays right.
    Each other session (its clock counted from the start of its recording)
    is moved to start one of its periods after the latest end so far: after
    the end of every epoch-time session, and of the moved sessions before it
    (the first one stays where it is when no session has epoch times).

    Parameters
    ----------
    spans : list of (float, float)
        First and last time of each session, s.
    periods : list of float
        Sampling period of each session, s.

    Returns
    -------
    list of float
        The shift of each session, s (0 for the sessions that keep their clock).
    """
    epoch = [start >= EPOCH_START for start, _ in spans]
    ends = [stop for (_, stop), absolute in zip(spans, epoch, strict=True) if absolute]
    end = max(ends) if ends else None
    shifts = []
    for (start, stop), period, absolute in zip(spans, periods, epoch, strict=True):
        shift = 0.0 if absolute or end is None else end + period - start
        if not absolute:
            end = stop + shift
        shifts.append(shift)
    return shifts


def concatenate(frames: list[pd.DataFrame]) -> pd.DataFrame:
    """Join observation tables of several recordings (sessions) into one.

    Sessions with Unix epoch times keep them; each session whose clock is
    counted from the start of its recording is shifted to start one period
    after the sessions before it end (:func:`session_shifts`): sessions from
    a camera whose clock restarts every day then add up to the total
    recording time instead of overlapping, which keeps T_m, T_o and T_t
    (eqs. 6–7) right.  (Epoch-time sessions hours apart keep the hours
    between them: a fixed sensor's T_t counts them.)  The shifts are kept in
    ``attrs["shifts"]``.  Track and station ids are made distinct per session.

    Parameters
    ----------
    frames : list of pandas.DataFrame
        Validated observation tables, one per session.

    Raises
    ------
    InputError
        The sessions come from different kinds of sensor.
    """
    if len(frames) == 1:
        return frames[0]
    sensors = {f.attrs.get("sensor", "fixed") for f in frames}
    if len(sensors) > 1:
        raise InputError(f"cannot combine inputs of different sensors: {sorted(sensors)}")
    periods = [float(f.attrs.get("period", 1.0)) for f in frames]
    spans = [(float(f["time"].min()), float(f["time"].max())) for f in frames]
    shifts = session_shifts(spans, periods)
    shifted = []
    for k, (frame, shift) in enumerate(zip(frames, shifts, strict=True)):
        frame = frame.copy()
        if shift:
            frame["time"] += shift
        for column in OPTIONAL_COLUMNS:
            if column in frame:
                frame[column] = [f"{k}:{v}" for v in frame[column]]
        shifted.append(frame)
    out = pd.concat(shifted)
    out.attrs = dict(frames[0].attrs)
    out.attrs["period"] = min(periods)
    out.attrs["source"] = ";".join(str(f.attrs.get("source", "")) for f in frames)
    out.attrs["dequantized"] = all(bool(f.attrs.get("dequantized")) for f in frames)
    out.attrs["shifts"] = shifts
    return out
