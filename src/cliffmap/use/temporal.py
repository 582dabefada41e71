r"""Time-of-day maps: one CLiFF-map per clock window, queried at a time.

Flow depends on the hour (a shopping centre at opening and at lunch).
:class:`TimeOfDayMaps` cuts one observations table into windows of the clock
and builds a map of each, all on one grid.

Time base.  The time of day of an observation is
:math:`\tau = (t + \text{utc\_offset}) \bmod 86400` s, with ``t`` the table's
``time`` column: for Unix epoch times (ATC) ``utc_offset`` is the local
offset from UTC (Osaka: +9 h = 32400 s) and τ is the local clock time; for
times counted from the start of a recording, τ is time since the start
(modulo a day).  Window ``w`` covers :math:`\tau \in [w\,\Delta, (w + 1)\Delta)`
with Δ the window length, aligned to midnight; a last window shorter than Δ
ends at midnight.  Only windows holding observations get a map.

The maps live in one :class:`xarray.Dataset` with a leading ``window``
dimension (coordinate ``window_start``, s of day), components padded to the
widest window; each window's ``total_time`` becomes a variable.  The file is
netCDF-4 with ``format = "cliffmap-timeofday"``, written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr
from numpy.typing import ArrayLike, NDArray

from cliffmap.build.driver import build_map
from cliffmap.errors import InputError, MapFormatError
from cliffmap.grid import Grid
from cliffmap.io.maps.netcdf import check_layout, read_netcdf, write_netcdf
from cliffmap.map import CliffMap
from cliffmap.observations import estimate_period, validate

__all__ = ["DAY", "FORMAT", "TimeOfDayMaps", "load_any", "load_map", "pick_window", "time_of_day"]

#: Seconds in a day.
DAY = 86400.0

#: ``format`` attribute of a time-of-day file.
FORMAT = "cliffmap-timeofday"


def time_of_day(time: ArrayLike, utc_offset: float = 0.0) -> NDArray[np.float64]:
    r""":math:`\tau = (t + \text{utc\_offset}) \bmod 86400`, s (module docstring).

    Parameters
    ----------
    time : array_like
        Times, s (Unix epoch or any base that starts at a midnight).
    utc_offset : float
        Seconds added before taking the remainder (local time from UTC).
    """
    return np.mod(np.asarray(time, dtype=float) + utc_offset, DAY)


class TimeOfDayMaps:
    """One CLiFF-map per window of the clock (module docstring).

    Parameters
    ----------
    dataset : xarray.Dataset
        Maps stacked along ``window``, as built by :meth:`build`.
    """

    def __init__(self, dataset: xr.Dataset) -> None:
        self.dataset = dataset

    @classmethod
    def build(
        cls,
        observations: pd.DataFrame,
        window: float,
        *,
        utc_offset: float = 0.0,
        step: float = 0.5,
        radius: float = 0.5,
        bounds: tuple[float, float, float, float] | None = None,
        **build_options: Any,
    ) -> TimeOfDayMaps:
        """Build a map for every window of ``window`` seconds that holds observations.

        Every map has the grid of the whole table (``bounds``, default its
        extent) and the sensor period of the whole table; other options go to
        :func:`cliffmap.build_map`.  With ``progress``, each window's bar is
        labelled with the window and its place (``fitting 09:00-10:00 (1/11)``).

        Parameters
        ----------
        observations : pandas.DataFrame
            The whole table (:mod:`cliffmap.observations`).
        window : float
            Window length, s; a divisor of the day is usual (3600: one map per hour).
        utc_offset : float
            Seconds added to ``time`` before taking the time of day
            (:func:`time_of_day`).
        step, radius : float
            Grid spacing and association radius, m.
        bounds : (x_min, x_max, y_min, y_max), optional
            Extent of the common grid; default the table's extent.
        **build_options
            Keywords of :func:`cliffmap.build_map`.
        """
        if not (np.isfinite(window) and 0 < window <= DAY):
            raise InputError(f"window must be in (0, 86400] s, not {window}", column="window")
        obs = validate(observations)
        if bounds is None:
            grid = Grid.covering(
                obs["x"].to_numpy(), obs["y"].to_numpy(), step, build_options.get("max_locations")
            )
            bounds = (grid.x.min(), grid.x.max(), grid.y.min(), grid.y.max())
        period = build_options.pop("period", obs.attrs.get("period"))
        if period is None:
            group = next((obs[c].to_numpy() for c in ("track_id", "station_id") if c in obs), None)
            period = estimate_period(obs["time"].to_numpy(), group)
        index = np.floor(time_of_day(obs["time"].to_numpy(), utc_offset) / window).astype(int)
        windows = np.unique(index)
        maps = {
            int(w): build_map(
                obs[index == w],
                step,
                radius,
                bounds=bounds,
                period=period,
                label=f"fitting {_clock(w * window)}-{_clock(min((w + 1) * window, DAY))} "
                f"({k}/{windows.size})",
                **build_options,
            )
            for k, w in enumerate(windows, start=1)
        }
        return cls.stack(maps, window, utc_offset)

    @classmethod
    def stack(cls, maps: dict[int, CliffMap], window: float, utc_offset: float) -> TimeOfDayMaps:
        """Stack maps on one grid, keyed by window number, along ``window``.

        Parameters
        ----------
        maps : dict of int to CliffMap
            Maps on one grid, keyed by window number (start = number × ``window``).
        window : float
            Window length, s.
        utc_offset : float
            The offset the windows were taken with, s.
        """
        width = max(m.dataset.sizes["component"] for m in maps.values())
        parts = []
        for m in maps.values():
            ds = m.dataset.copy()
            ds["total_time"] = float(ds.attrs.pop("total_time"))
            pad = width - ds.sizes["component"]
            ds = ds.pad(component=(0, pad))
            ds["weight"] = ds["weight"].fillna(0.0)
            ds["n_components"] = ds["n_components"].astype(np.int64)
            parts.append(ds)
        stacked = xr.concat(parts, dim="window", combine_attrs="drop_conflicts")
        stacked = stacked.assign_coords(
            window_start=("window", window * np.asarray(list(maps), dtype=float))
        )
        stacked["window_start"].attrs.update(
            {"units": "s", "long_name": "start of the window, time of day (time_base)"}
        )
        stacked["total_time"].attrs.update(
            {"units": "s", "long_name": "total time T_t of the window's recording"}
        )
        stacked.attrs.update(
            {
                "format": FORMAT,
                "window": float(window),
                "utc_offset": float(utc_offset),
                "time_base": "time of day = (time + utc_offset) mod 86400 s",
            }
        )
        return cls(stacked)

    # ------------------------------------------------------------- queries
    @property
    def window_starts(self) -> NDArray[np.float64]:
        """Start of each window that has a map, s of day."""
        return self.dataset["window_start"].to_numpy()

    @property
    def labels(self) -> list[str]:
        """Each window's span of the clock, ``"HH:MM-HH:MM"`` (``"09:00-10:00"``).

        Seconds are added (``"HH:MM:SS"``) where a bound is not a whole
        minute; the last window of the day ends at ``"24:00"``.
        """
        window = float(self.dataset.attrs["window"])
        return [
            f"{_clock(start)}-{_clock(min(start + window, DAY))}" for start in self.window_starts
        ]

    def window_index(self, time: ArrayLike) -> NDArray[np.int64]:
        """Index along ``window`` of the map answering at each time; -1 where none does.

        Parameters
        ----------
        time : array_like
            Times in the table's time base, s.
        """
        window = float(self.dataset.attrs["window"])
        tod = time_of_day(time, float(self.dataset.attrs["utc_offset"]))
        number = np.floor(tod / window)
        starts = np.round(self.window_starts / window)
        where = np.searchsorted(starts, number).clip(0, starts.size - 1)
        return np.where(starts[where] == number, where, -1)

    def map_at_index(self, index: int) -> CliffMap:
        """The map of the ``index``-th window, as a plain :class:`CliffMap`.

        Parameters
        ----------
        index : int
            Position along the ``window`` dimension.
        """
        ds = self.dataset.isel(window=index)
        start = float(ds["window_start"])
        ds = ds.drop_vars(["window_start", "total_time"])
        width = int(ds["n_components"].max())
        ds = ds.isel(component=slice(0, width))
        ds.attrs = {k: v for k, v in self.dataset.attrs.items() if k != "time_base"}
        ds.attrs.update(
            {
                "format": "cliffmap",
                "total_time": float(self.dataset["total_time"][index]),
                "window_start": start,
            }
        )
        return CliffMap(ds)

    def at(self, time: float) -> CliffMap:
        """The map of the window holding ``time`` (same time base as the table).

        Parameters
        ----------
        time : float
            A time in the table's time base, s.

        Raises
        ------
        KeyError
            No observations fell in that window.
        """
        index = int(self.window_index(time))
        if index < 0:
            raise KeyError(f"no map for the window of time {time}")
        return self.map_at_index(index)

    def logpdf(
        self, time: ArrayLike, x: ArrayLike, y: ArrayLike, theta: ArrayLike, speed: ArrayLike
    ) -> NDArray[np.float64]:
        """Log-density of ``(theta, speed)`` at ``(x, y)`` under the map of each time's window.

        Broadcast; NaN where the window has no map or the location no mixture
        (:meth:`CliffMap.logpdf`, nearest location).

        Parameters
        ----------
        time : array_like
            Times in the table's time base, s.
        x, y : array_like
            Points, m.
        theta, speed : array_like
            Velocities (θ rad, ρ m/s).
        """
        arrays = np.broadcast_arrays(*map(np.asarray, (time, x, y, theta, speed)))
        t, px, py, th, sp = (a.ravel() for a in arrays)
        index = self.window_index(t)
        out = np.full(t.size, np.nan)
        for k in np.unique(index[index >= 0]):
            sel = index == k
            out[sel] = self.map_at_index(int(k)).logpdf(px[sel], py[sel], th[sel], sp[sel])
        return out.reshape(arrays[0].shape)

    # --------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write all windows to one netCDF-4 file, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            The netCDF file to write.
        """
        return write_netcdf(self.dataset, Path(path))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TimeOfDayMaps:
        """Read a file written by :meth:`save`; every window's map is checked like a map file.

        Parameters
        ----------
        path : str or os.PathLike
            A file written by :meth:`save`.
        """
        path = Path(path)
        ds = read_netcdf(path)
        if ds.attrs.get("format") != FORMAT:
            raise MapFormatError(f"not a time-of-day map file (no format='{FORMAT}')", path)
        return cls._checked(ds, path)

    @classmethod
    def _checked(cls, ds: xr.Dataset, path: Path) -> TimeOfDayMaps:
        """The maps of a time-of-day file's dataset, every window checked like a map file."""
        maps = cls(ds)
        for index in range(ds.sizes.get("window", 0)):
            check_layout(maps.map_at_index(index).dataset, path)
        return maps

    def __repr__(self) -> str:
        hours = ", ".join(f"{s / 3600:g}" for s in self.window_starts)
        window = float(self.dataset.attrs["window"])
        return f"<TimeOfDayMaps: {self.window_starts.size} windows of {window:g} s, at h {hours}>"


