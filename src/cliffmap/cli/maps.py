"""The maps a command reads, and how a command describes them."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cliffmap.cli._common import numbers
from cliffmap.cli.inputs import read_inputs
from cliffmap.errors import InputError
from cliffmap.io import FORMAT_NAMES

if TYPE_CHECKING:
    import pandas as pd


def read_occupancy(path: str | None) -> Any:
    """The occupancy grid of ``--occupancy`` (None without it)."""
    from cliffmap.occupancy import OccupancyGrid

    return None if path is None else OccupancyGrid.from_yaml(path)


def occupancy_note(cliffmap: Any) -> str | None:
    """How many locations an occupancy grid skipped (occupied) or left unknown, or None."""
    from cliffmap.occupancy import OCCUPIED, UNKNOWN

    if "occupancy" not in cliffmap.dataset:
        return None
    state = cliffmap.dataset["occupancy"].to_numpy()
    return (
        f"{int((state == OCCUPIED).sum())} locations in occupied cells skipped, "
        f"{int((state == UNKNOWN).sum())} in unknown cells (treated as free)"
    )


def summary_line(cliffmap: Any) -> str:
    """One line: locations, fitted locations, components."""
    n = cliffmap.dataset["n_components"].to_numpy()
    fitted = n[n > 0]
    mean = float(fitted.mean()) if fitted.size else 0.0
    return (
        f"{n.size} locations, {fitted.size} with a distribution, "
        f"{mean:.2f} components per fitted location"
    )


def describe(cliffmap: Any) -> dict[str, Any]:
    """The facts `cliffmap info` prints, as a dictionary."""
    ds = cliffmap.dataset
    n = ds["n_components"].to_numpy()
    p = ds["motion_probability"].to_numpy()
    q = ds["observation_ratio"].to_numpy()
    counts = np.bincount(n)
    shape = cliffmap.grid_shape
    step = ds.attrs.get("step")
    step = None if step is None or not np.isfinite(float(step)) else float(step)
    return {
        "locations": int(n.size),
        "grid": "none (explicit locations)" if shape is None else f"{shape[1]} x {shape[0]}",
        "step_m": step,
        "radius_m": ds.attrs.get("radius"),
        "x_range_m": [float(cliffmap.x.min()), float(cliffmap.x.max())],
        "y_range_m": [float(cliffmap.y.min()), float(cliffmap.y.max())],
        "fitted_locations": int((n > 0).sum()),
        "components_per_location": {str(k): int(c) for k, c in enumerate(counts) if c},
        "mean_components_per_fitted_location": float(n[n > 0].mean()) if (n > 0).any() else 0.0,
        "motion_probability_range": [float(np.nanmin(p)), float(np.nanmax(p))],
        "observation_ratio_range": [float(np.nanmin(q)), float(np.nanmax(q))],
        # an observation within the radius of several locations counts at each
        "observations_at_locations": int(ds["n_observations"].to_numpy().clip(0).sum()),
        "sensor": ds.attrs.get("sensor"),
        "total_time_s": ds.attrs.get("total_time"),
        "dequantized": bool(ds.attrs.get("dequantized", 0)),
        "source": ds.attrs.get("source"),
        "format_version": ds.attrs.get("format_version"),
    }


def short(value: Any) -> str:
    """A fact as `info` prints it: floats to 6 significant digits (0.4, not 0.39999999999999997)."""
    if isinstance(value, float | np.floating):
        return f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(short(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {short(v)}" for k, v in value.items()) + "}"
    return str(value)


def describe_windows(maps: Any) -> dict[str, Any]:
    """The facts `cliffmap info` prints of a time-of-day map file, as a dictionary.

    Parameters
    ----------
    maps : cliffmap.use.temporal.TimeOfDayMaps

    Returns
    -------
    dict
        What all windows share (grid, step, ...; :func:`describe`), the
        overall observations and time, and under ``"windows"`` each window's
        index, label, start and the rest of its :func:`describe`.
    """
    per_window = [describe(maps.map_at_index(k)) for k in range(len(maps.window_starts))]
    shared = ("locations", "grid", "step_m", "radius_m", "x_range_m", "y_range_m")
    shared += ("sensor", "dequantized", "source", "format_version")
    return {
        "format": "time-of-day maps",
        "window_s": float(maps.dataset.attrs["window"]),
        "utc_offset_s": float(maps.dataset.attrs["utc_offset"]),
        "time_base": maps.dataset.attrs.get("time_base"),
        **{key: per_window[0][key] for key in shared},
        "observations_at_locations": sum(f["observations_at_locations"] for f in per_window),
        "total_time_s": float(sum(facts["total_time_s"] for facts in per_window)),
        "windows": [
            {
                "index": k,
                "label": label,
                "window_start_s": float(start),
                **{key: v for key, v in facts.items() if key not in shared},
            }
            for k, (label, start, facts) in enumerate(
                zip(maps.labels, maps.window_starts, per_window, strict=True)
            )
        ],
    }


def window_map(loaded: Any, window: str | None, path: str) -> Any:
    """The one map a command works on: ``loaded`` itself, or its window ``window``.

    Parameters
    ----------
    loaded : CliffMap or TimeOfDayMaps
        What :func:`cliffmap.use.temporal.load_any` read from ``path``.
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
    from cliffmap.use.temporal import TimeOfDayMaps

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
    index = window_number(window.strip(), labels, loaded.window_starts)
    if index is None:
        raise InputError(f"no window {window!r} (windows: {available})", path)
    return loaded.map_at_index(index)


