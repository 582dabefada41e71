r"""CLiFF-maps as the XML of the MATLAB CLiFF-map code and of ROS ``cliffmap_ros``.

The layout (:ref:`def-exports`, ``docs/definitions.md``; MATLAB ``@DynamicMap/SaveXML.m``)::

    <map version="0.1">
      <parameters>
        <x_min/> <x_max/> <y_min/> <y_max/> <step/> <radious/> <wind/>
      </parameters>
      <locations>
        <location>
          <id/> <pose><x/><y/></pose> <p/> <q/>
          <distribution>                      (one per mixture component)
            <P/>                              mixing factor
            <M><th/><r/></M>                  mean: θ rad, ρ m/s
            <Cov><e_11/><e_12/><e_21/><e_22/></Cov>   Σ in (θ, ρ) order
          </distribution> ...
        </location> ...
      </locations>
    </map>

What ``cliffmap_server`` reads, from ``CLiFFMap::readFromXML`` in
``OrebroUniversity/mod_ros``, ``cliffmap_ros/src/cliffmap.cpp`` (commit
6edfe4f, ≈ l. 48–118; boost ``property_tree``), and so what we write:

* ``parameters``: ``x_min``, ``y_min``, ``x_max``, ``y_max``, ``radious`` and
  ``step`` are read with ``get<double>`` and are required; ``wind`` is not
  read.  ``organizeAsGrid`` (same file) uses ``columns = round((x_max -
  x_min) / step) + 1`` and ``round((x - x_min) / step)`` as the column of a
  location, so the bounds are the extreme location coordinates and ``step``
  the grid spacing.
* Every child of ``<locations>`` is taken as a location and must have an
  ``<id>`` (``get<size_t>``).  So nothing else goes there: no attribute (ptree
  makes it an ``<xmlattr>`` child) and no comment (kept as ``<xmlcomment>``).
  ``atId(id)`` returns ``locations_[id - 1]``: ids are 1-based positions.
* ``p`` and ``q`` are per location.  The current reader takes them when
  present and substitutes 1.0 (with a warning) for an empty or unparsable
  one; an older one (``src/cliffmap.cpp`` in the same repository) ignores
  them.  MATLAB's ``SaveXML`` writes none; the maps shipped with
  ``cliffmap_rviz_plugin`` have empty ``<p/>`` and ``<q/>``, ``<p/>`` twice.
* ``pose/x``, ``pose/y`` and ``distribution/P`` are required; ``M/th``,
  ``M/r`` and ``Cov/e_11..e_22`` are read into ``mean[0..1]`` and
  ``covariance[0..3]``, and ``getLikelihood`` builds ``Sigma(0,0)=e_11,
  Sigma(0,1)=e_12, Sigma(1,0)=e_21, Sigma(1,1)=e_22`` against
  ``V = [heading, speed]``: the (θ, ρ) order, as ours.  The heading enters
  through ``atan2(sin th, cos th)``.  Other elements (MATLAB's ``<Cluster>``)
  are ignored.
* ``organizeAsGrid`` puts each location at ``row * columns + column``
  (``row = round((y - y_min) / step)``, x fastest).  The 2019 reader
  (commit 27d004d) gives up unless the file has exactly ``rows * columns``
  locations ("Error in number of locations. We thought it was 725, but it
  was 309"); the current one accepts fewer but leaves the unfilled cells
  default-constructed (position (0, 0), id 0), and ``atId(id)`` is
  ``locations_[id - 1]`` of the organised grid.  So we write the full grid,
  as MATLAB's ``SaveXML`` does (its ``Batches`` cover every cell): one
  ``<location>`` per cell in that order, ids 1..rows·columns, and for a cell
  the map has no location for, an empty ``<location filler="true">`` with
  its id, the cell's pose and ``p``/``q`` unknown (below); our reader skips
  fillers (their number goes to ``attrs["filler_locations"]``).
  ``tests/cliffmap_ros_rules.py`` applies these rules independently.
* The reader of early 2019 (commit d95dee2) requires ``<p>`` and ``<q>`` in
  every location and throws on one that is not a number.
* Numbers are parsed by ``std::istream >> double``, which refuses ``nan``
  and ``inf``: those never appear where the ROS reader looks.

We write numbers with :func:`repr` (read back as the same doubles).  An
unknown p̄ or q̄ (NaN, e.g. q̄ of an imputed location) is written as
``<p unknown="true">1.0</p>``: the value the current ROS reader would assume
for an empty one, as a number the 2019 reader, which throws on an empty
``<p/>``, parses too; our reader reads it back as NaN.  Our own
extra information goes into attributes, which the ROS reader ignores: on
``<map>``, ``generator`` and ``pq_semantics`` (what p and q mean); on
``<location>``, ``trust``, ``n_observations``, ``n_moving``,
``observed_time``, ``motion_time``; and ``assumed="true"`` on a ``step`` or
``radious`` that the map did not record (a map read from CSV or built at
stations): ``step`` is then the smallest spacing of the coordinates if they
lie on that lattice, else (stations) about the median distance between
neighbours, small enough that every station has a cell of its own; ``radious``
equals it.
``wind`` is ``attrs["wind"]`` if the map has one, else the largest winding
range our density uses for the widest component
(:func:`cliffmap.swgmm.winding_range`), else 1 as in the MATLAB code.

Reading is tolerant of MATLAB's ``<Cluster>`` and ``<locations_sparse>``
(ignored; their number goes to ``attrs["ignored_sparse_locations"]``), of
missing or empty ``<p>``/``<q>`` (NaN) and of a repeated ``<p>`` (the first
counts, as in ROS).  It is safe: a document with a DOCTYPE or ENTITY
declaration is refused before anything is expanded (no "billion laughs",
no external entities).  Malformed XML, a missing element and a value that is
not a number raise :class:`~cliffmap.errors.MapFormatError` with the file,
the line and the element.  Component checks, ``invalid`` and ``normalize``
are as in :func:`cliffmap.io.maps.csv.read_csv`.
"""