def load_any(path: str | os.PathLike[str]) -> CliffMap | TimeOfDayMaps:
    """The map of a map file, or the maps of a time-of-day file, reading the file once.

    Parameters
    ----------
    path : str or os.PathLike
        A file written by :meth:`CliffMap.save` or :meth:`TimeOfDayMaps.save`.

    Returns
    -------
    CliffMap or TimeOfDayMaps
        Whichever the file holds (its ``format`` attribute), checked as
        :func:`cliffmap.load` and :meth:`TimeOfDayMaps.load` check it.

    Raises
    ------
    MapFormatError
        The file is missing, not netCDF, or neither kind of map file.
    """
    path = Path(path)
    ds = read_netcdf(path)
    if ds.attrs.get("format") == FORMAT:
        return TimeOfDayMaps._checked(ds, path)
    check_layout(ds, path)
    return CliffMap(ds)


def pick_window(
    loaded: CliffMap | TimeOfDayMaps, window: str | None, path: str | os.PathLike[str]
) -> CliffMap:
    """The one map a command works on: ``loaded`` itself, or its window ``window``.

    Parameters
    ----------
    loaded : CliffMap or TimeOfDayMaps
        What :func:`load_any` read from ``path``.
    window : str or None
        ``--window``: a window's label (``09:00-10:00``), start (``09:00``)
        or index; required for, and only for, a time-of-day file.
    path : str
        The file, for the messages.

    Raises
    ------
    InputError
        No ``--window`` for a time-of-day file, one that names no window
        (both list the windows), or ``--window`` for a single map.
    """
    if not isinstance(loaded, TimeOfDayMaps):
        if window is not None:
            raise InputError("--window is for time-of-day map files; this file is one map", path)
        return loaded
    labels = loaded.labels
    available = ", ".join(f"{k} ({label})" for k, label in enumerate(labels))
    if window is None:
        raise InputError(
            f"a time-of-day map file of {len(labels)} windows; pick one with --window "
            f"(windows: {available})",
            path,
        )
    index = _window_number(window.strip(), labels, loaded.window_starts)
    if index is None:
        raise InputError(f"no window {window!r} (windows: {available})", path)
    return loaded.map_at_index(index)