def window_number(text: str, labels: list[str], starts: Any) -> int | None:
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


def load_map(path: str, window: str | None) -> Any:
    """The map of a map file, or of the ``--window`` of a time-of-day file (:func:`window_map`)."""
    from cliffmap.use.temporal import load_any

    return window_map(load_any(path), window, path)


def read_any_map(path: str, window: str | None = None) -> Any:
    """A map from netCDF (ours), CSV (CLiFF-LHMP/online-mod) or XML (cliffmap_ros/MATLAB).

    Foreign maps are read with ``invalid="drop"``: the published ones carry
    rounded, singular covariances (``cliffmap.io.maps.csv``).  Of a
    time-of-day file, the map of ``window`` (:func:`window_map`).
    """
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import xml as map_xml

    suffix = Path(path).suffix.lower()
    if suffix in (".csv", ".xml") and window is not None:
        raise InputError("--window is for time-of-day map files; this file is one map", path)
    if suffix == ".csv":
        return map_csv.read_csv(path, invalid="drop")
    if suffix == ".xml":
        return map_xml.read_xml(path, invalid="drop")
    return load_map(path, window)


def location_index(cliffmap: Any, location: int | None, at: str | None) -> int:
    """The location ``--location`` or ``--at`` names (default the busiest), which has a mixture."""
    if location is not None and at is not None:
        raise InputError("give --location or --at, not both")
    n_components = cliffmap.dataset["n_components"].to_numpy()
    if at is not None:
        point = numbers(at)
        if len(point) != 2:
            raise InputError(f"--at must be X,Y in metres, got {at!r}")
        index = int(np.ravel(cliffmap.nearest(*point))[0])
    elif location is None:
        index = int(np.argmax(cliffmap.dataset["n_moving"].to_numpy()))
    else:
        index = location
    if not 0 <= index < cliffmap.n_locations:
        raise InputError(f"--location must be in 0..{cliffmap.n_locations - 1}")
    if n_components[index] == 0:
        fitted = np.flatnonzero(n_components > 0)
        if fitted.size == 0:
            raise InputError("no location of this map has a fitted distribution")
        near = fitted[np.argmin(np.hypot(cliffmap.x[fitted] - cliffmap.x[index],
                                         cliffmap.y[fitted] - cliffmap.y[index]))]  # fmt: skip
        moving = int(cliffmap.dataset["n_moving"].to_numpy()[index])
        raise InputError(
            f"location {index} at ({cliffmap.x[index]:g}, {cliffmap.y[index]:g}) has no fitted "
            f"distribution ({moving} moving observations); the nearest that has one is "
            f"{near} at ({cliffmap.x[near]:g}, {cliffmap.y[near]:g})"
        )
    return index


def observations_for(map_ds: Any, data: tuple[str, ...], fmt: str | None) -> pd.DataFrame:
    """The observation files the user passed with ``--data``, read as the map's inputs were.

    A map never makes cliffmap open a file: its ``source`` attribute is a name
    for people, not a path to follow.  Without ``--fmt`` the files are read
    with the format and reader options the map recorded.
    """
    if not data:
        raise InputError("this layer draws observations: pass their file with --data FILE")
    if fmt is not None:
        return read_inputs(data, fmt)
    built_with = str(map_ds.attrs.get("input_format") or "auto")
    try:
        options = json.loads(str(map_ds.attrs.get("reader_options", "{}")))
    except json.JSONDecodeError:
        options = None
    if not isinstance(options, dict) or built_with not in FORMAT_NAMES:
        return read_inputs(data, "auto")
    # the reader accepted these when the map was built; pass each where it is taken
    return read_inputs(data, built_with, **options)
