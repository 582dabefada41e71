"""An independent check of our XML against the rules of ROS ``cliffmap_ros``.

Written from the C++ of ``OrebroUniversity/mod_ros``, ``cliffmap_ros/src/cliffmap.cpp``
(``CLiFFMap::readFromXML`` and ``CLiFFMap::organizeAsGrid``) and
``include/cliffmap_ros/cliffmap.hpp`` (``x2index``, ``y2index``, ``atId``), in three
versions:

``"2019-03"`` (commit d95dee2, 6 Mar 2019)
    ``location.p = get<double>("p")`` and the same for ``q``, outside any ``try``:
    a missing, empty or non-numeric ``<p>``/``<q>`` throws out of ``readFromXML``.
    ``organizeAsGrid`` returns without organising unless the file has exactly
    ``rows * columns`` locations.
``"2019-11"`` (commit 27d004d, 11 Nov 2019)
    ``<p>``/``<q>`` read in a ``try``: an unparsable one becomes 1.0 with a warning, a
    missing one leaves the field unset.  ``organizeAsGrid`` as in 2019-03 ("[CLiFFMap]
    Error in number of locations. We thought it was N, but it was M.", and returns).
``"current"`` (commit 78a980f, 2022)
    ``readFromXML`` as 2019-11.  ``organizeAsGrid`` returns only when the file has
    *more* locations than cells; with fewer it continues ("Less is more"), copies
    each location into cell ``idx`` if ``idx`` is inside the grid (else appends it),
    and leaves the other cells default-constructed: position (0, 0), id 0, no
    distribution.

Common to all: boost ``property_tree`` (every child of ``<locations>`` is a
location; an attribute becomes an ``<xmlattr>`` child that the loops ignore);
``x_min``, ``y_min``, ``x_max``, ``y_max``, ``radious``, ``step`` required
numbers; ``id`` a required ``size_t``; ``pose/x``, ``pose/y``, ``distribution/P``,
``M/th``, ``M/r``, ``Cov/e_11..e_22`` required numbers where their parent is
present; ``columns = round((x_max - x_min) / step) + 1`` (``std::round``, halves
away from zero), ``rows`` likewise, cell ``round((y - y_min) / step) * columns +
round((x - x_min) / step)``; ``atId(id) = locations_[id - 1]``.  Numbers go through
``std::istream >> double`` and must use the whole text (surrounding blanks
allowed): ``nan``, ``inf`` and ``""`` are refused.

This module does not import cliffmap: it is the second opinion on what
:func:`cliffmap.io.maps.xml.write_xml` writes.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

VERSIONS = ("2019-03", "2019-11", "current")

_DOUBLE = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_SIZE_T = re.compile(r"\+?\d+")


class ReaderError(Exception):
    """What the C++ reader would throw (a ptree exception out of ``readFromXML``)."""


class RuleViolation(AssertionError):
    """The file is read, but the organised map is not the map that was written."""


def cxx_double(text: str | None, what: str) -> float:
    """``ptree::get<double>``: the whole text a decimal number, else throw."""
    stripped = (text or "").strip()
    if not _DOUBLE.fullmatch(stripped):
        raise ReaderError(f'conversion of data to type "d" failed: {what} = {text!r}')
    return float(stripped)


def cxx_round(value: float) -> int:
    """``std::round``: halves away from zero."""
    return int(math.copysign(math.floor(abs(value) + 0.5), value))


@dataclass
class Distribution:
    P: float
    mean: tuple[float, float]
    cov: tuple[float, float, float, float]


@dataclass
class Location:
    id: int = 0
    position: tuple[float, float] | None = (0.0, 0.0)  # None: never set (indeterminate)
    p: float | None = None  # None: never set
    q: float | None = None
    distributions: list[Distribution] = field(default_factory=list)


@dataclass
class Read:
    """What the reader holds after ``readFromXML`` and ``organizeAsGrid``."""

    version: str
    x_min: float
    y_min: float
    x_max: float
    y_max: float
    radius: float
    resolution: float
    columns: int
    rows: int
    locations: list[Location]
    organized: bool
    messages: list[str]

    def at_xy(self, x: float, y: float) -> Location:
        """``CLiFFMap::operator()(x, y)``: the organised cell nearest to (x, y)."""
        row = cxx_round((y - self.y_min) / self.resolution)
        col = cxx_round((x - self.x_min) / self.resolution)
        if not (0 <= row < self.rows and 0 <= col < self.columns):
            return Location()
        return self.locations[row * self.columns + col]

    def at_id(self, id_: int) -> Location:
        """``CLiFFMap::atId``."""
        return self.locations[id_ - 1]


def _child(element: ET.Element, tag: str, what: str) -> ET.Element:
    found = element.find(tag)
    if found is None:
        raise ReaderError(f"No such node ({what}.{tag})")
    return found


def _read_location(element: ET.Element, version: str, messages: list[str]) -> Location:
    location = Location(position=None)
    id_text = (_child(element, "id", "location").text or "").strip()
    if not _SIZE_T.fullmatch(id_text):
        raise ReaderError(f'conversion of data to type "m" failed: id = {id_text!r}')
    location.id = int(id_text)
    for tag in ("p", "q"):
        if version == "2019-03":
            value = cxx_double(_child(element, tag, "location").text, tag)
        elif element.find(tag) is None:
            continue
        else:
            try:
                value = cxx_double(element.find(tag).text, tag)
            except ReaderError as exc:
                messages.append(f"There was an exception trying to get '{tag}' value: {exc}")
                value = 1.0
        setattr(location, tag, value)
    for child in element:
        if child.tag == "pose":
            location.position = (
                cxx_double(_child(child, "x", "pose").text, "pose.x"),
                cxx_double(_child(child, "y", "pose").text, "pose.y"),
            )
        elif child.tag == "distribution":
            mean, cov = (0.0, 0.0), (0.0, 0.0, 0.0, 0.0)
            for part in child:
                if part.tag == "M":
                    mean = tuple(cxx_double(_child(part, t, "M").text, t) for t in ("th", "r"))
                elif part.tag == "Cov":
                    cov = tuple(
                        cxx_double(_child(part, t, "Cov").text, t)
                        for t in ("e_11", "e_12", "e_21", "e_22")
                    )
            P = cxx_double(_child(child, "P", "distribution").text, "P")
            location.distributions.append(Distribution(P, mean, cov))
    return location


def read(path: str | Path, version: str = "current") -> Read:
    """``readFromXML`` then ``organizeAsGrid`` of one version (module docstring)."""
    if version not in VERSIONS:
        raise ValueError(f"version must be one of {VERSIONS}")
    root = ET.parse(path).getroot()
    if root.tag != "map":
        raise ReaderError("No such node (map)")
    params = [c for c in root if c.tag == "parameters"]
    if not params:
        raise ReaderError("no <parameters>: the grid is undefined")
    p = params[-1]  # the loop over map's children keeps the last
    value = {
        t: cxx_double(_child(p, t, "parameters").text, t)
        for t in ("x_min", "y_min", "x_max", "y_max", "radious", "step")
    }
    messages: list[str] = []
    locations = [_read_location(e, version, messages) for e in _child(root, "locations", "map")]
    step = value["step"]
    columns = cxx_round((value["x_max"] - value["x_min"]) / step) + 1
    rows = cxx_round((value["y_max"] - value["y_min"]) / step) + 1
    out = Read(
        version,
        value["x_min"],
        value["y_min"],
        value["x_max"],
        value["y_max"],
        value["radious"],
        step,
        columns,
        rows,
        locations,
        False,
        messages,
    )
    size = rows * columns
    if size > 10**7:
        raise RuleViolation(f"a {columns} x {rows} grid: organizeAsGrid would allocate {size}")
    if size != len(locations):
        messages.append(
            "[CLiFFMap] Error in number of locations. We thought it was "
            f"{size}, but it was {len(locations)}."
        )
        if version != "current" or size < len(locations):
            return out
    organized = [Location() for _ in range(size)]
    for location in locations:
        if location.position is None:
            raise RuleViolation(f"location id {location.id} has no <pose>: indeterminate cell")
        row = cxx_round((location.position[1] - value["y_min"]) / step)
        col = cxx_round((location.position[0] - value["x_min"]) / step)
        idx = row * columns + col  # size_t: a negative row or column wraps to huge
        if row >= 0 and col >= 0 and idx < size:
            if version == "current":
                cell = organized[idx]
                cell.distributions, cell.id, cell.p, cell.q, cell.position = (
                    location.distributions,
                    location.id,
                    location.p,
                    location.q,
                    location.position,
                )
            else:
                organized[idx] = location
        elif version == "current":
            messages.append("Some new locations were added while organizing...")
            organized.append(location)
        else:
            raise RuleViolation(f"location id {location.id} is outside the grid (out of bounds)")
    out.locations, out.organized = organized, True
    return out


def check(path: str | Path, version: str = "current") -> Read:
    """Read as ``version`` does and refuse what would not be the map we wrote.

    Raises
    ------
    ReaderError
        ``readFromXML`` would throw.
    RuleViolation
        The grid is not organised, a cell is left default (id 0 at (0, 0)), two
        locations share a cell, ``atId(id)`` is not the location with that id,
        a location lies outside the grid, or p/q were substituted or unset.
    """
    out = read(path, version)
    problems = list(out.messages)
    if not out.organized:
        raise RuleViolation("; ".join(problems) or "not organised")
    size = out.rows * out.columns
    if len(out.locations) != size:
        problems.append(f"{len(out.locations) - size} locations appended outside the grid")
    ids = [loc.id for loc in out.locations]
    for idx, loc in enumerate(out.locations[:size]):
        if loc.id == 0:
            problems.append(f"cell {idx} left empty by organizeAsGrid (id 0 at (0, 0))")
        elif loc.id != idx + 1:
            problems.append(f"cell {idx} holds id {loc.id}: atId({loc.id}) is another location")
        if loc.id and (loc.p is None or loc.q is None):
            problems.append(f"id {loc.id}: p or q never set (indeterminate)")
    if len(set(ids)) != len(ids):
        problems.append("two locations in one cell (one overwrote the other) or repeated ids")
    if problems:
        raise RuleViolation("; ".join(problems[:5]) + (" ..." if len(problems) > 5 else ""))
    return out