from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.parsers import expat

import numpy as np
from numpy.typing import NDArray

from cliffmap import __version__, limits
from cliffmap.errors import MapFormatError
from cliffmap.fileutil import atomic_path
from cliffmap.grid import median_spacing
from cliffmap.io.maps.dispatch import read_map_bytes
from cliffmap.io.maps.csv import (
    PQ_PAPER,
    PQ_RANGE_MESSAGE,
    Components,
    assemble_map,
    exportable_components,
    format_number,
    pq_out_of_range,
)
from cliffmap.map import CliffMap
from cliffmap.swgmm import winding_range

__all__ = ["GridLayout", "grid_layout", "read_xml", "write_xml"]

#: Where each component parameter lives inside ``<distribution>``.
_ELEMENT = {
    "weight": "P",
    "theta": "M/th",
    "rho": "M/r",
    "cov_tt": "Cov/e_11",
    "cov_tr": "Cov/e_12",
    "cov_rt": "Cov/e_21",
    "cov_rr": "Cov/e_22",
    "cov": "Cov",
}

#: Per-location variables kept as attributes of ``<location>``, and their type.
_LOCATION_ATTRIBUTES = {
    "trust": float,
    "n_observations": int,
    "n_moving": int,
    "observed_time": float,
    "motion_time": float,
}
_DEFAULTS = {"trust": 1.0, "n_observations": -1, "n_moving": -1}

_PQ_FOREIGN = (
    "XML not written by cliffmap: p and q as the producing tool wrote them (MATLAB SaveXML "
    "writes none, NaN here; cliffmap_ros substitutes 1 for a missing or empty p or q)"
)


# ------------------------------------------------------------------- writing
def _text(parent: ET.Element, tag: str, text: str) -> ET.Element:
    element = ET.SubElement(parent, tag)
    element.text = text
    return element


def _finite(value: Any) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


def _grid_step(x: NDArray[np.float64], y: NDArray[np.float64]) -> float | None:
    """A grid step for a map that recorded none (read from CSV, or built at stations).

    The smallest positive spacing of the x and y coordinates if every location
    is on that lattice (a regular map read from CSV); else (stations) the
    median distance to the nearest other location, shrunk by 0.8 until no two
    locations share a cell of the grid cliffmap_ros builds, so that its
    nearest-cell look-up finds each station.
    """
    gaps = np.concatenate([np.diff(np.unique(x)), np.diff(np.unique(y))])
    if not gaps.size:
        return None
    lattice = float(gaps.min())
    offsets = np.concatenate([(x - x.min()) / lattice, (y - y.min()) / lattice])
    if np.all(np.abs(offsets - np.round(offsets)) < 1e-6):
        return lattice
    step = median_spacing(x, y)
    for _ in range(20):
        if grid_layout(x, y, step).full:
            return step
        step *= 0.8
    return lattice


