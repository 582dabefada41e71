"""Reader of the Edinburgh Informatics Forum ``tracks.DDMon.txt`` files (Majecka 2009).

The files are Matlab-like text, one day each::

    % Total number of trajectories in file are 664      (the % may be missing)
    Properties.R1=[98 60 158 560.65 ...];                (skipped)
     TRACK.R1=[[468 8 60];[468 8 61];...];               (x_px y_px frame per detection)

with ``];[`` or ``]; [`` between detections and optional blank lines.  Pixel
coordinates have their origin at the top left of the 640 × 480 image, y down.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from cliffmap.errors import InputError
from cliffmap.io.observations._common import finish, flag, positive, seed
from cliffmap.io.observations.text import read_text
from cliffmap.observations import velocities_from_tracks

__all__ = ["IMAGE_HEIGHT", "MAX_SPEED", "read_edinburgh"]

IMAGE_HEIGHT = 480
"""Height of the Forum camera image in pixels; ``y_m = (IMAGE_HEIGHT - y_px) * pixel_size``."""

MAX_SPEED = 4.5
"""Default speed (m/s) above which a one-step velocity is a tracking jump.

Measured on the eight development days (806 248 steps between consecutive
detections, real frame step, 9 fps, 24.7 mm/px): the one-step speed histogram
halves every 0.5 m/s from 2 to 4.5 m/s (42 226 steps in [2, 2.5), 11 422 in
[3, 3.5), 3 232 in [4, 4.5)) — walking plus pixel and detection jitter — and
then flattens into a shoulder of about 1 000 to 2 000 steps per 0.5 m/s
(2 104 in [4.5, 5), 1 301 in [5.5, 6), 715 in [6.5, 7)) that falls off
sharply above 7.5 m/s (107 in [7.5, 8), 33 in [8, 8.5)).  Those are jumps:
one displaced step (presumably the tracker re-centring on another blob)
followed by normal walking (median next step 1.35 m/s), not back-and-forth
noise.  The two populations cross near 4.5–5 m/s; 4.5 m/s is 20 px per
frame, about one body width.  It drops 0.9 % of the steps; 3 m/s would drop
3.4 %, most of them real, jittered walking.
"""

_DIGITS = 9
"""At most this many digits per number (pixels and frame indices are far smaller)."""
_POINT = rf"\[\s*\d{{1,{_DIGITS}}}\s+\d{{1,{_DIGITS}}}\s+\d{{1,{_DIGITS}}}\s*\]"
_TRACK_START = r"\s*TRACK\.R(\d+)\s*=\s*\["
_TRACK = re.compile(rf"{_TRACK_START}\s*((?:{_POINT}(?:\s*;\s*{_POINT})*)?)\s*\]\s*;?\s*")
_TRACK_HEAD = re.compile(_TRACK_START)
_HEADER = re.compile(r"%?\s*Total number of trajectories in file are\s+\d+\s*")
_BRACKETS = str.maketrans("[];", "   ")
_FIELDS = ("x", "y", "frame")


def _point_column(before: str) -> str:
    """Column of the character after the text ``before``: the detection it falls in."""
    line = before[before.rfind("\n") + 1 :]
    point = line.count("[") - 1
    return f"point {point}" if point >= 1 else f"character {len(line) + 1}"


def _explain(line: str, path: object, row: int) -> InputError:
    """Why the TRACK line ``line`` does not parse, naming the detection and field."""
    head = _TRACK_HEAD.match(line)
    if head is None:
        return InputError("expected 'TRACK.R<number>=[' at the start", path, row, "character 1")
    rest = line[head.end() :]
    end = 0
    points = list(re.finditer(r"\[([^\[\]]*)(\]?)", rest))
    for k, point in enumerate(points, 1):
        if rest[end : point.start()].strip() != ("" if k == 1 else ";"):
            return InputError("expected ';' before this detection", path, row, f"point {k}")
        fields = point[1].split()
        if len(fields) != 3:
            return InputError(
                f"{len(fields)} values, expected 3 (x y frame)", path, row, f"point {k}"
            )
        for name, token in zip(_FIELDS, fields, strict=True):
            if not (token.isascii() and token.isdigit()):
                return InputError(
                    f"{token!r} is not a whole number", path, row, f"{name} of point {k}"
                )
            if len(token) > _DIGITS:
                return InputError(f"{token} is too large", path, row, f"{name} of point {k}")
        if not point[2]:
            return InputError("detection not closed by ']'", path, row, f"point {k}")
        end = point.end()
    if not re.fullmatch(r"\s*\]\s*;?\s*", rest[end:]):
        return InputError(
            "the line does not end with ']];' (truncated?)", path, row, f"point {len(points)}"
        )
    return InputError("malformed TRACK line", path, row, "character 1")


def _parse(text: str, path: object) -> pd.DataFrame:
    """Detections (``track_id, frame, x_px, y_px``), index = line of their track."""
    if not text.strip():
        raise InputError("file is empty", path)
    ids, rows, counts, bodies = [], [], [], []
    seen = False
    for row, line in enumerate(text.split("\n"), 1):
        stripped = line.strip()
        if not stripped:
            continue
        skip = stripped.startswith(("%", "Properties.R")) or (
            not seen and _HEADER.fullmatch(stripped) is not None
        )
        seen = True
        if skip:
            continue
        match = _TRACK.fullmatch(line)
        if match is None:
            if stripped.startswith("TRACK"):
                raise _explain(line, path, row)
            raise InputError(
                "expected a 'TRACK.Ri=[...]' or 'Properties.Ri=[...]' line",
                path,
                row,
                "character 1",
            )
        ids.append(int(match[1]))
        rows.append(row)
        bodies.append(match[2])
        counts.append(match[2].count("["))
    if not ids:
        raise InputError("no TRACK lines: not an Edinburgh tracks file?", path)
    _check_unique(ids, rows, path)
    values = np.fromstring(" ".join(bodies).translate(_BRACKETS), dtype=np.int64, sep=" ")
    values = values.reshape(-1, 3)
    return pd.DataFrame(
        {
            "track_id": np.repeat(ids, counts),
            "x_px": values[:, 0],
            "y_px": values[:, 1],
            "frame": values[:, 2],
        },
        index=pd.Index(np.repeat(rows, counts), name="row"),
    )


def _check_unique(ids: list[int], rows: list[int], path: object) -> None:
    """InputError if a track id is defined twice (it would merge two tracks)."""
    first_row: dict[int, int] = {}
    for track, row in zip(ids, rows, strict=True):
        if track in first_row:
            raise InputError(
                f"track R{track} is defined again (first at row {first_row[track]})",
                path,
                row,
                "TRACK",
            )
        first_row[track] = row


def read_edinburgh(
    path: str | Path,
    *,
    pixel_size: float = 0.0247,
    frame_rate: float = 9.0,
    dequantize: bool = True,
    random_state: int | np.random.Generator | None = 0,
    max_speed: float | None = MAX_SPEED,
) -> pd.DataFrame:
    """Read an Edinburgh Forum ``tracks.DDMon.txt`` file (plain or ``.gz``).

    Velocities are finite differences of consecutive detections of each track
    (:func:`~cliffmap.observations.velocities_from_tracks`), with the real
    frame step, placed at the midpoint.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    pixel_size : float
        Metres per pixel on the floor (dataset page: 24.7 mm).  Positions are
        ``x_m = x_px * pixel_size``, ``y_m = (480 - y_px) * pixel_size``: the
        image's y axis points down, ours up, so directions stay true.
    frame_rate : float
        Frames per second (dataset page: "about 9"); ``time = frame / frame_rate``.
    dequantize : bool
        Dither each whole-pixel coordinate by seeded uniform ±½ pixel before
        differencing (:ref:`def-quantization`, ``docs/definitions.md``); steps with no pixel
        displacement stay zero-speed ("no motion") observations.
    random_state : int or numpy.random.Generator, optional
        Seed of the dithering.
    max_speed : float or None
        Steps faster than this (m/s) are tracking jumps and give no velocity
        (see :data:`MAX_SPEED` for how 4.5 m/s was chosen); None keeps all.

    Returns
    -------
    pandas.DataFrame
        Observations ``time [s], x, y [m], theta [rad], speed [m/s],
        track_id`` (the ``i`` of ``Ri``); the index is the line of the track.
        ``attrs["dropped"]`` counts duplicates, zero time steps and jumps.

    Raises
    ------
    InputError
        A missing, unreadable or malformed file, naming the row (line) and the
        detection (``point k``) and field.

    Notes
    -----
    On the development days about 15 % of the detections, and 8 % of the
    steps, also belong to another track (the same ``[x y frame]`` in two
    ``Ri``); they are kept, one velocity per track.
    """
    dequantize = flag("dequantize", dequantize, path)
    random_state = seed("random_state", random_state, path)
    pixel_size = positive("pixel_size", pixel_size, path)
    frame_rate = positive("frame_rate", frame_rate, path)
    if max_speed is not None:
        max_speed = positive("max_speed", max_speed, path)
    detections = _parse(read_text(path, _point_column), path)
    tracks = pd.DataFrame(
        {
            "track_id": detections["track_id"],
            "time": detections["frame"] / frame_rate,
            "x": detections["x_px"] * pixel_size,
            "y": (IMAGE_HEIGHT - detections["y_px"]) * pixel_size,
        }
    )
    observations = velocities_from_tracks(
        tracks,
        max_speed=max_speed,
        resolution=pixel_size if dequantize else None,
        random_state=random_state,
    )
    return finish(observations, path, "edinburgh", period=1.0 / frame_rate, dequantized=dequantize)
