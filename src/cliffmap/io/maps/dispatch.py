"""Any map file, its reader picked by its suffix: ``.csv`` (CLiFF-LHMP / online-mod), ``.xml``
(ROS ``cliffmap_ros`` / MATLAB), else our netCDF (a map, or a time-of-day file)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from cliffmap import limits
from cliffmap.errors import InputError, MapFormatError

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = ["FOREIGN_SUFFIXES", "read_map", "read_map_bytes"]

#: Suffixes of the other tools' map files (read by :func:`read_map`, never netCDF).
FOREIGN_SUFFIXES = (".csv", ".xml")


def read_map_bytes(path: Path) -> bytes:
    """The bytes of an XML or CSV map file, refused above :data:`~cliffmap.limits.MAX_MAP_TEXT_BYTES`.

    The size is checked before reading (a parsed text map takes about 14 times
    its size in memory); a missing or unreadable file is a one-line
    :class:`~cliffmap.errors.MapFormatError` naming it.
    """
    try:
        size = path.stat().st_size
        if size > limits.MAX_MAP_TEXT_BYTES:
            raise MapFormatError(
                f"{size:,} bytes, more than the {limits.mebibytes(limits.MAX_MAP_TEXT_BYTES)} a"
                " text map may have (CLIFFMAP_MAX_MAP_TEXT_MB raises it)",
                path,
            )
        return path.read_bytes()
    except FileNotFoundError:
        raise MapFormatError("no such file", path) from None
    except OSError as exc:
        raise MapFormatError(f"cannot read the file ({exc.strerror})", path) from None


def read_map(path: str | os.PathLike[str], window: str | None = None) -> CliffMap:
    """A map from netCDF (ours), CSV (CLiFF-LHMP/online-mod) or XML (cliffmap_ros/MATLAB).

    Foreign maps are read with ``invalid="drop"``: the published ones carry
    rounded, singular covariances (``cliffmap.io.maps.csv``).  Of a
    time-of-day file, the map of ``window`` (:func:`cliffmap.use.temporal.pick_window`).
    """
    from cliffmap.io.maps import csv as map_csv
    from cliffmap.io.maps import xml as map_xml
    from cliffmap.use.temporal import load_map

    suffix = Path(path).suffix.lower()
    if suffix in FOREIGN_SUFFIXES and window is not None:
        raise InputError("--window is for time-of-day map files; this file is one map", path)
    if suffix == ".csv":
        return map_csv.read_csv(path, invalid="drop")
    if suffix == ".xml":
        return map_xml.read_xml(path, invalid="drop")
    return load_map(path, window)