def _wind(attrs: dict[str, Any], comps: Components) -> int:
    known = _finite(attrs.get("wind"))
    if known is not None:
        return int(known)
    if comps.weight.size == 0:
        return 1
    return int(winding_range(np.sqrt(comps.cov[:, 0, 0].max())))


def _parameters_element(cliffmap: CliffMap, comps: Components) -> ET.Element:
    attrs = cliffmap.dataset.attrs
    x, y = cliffmap.x, cliffmap.y
    bounds = [x.min(), x.max(), y.min(), y.max()] if x.size else [0.0] * 4
    step = _finite(attrs.get("step"))
    radius = _finite(attrs.get("radius"))
    assumed = {name for name, value in (("step", step), ("radious", radius)) if value is None}
    step = step if step is not None else (_grid_step(x, y) or 1.0)
    values = dict(zip(("x_min", "x_max", "y_min", "y_max"), bounds, strict=True))
    values.update({"step": step, "radious": radius if radius is not None else step})
    element = ET.Element("parameters")
    for tag, value in values.items():
        child = _text(element, tag, format_number(value))
        if tag in assumed:
            child.set("assumed", "true")
    _text(element, "wind", str(_wind(attrs, comps)))
    return element


def _distribution_element(comps: Components, k: int) -> ET.Element:
    element = ET.Element("distribution")
    _text(element, "P", format_number(comps.weight[k]))
    mean = ET.SubElement(element, "M")
    for tag, value in zip(("th", "r"), comps.mean[k], strict=True):
        _text(mean, tag, format_number(value))
    cov = ET.SubElement(element, "Cov")
    for tag, value in zip(("e_11", "e_12", "e_21", "e_22"), comps.cov[k].ravel(), strict=True):
        _text(cov, tag, format_number(value))
    return element


def _location_element(
    per_loc: dict[str, NDArray], i: int, index: int, comps: Components, ks: range
) -> ET.Element:
    attributes = {
        name: (str(int(per_loc[name][i])) if kind is int else format_number(per_loc[name][i]))
        for name, kind in _LOCATION_ATTRIBUTES.items()
    }
    element = ET.Element("location", attributes)
    _text(element, "id", str(index + 1))
    pose = ET.SubElement(element, "pose")
    _text(pose, "x", format_number(per_loc["x"][i]))
    _text(pose, "y", format_number(per_loc["y"][i]))
    for tag, name in (("p", "motion_probability"), ("q", "observation_ratio")):
        value = per_loc[name][i]
        if np.isnan(value):  # a number every reader parses (ROS would assume 1 anyway)
            _text(element, tag, "1.0").set("unknown", "true")
        else:
            _text(element, tag, format_number(value))
    element.extend(_distribution_element(comps, k) for k in ks)
    return element