def _window_number(text: str, labels: list[str], starts: Any) -> int | None:
    """Index of the window ``text`` names (index, label or start ``H:MM[:SS]``), or None."""
    if text.isascii() and text.isdigit():
        return int(text) if int(text) < len(labels) else None
    if text in labels:
        return labels.index(text)
    parts = text.split(":")
    try:
        values = [float(part) for part in parts]
    except ValueError:
        return None
    if not 2 <= len(values) <= 3:
        return None
    seconds = sum(v * unit for v, unit in zip(values, (3600, 60, 1), strict=False))
    hits = np.flatnonzero(np.isclose(starts, seconds, rtol=0, atol=1e-6))
    return int(hits[0]) if hits.size else None


def load_map(path: str | os.PathLike[str], window: str | None = None) -> CliffMap:
    """The map of a map file, or of the window ``window`` of a time-of-day file
    (:func:`pick_window`).

    Parameters
    ----------
    path : str or os.PathLike
        As in :func:`load_any`.
    window : str or None
        As in :func:`pick_window`.
    """
    return pick_window(load_any(path), window, path)


def _clock(seconds: float) -> str:
    """``"HH:MM"`` of ``seconds`` of the day, ``"HH:MM:SS"`` when not a whole minute."""
    hours, rest = divmod(float(seconds), 3600.0)
    minutes, secs = divmod(rest, 60.0)
    text = f"{int(hours):02d}:{int(minutes):02d}"
    return text if secs == 0 else f"{text}:{secs:02g}"
