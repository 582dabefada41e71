"""What every reader does last: validate the table and record where it came from."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TypeVar

import numpy as np
import pandas as pd

from cliffmap.errors import InputError
from cliffmap.observations import ABSURD_SPEED, estimate_period, validate

__all__ = ["PEDESTRIAN_MAX_SPEED", "choice", "finish", "flag", "positive", "seed"]

PEDESTRIAN_MAX_SPEED = 10.0
"""Default speed (m/s) above which a tracker's own speed is a glitch (a sprint is 10 m/s).

The THÖR3 run of CLiFF-LHMP has rows at 432 and 189 m/s."""

T = TypeVar("T")


def positive(name: str, value: object, path: object = None) -> float:
    """``value`` as a positive finite float, or InputError naming the option ``name``."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number > 0):
        raise InputError(f"option {name} must be a positive number, not {value!r}", path)
    return number


def flag(name: str, value: object, path: object = None) -> bool:
    """``value`` as a bool (also ``"true"``/``"false"``, ``"yes"``/``"no"``, ``1``/``0``)."""
    words = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}
    if isinstance(value, bool):
        return value
    if str(value).strip().lower() in words:
        return words[str(value).strip().lower()]
    raise InputError(f"option {name} must be true or false, not {value!r}", path)


def seed(name: str, value: object, path: object = None) -> int | np.random.Generator | None:
    """``value`` as a ``random_state``: None, a Generator, or an integer (also as text)."""
    if value is None or isinstance(value, np.random.Generator):
        return value
    try:
        number = int(str(value).strip())
    except ValueError:
        number = -1
    if number < 0 or isinstance(value, float | bool):
        raise InputError(f"option {name} must be a non-negative integer, not {value!r}", path)
    return number


def choice(name: str, value: object, choices: dict[str, T], path: object = None) -> T:
    """``choices[value]`` (e.g. a unit's factor), or InputError naming the option ``name``."""
    if value not in choices:
        raise InputError(
            f"unknown {name} {value!r}; choose one of {', '.join(choices)}",
            path,
        )
    return choices[value]


def finish(
    frame: pd.DataFrame,
    path: object,
    fmt: str,
    *,
    sensor: str = "fixed",
    period: float | None = None,
    dequantized: bool = False,
    max_speed: float | None = None,
) -> pd.DataFrame:
    """Validate an observations table and set its ``attrs``.

    ``period`` (s) defaults to :func:`estimate_period` of the times within each
    track or station.  Rows faster than ``max_speed`` (m/s; tracker glitches
    in files that carry their own speeds) are dropped and counted in
    ``attrs["dropped"]``; a speed above :data:`ABSURD_SPEED` that is left is
    refused as a unit mistake.
    """
    dropped = dict(frame.attrs.get("dropped", {}))
    if max_speed is not None:
        fast = pd.to_numeric(frame["speed"], errors="coerce").to_numpy(dtype=float) > max_speed
        if fast.any():
            dropped[f"speeds above {max_speed:g} m/s"] = int(fast.sum())
            frame = frame.loc[~fast]
    out = validate(frame, path, max_speed=ABSURD_SPEED)
    if period is None:
        group = next((out[c].to_numpy() for c in ("track_id", "station_id") if c in out), None)
        period = estimate_period(out["time"].to_numpy(), group)
    out.attrs.update(
        sensor=sensor,
        period=float(period),
        dequantized=bool(dequantized),
        format=fmt,
        source=str(Path(str(path)).resolve()),  # absolute: a map must find it from anywhere
        dropped=dropped,
    )
    return out