def _round_half_away(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """``std::round``: halves away from zero (NumPy's ``round`` goes to even)."""
    return np.sign(values) * np.floor(np.abs(values) + 0.5)


@dataclass(frozen=True)
class GridLayout:
    """Where ``organizeAsGrid`` of cliffmap_ros puts each location (module docstring).

    Parameters
    ----------
    columns, rows : int
        ``round((x_max - x_min) / step) + 1`` and the same in y.
    x_min, y_min : float
        The smallest ``x`` and ``y`` of the map's locations, m: the centre of
        cell 0.
    step : float
        The grid step, m.
    cell : ndarray of int, shape (L,), or None
        ``row * columns + column`` of each of the map's locations, or None
        when two locations fall into one cell (the reader would overwrite
        one with the other) or the grid has more than
        :data:`~cliffmap.limits.MAX_LOCATIONS`
        cells: the map is then written as it is.
    """

    columns: int
    rows: int
    x_min: float
    y_min: float
    step: float
    cell: NDArray[np.int64] | None

    @property
    def full(self) -> bool:
        """Whether the full grid is written (every cell, fillers where no location is)."""
        return self.cell is not None


def grid_layout(x: NDArray[np.float64], y: NDArray[np.float64], step: float) -> GridLayout:
    """The grid cliffmap_ros derives from the parameters we write, and each location's cell.

    Parameters
    ----------
    x, y : ndarray of float, shape (L,)
        The map's locations, m.
    step : float
        The grid step written in ``<parameters>``, m.

    Returns
    -------
    GridLayout
    """
    if x.size == 0:
        return GridLayout(0, 0, 0.0, 0.0, step, np.empty(0, dtype=np.int64))
    x_min, y_min = float(x.min()), float(y.min())
    columns = int(_round_half_away(np.array([(x.max() - x_min) / step]))[0]) + 1
    rows = int(_round_half_away(np.array([(y.max() - y_min) / step]))[0]) + 1
    col = _round_half_away((x - x_min) / step).astype(np.int64)
    row = _round_half_away((y - y_min) / step).astype(np.int64)
    cell = row * columns + col
    distinct = np.unique(cell).size == cell.size
    fits = columns * rows <= limits.MAX_LOCATIONS
    return GridLayout(columns, rows, x_min, y_min, step, cell if distinct and fits else None)


def _filler_element(layout: GridLayout, index: int) -> ET.Element:
    """An empty grid cell: id, pose at the cell centre, p and q unknown, no distribution."""
    element = ET.Element("location", {"filler": "true"})
    _text(element, "id", str(index + 1))
    pose = ET.SubElement(element, "pose")
    row, col = divmod(index, layout.columns)
    _text(pose, "x", format_number(layout.x_min + col * layout.step))
    _text(pose, "y", format_number(layout.y_min + row * layout.step))
    for tag in ("p", "q"):
        _text(element, tag, "1.0").set("unknown", "true")
    return element


def _map_element(cliffmap: CliffMap, comps: Components) -> ET.Element:
    ds = cliffmap.dataset
    root = ET.Element(
        "map",
        {
            "version": "0.1",
            "generator": f"cliffmap {__version__}",
            "pq_semantics": str(ds.attrs.get("pq_semantics", PQ_PAPER)),
        },
    )
    parameters = _parameters_element(cliffmap, comps)
    step = parameters.find("step")
    assert step is not None  # _parameters_element writes it
    assert step.text is not None
    layout = grid_layout(cliffmap.x, cliffmap.y, float(step.text))
    if not layout.full:
        root.set("grid", "none")  # ours only; cliffmap_ros reads no <map> attribute
        warnings.warn(
            "XML export: two locations fall into one cell of the grid cliffmap_ros builds "
            f"from step {layout.step!r}; the locations are written as they are, which "
            "cliffmap_ros's organizeAsGrid cannot arrange",
            stacklevel=3,
        )
    root.append(parameters)
    locations = ET.SubElement(root, "locations")
    names = ["x", "y", "motion_probability", "observation_ratio", *_LOCATION_ATTRIBUTES]
    per_loc = {name: ds[name].to_numpy() for name in names}
    bounds = np.searchsorted(comps.owner, np.arange(cliffmap.n_locations + 1))

    def location(i: int, index: int) -> ET.Element:
        return _location_element(per_loc, i, index, comps, range(bounds[i], bounds[i + 1]))

    if layout.cell is None:
        locations.extend(location(i, i) for i in range(cliffmap.n_locations))
        return root
    at_cell = np.full(layout.columns * layout.rows, -1, dtype=np.int64)
    at_cell[layout.cell] = np.arange(cliffmap.n_locations)
    for index, i in enumerate(at_cell.tolist()):
        locations.append(location(i, index) if i >= 0 else _filler_element(layout, index))
    return root


def write_xml(cliffmap: CliffMap, path: str | os.PathLike[str]) -> Path:
    """Write a map as CLiFF-map XML (module docstring), atomically.

    Every location is written, with one ``<distribution>`` per component (none
    for a location without a mixture), on the full grid cliffmap_ros builds
    from the parameters: one ``<location>`` per cell, row by row from
    ``(x_min, y_min)`` (x fastest), ``<id>`` = position in that order + 1,
    and an empty ``<location filler="true">`` (id, pose, p and q unknown) in
    a cell the map has no location for (a sparse map, e.g. one read from
    CSV).  A map two of whose locations fall into one cell (stations closer
    than ``step``) is written location by location, with ``grid="none"`` on
    ``<map>`` and a :class:`UserWarning`.

    The path written is returned, and an invalid component raised, as by
    :func:`~cliffmap.io.maps.csv.write_csv`.

    Parameters
    ----------
    cliffmap, path
        As in :func:`~cliffmap.io.maps.csv.write_csv`.
    """
    comps, _ = exportable_components(cliffmap)
    target = Path(path)
    with atomic_path(target) as tmp:
        root = _map_element(cliffmap, comps)
        ET.indent(root, space="  ")
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    return target


# ------------------------------------------------------------------- reading
@dataclass
class _Document:
    """A parsed XML file that can say where an element is."""

    path: Path
    root: ET.Element
    lines: dict[ET.Element, int]

    def error(self, element: ET.Element | None, message: str) -> MapFormatError:
        row = None if element is None else self.lines.get(element)
        return MapFormatError(message, self.path, row)

    def child(self, parent: ET.Element, tag: str, where: str) -> ET.Element:
        found = parent.find(tag)
        if found is None:
            raise self.error(parent, f"missing element <{tag}> in {where}")
        return found

    def value(self, element: ET.Element, where: str, kind: type = float) -> Any:
        text = (element.text or "").strip()
        try:
            return kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise self.error(
                element, f"<{element.tag}> in {where} is not {what}: {text!r}"
            ) from None

    def number(self, parent: ET.Element, tag: str, where: str, kind: type = float) -> Any:
        return self.value(self.child(parent, tag, where), where, kind)

    def optional_number(self, parent: ET.Element, tag: str, where: str) -> float:
        """The number in ``<tag>``; NaN when it is missing, empty or marked ``unknown``."""
        found = parent.find(tag)
        if found is None or not (found.text or "").strip() or found.get("unknown") == "true":
            return float("nan")
        return self.value(found, where)


def _parse(path: Path) -> _Document:
    """Parse with expat, refusing DOCTYPE and ENTITY declarations, recording lines."""
    data = read_map_bytes(path)
    builder = ET.TreeBuilder()
    lines: dict[ET.Element, int] = {}
    parser = expat.ParserCreate()

    def start(tag: str, attrib: dict[str, str]) -> None:
        lines[builder.start(tag, attrib)] = parser.CurrentLineNumber

    def refuse(*_: Any) -> None:
        raise MapFormatError(
            "DOCTYPE and ENTITY declarations are refused (entity expansion, external entities)",
            path,
            parser.CurrentLineNumber,
        )

    parser.StartElementHandler = start
    parser.EndElementHandler = builder.end
    parser.CharacterDataHandler = builder.data
    parser.StartDoctypeDeclHandler = refuse
    parser.EntityDeclHandler = refuse
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        message = f"malformed XML: {expat.errors.messages[exc.code]}"
        raise MapFormatError(message, path, exc.lineno, str(exc.offset + 1)) from None
    return _Document(path, builder.close(), lines)


def _read_parameters(doc: _Document, root: ET.Element) -> dict[str, Any]:
    """Map attributes from ``<parameters>``: the ones cliffmap_ros requires must be there."""
    params = doc.child(root, "parameters", "<map>")
    for tag in ("x_min", "x_max", "y_min", "y_max"):
        doc.number(params, tag, "<parameters>")
    attrs: dict[str, Any] = {}
    for tag, key in (("step", "step"), ("radious", "radius")):
        value = doc.number(params, tag, "<parameters>")
        if doc.child(params, tag, "<parameters>").get("assumed") != "true":
            attrs[key] = value
    if params.find("wind") is not None:
        attrs["wind"] = doc.number(params, "wind", "<parameters>", int)
    return attrs


def _location_attributes(doc: _Document, element: ET.Element, where: str) -> dict[str, Any]:
    out = {}
    for name, kind in _LOCATION_ATTRIBUTES.items():
        text = element.get(name)
        try:
            out[name] = _DEFAULTS.get(name, float("nan")) if text is None else kind(text)
        except ValueError:
            raise doc.error(
                element, f"attribute {name} of {where} is not valid: {text!r}"
            ) from None
    return out


def _read_component(doc: _Document, element: ET.Element, where: str) -> list[float]:
    """``[P, th, r, e_11, e_12, e_21, e_22]`` of one ``<distribution>``."""
    mean = doc.child(element, "M", where)
    cov = doc.child(element, "Cov", where)
    return [
        doc.number(element, "P", where),
        *(doc.number(mean, tag, where) for tag in ("th", "r")),
        *(doc.number(cov, tag, where) for tag in ("e_11", "e_12", "e_21", "e_22")),
    ]


_PER_LOCATION = ("x", "y", "motion_probability", "observation_ratio", *_LOCATION_ATTRIBUTES)


@dataclass
class _Parsed:
    """What the locations of a file hold, gathered in file order."""

    locations: dict[str, list[Any]] = field(
        default_factory=lambda: {key: [] for key in _PER_LOCATION}
    )
    owner: list[int] = field(default_factory=list)
    values: list[list[float]] = field(default_factory=list)  # P, th, r, e_11..e_22
    elements: list[ET.Element] = field(default_factory=list)  # each component's <distribution>
    where: list[str] = field(default_factory=list)

    def components(self) -> Components:
        values = np.array(self.values, dtype=float).reshape(-1, 7)
        owner = np.array(self.owner, dtype=np.int64)
        return Components(owner, values[:, 0], values[:, 1:3], values[:, 3:].reshape(-1, 2, 2))


def _read_location(doc: _Document, element: ET.Element, i: int, out: _Parsed) -> None:
    where = f"location {i + 1}"
    doc.number(element, "id", where, int)
    pose = doc.child(element, "pose", where)
    for tag in ("x", "y"):
        value = doc.number(pose, tag, where)
        if not np.isfinite(value):
            raise doc.error(pose.find(tag), f"<{tag}> in {where} is not a finite number")
        out.locations[tag].append(value)
    for tag, key in (("p", "motion_probability"), ("q", "observation_ratio")):
        value = doc.optional_number(element, tag, where)
        if pq_out_of_range(np.array([value]))[0]:
            raise doc.error(element.find(tag), f"<{tag}> in {where} {PQ_RANGE_MESSAGE}")
        out.locations[key].append(value)
    for name, value in _location_attributes(doc, element, where).items():
        out.locations[name].append(value)
    for j, dist in enumerate(element.findall("distribution")):
        dist_where = f"distribution {j + 1} of {where}"
        out.values.append(_read_component(doc, dist, dist_where))
        out.owner.append(i)
        out.elements.append(dist)
        out.where.append(dist_where)


def _pq_semantics(root: ET.Element) -> str:
    if root.get("generator", "").startswith("cliffmap"):
        return root.get("pq_semantics", PQ_PAPER)
    return _PQ_FOREIGN


def read_xml(
    path: str | os.PathLike[str], *, invalid: str = "raise", normalize: bool = True
) -> CliffMap:
    """Read a CLiFF-map XML file (ours, MATLAB's or one made for cliffmap_ros).

    Parameters
    ----------
    path : str or os.PathLike
    invalid : {"raise", "drop"}
        What to do with a component with a non-finite parameter, a negative
        mixing factor or a covariance that is not symmetric positive definite.
    normalize : bool
        Rescale each location's weights to sum to 1 where the sum is off by
        more than 1e-9 (MATLAB maps pruned components without doing so).

    Returns
    -------
    CliffMap
        Locations in file order (fillers skipped), θ wrapped to [0, 2π).  ``attrs`` has
        ``step``, ``radius`` (unless marked assumed), ``wind``,
        ``input_format`` (``"xml"``), ``source``, ``pq_semantics``,
        ``dropped_components``, ``renormalized_locations`` and, for MATLAB
        files, ``ignored_sparse_locations``.

    Raises
    ------
    MapFormatError
        Naming the file, the line and the element of the first problem; also
        for any DOCTYPE or ENTITY declaration.
    """
    doc = _parse(Path(path))
    root = doc.root
    if root.tag != "map":
        raise doc.error(root, f"the root element is <{root.tag}>, not <map>")
    attrs = _read_parameters(doc, root)
    parsed = _Parsed()
    elements = doc.child(root, "locations", "<map>").findall("location")
    fillers = [e for e in elements if e.get("filler") == "true"]
    for i, element in enumerate(e for e in elements if e.get("filler") != "true"):
        _read_location(doc, element, i, parsed)

    def error_at(k: int, field: str, message: str) -> MapFormatError:
        element = parsed.elements[k].find(_ELEMENT[field])
        element = parsed.elements[k] if element is None else element
        return doc.error(element, f"<{element.tag}> in {parsed.where[k]}: {message}")

    sparse = root.find("locations_sparse")
    attrs.update(
        {
            "input_format": "xml",
            "source": str(doc.path),
            "pq_semantics": _pq_semantics(root),
            "ignored_sparse_locations": 0 if sparse is None else len(sparse.findall("location")),
            "filler_locations": len(fillers),
        }
    )
    locations = {key: np.asarray(value) for key, value in parsed.locations.items()}
    return assemble_map(
        locations,
        parsed.components(),
        error_at=error_at,
        invalid=invalid,
        normalize=normalize,
        attrs=attrs,
    )
