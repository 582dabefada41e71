r"""CLiFF-maps as flat CSV tables: one row per mixture component, no header.

Our layout is the 11 columns CLiFF-LHMP reads (``utils.read_cliff_map_data``
of ``test-bai-cpu/CLiFF-LHMP``), in our (θ, ρ) order:

====  ==========  =================================================================
col   name        meaning
====  ==========  =================================================================
1–2   x, y        location, m
3     theta       mean orientation μθ, rad, [0, 2π)
4     rho         mean speed μρ, m/s
5–8   cov         Σθθ, Σθρ, Σρθ, Σρρ
9     weight      mixing factor π
10    p           motion probability p̄
11    share       the location's observation count / the map's largest count
====  ==========  =================================================================

:func:`write_csv` writes every float with :func:`repr` (the shortest string
that reads back as the same double), so :func:`read_csv` returns the same
parameters bit for bit.  The format has no place for a location without
components, nor for trust, counts or times: those are **not written**, and a
map read back holds only the locations that had a mixture.  An unknown p̄ or
q̄ is written ``nan`` and read back as NaN.

What columns 10 and 11 mean (:ref:`def-p-q`, ``docs/definitions.md``).  Column
10 of a file written by
:func:`write_csv` is the paper's p̄ = T_m / T_o (Kucner et al. 2017, eq. 6);
the CLiFF-LHMP reference maps hold 1 there ("motion_ratio").  Column 11 is
what CLiFF-LHMP's predictor uses it for: ``TrajectoryPredictor.
_find_near_high_observed_SWGMM_in_cliffmap`` (``trajectory_predictor.py``,
commit ade62f9) takes, among the rows within the sampling radius, the one with
the largest ``cliff_map[index, 10]`` and samples from that row's location;
its own maps hold there ("observation_ratio") an observation count divided by
the largest count (the smallest values are k / 69 on THÖR1, k / 3 of
1/4764.6 on ATC).  With q̄ there (1.0 everywhere for a fixed camera) it picks
the first location in file order.  So :func:`write_csv` writes the
**observation share** ``n_observations / max(n_observations)`` over the
map's locations (:func:`observation_share`), and keeps q̄ only in the
netCDF.  The format has no place to say so: CLiFF-LHMP reads it with
``pandas.read_csv(header=None)`` and no comment character, so a header or a
``#`` line would be read as a row of data.  Reading a ``"lhmp"`` file,
column 10 becomes ``motion_probability``, column 11 the per-location variable
``observation_share``, and q̄ (``observation_ratio``) is NaN: unknown;
``attrs["pq_semantics"]`` says so.

Reference layouts read by :func:`read_csv`:

``layout="lhmp"``
    The 11 columns above, as shipped in CLiFF-LHMP
    (``x, y, motion_angle, velocity, cov1..cov4, weight, motion_ratio,
    observation_ratio``); the covariance is in (orientation, speed) order,
    like the mean (CLiFF-LHMP's Mahalanobis code uses mean = columns 3–4 and
    cov = [[cov1, cov2], [cov3, cov4]]).
``layout="online"``
    The 10 columns of ``test-bai-cpu/online-mod`` (``utils.read_cliff_map_data``):
    ``x, y, velocity, motion_angle, cov1..cov4, weight, motion_ratio``.  Mean
    *and covariance* are in (speed, orientation) order, so cov1 = Σρρ and
    cov4 = Σθθ, and they are swapped into our order on reading.  Evidence
    (online-mod at commit 6a16f46): ``utils.mean_cov_2d_vec`` builds
    ``m = [speed_mean, angle_mean]`` and ``c = [[var_speed, c], [c, var_angle]]``;
    ``mod_build_base.py`` ``build_cliff`` (≈ l. 81–86) writes
    ``mean[0], mean[1], cov[0,0], cov[0,1], cov[1,0], cov[1,1]`` and
    ``compute_sufficient_statistics`` (≈ l. 107) evaluates
    ``multivariate_normal.pdf([row[0], row[1] + 2πk], mean=m, cov=c)`` on rows
    ``(velocity, motion_angle)`` (``batch_process_data.py`` ≈ l. 44), i.e. the
    wrapped coordinate is the *second*; ``mod_online_update.py``
    ``update_cliff`` forms ``c = T/N − outer(μ, μ)`` with μ = (speed, angle).
    The last column is not a ratio: ``batch_process_data.py`` (≈ l. 54) sets
    ``motion_ratio = len(grid_data.data)``, the cumulative number of
    observations within the radius.  It is stored as ``n_observations`` (the
    largest value among a location's rows: ``combine_cliff`` concatenates
    old and new components, each with the count of its time); p̄ and q̄ are
    NaN.  Mean orientations in these files range beyond [0, 2π) (about
    −1.1 to 8.0 rad) and are wrapped.
``layout="auto"``
    By the number of columns: 11 → ``"lhmp"``, 10 → ``"online"``.

Rows of one location are consecutive rows with exactly the same (x, y);
locations keep the order of their first row.  Reading is strict: an empty
file, a row with the wrong number of columns, a cell that is not a number, or
a NaN x or y raises :class:`~cliffmap.errors.MapFormatError` naming the file,
row and column.  A component with a non-finite parameter, a negative mixing
factor or a covariance that is not symmetric positive definite raises too
(``invalid="raise"``), or is dropped (``invalid="drop"``; the count goes to
``attrs["dropped_components"]``).  The published reference maps need
``invalid="drop"``: their 5-digit rounding leaves some covariances singular
or indefinite, and the online-mod maps contain all-zero rows.  Their mixing
factors often do not sum to 1 (components were pruned without renormalising);
``normalize=True`` rescales a location whose weights sum differs from 1 by
more than 1e-9 (count in ``attrs["renormalized_locations"]``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cliffmap.circular import wrap_angle
from cliffmap.errors import InputError, MapFormatError
from cliffmap.fileutil import atomic_path
from cliffmap.io.maps.dispatch import read_map_bytes
from cliffmap.map import CliffMap

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["LAYOUTS", "Layout", "observation_share", "read_csv", "write_csv"]

#: Component parameters, in the order a problem with them is reported.
#: ``"cov"`` is the covariance as a whole (symmetry, definiteness).
FIELDS = ("weight", "theta", "rho", "cov_tt", "cov_tr", "cov_rt", "cov_rr", "cov")
_COV_FIELDS = FIELDS[3:7]

#: A location's weights are rescaled when their sum is further than this from 1.
NORMALIZE_TOLERANCE = 1e-9

#: What p and q mean in a map written by cliffmap.
PQ_PAPER = "cliffmap: p = T_m / T_o, q = T_o / T_t (Kucner et al. 2017, eqs. 6-7)"

_PQ_LHMP = (
    "read from an 11-column CSV: p is column 10 (files written by cliffmap.write_csv: "
    "p = T_m / T_o, Kucner et al. 2017 eq. 6; CLiFF-LHMP reference maps: motion_ratio = 1); "
    "q is unknown (NaN); column 11, the observation count / the map's largest count, "
    "is observation_share"
)

#: Name and attributes of the per-location variable that holds column 11 read back.
SHARE_VARIABLE = "observation_share"
SHARE_ATTRS = {
    "units": "1",
    "long_name": "observation count / the map's largest count (CLiFF-LHMP CSV column 11)",
}
_PQ_ONLINE = (
    "online-mod CSV: no p or q (NaN); its last column ('motion_ratio') is the cumulative "
    "number of observations within the radius, stored as n_observations"
)


@dataclass(frozen=True)
class Layout:
    """Column layout of a CSV map.

    Attributes
    ----------
    name : str
        ``"lhmp"`` or ``"online"``.
    columns : tuple of str
        Names of the file's columns, in file order (used in error messages).
    fields : dict
        0-based column of ``x``, ``y``, each of :data:`FIELDS` but ``"cov"``,
        and of ``p``/``q`` (lhmp) or ``count`` (online).
    """

    name: str
    columns: tuple[str, ...]
    fields: dict[str, int]

    def column_at(self, index: int) -> str:
        """``"N (name)"`` for the 0-based column ``index``, for messages.

        Parameters
        ----------
        index : int
            0-based column.
        """
        return f"{index + 1} ({self.columns[index]})"

    def column(self, field: str) -> str:
        """The column of ``field`` (``"cov"``: the range of all four), for messages.

        Parameters
        ----------
        field : str
            A field name of :attr:`fields`, or ``"cov"``.
        """
        if field != "cov":
            return self.column_at(self.fields[field])
        first, last = (
            min(self.fields[n] for n in _COV_FIELDS),
            max(self.fields[n] for n in _COV_FIELDS),
        )
        return f"{first + 1}-{last + 1} ({self.columns[first]}..{self.columns[last]})"


LAYOUTS = {
    "lhmp": Layout(
        "lhmp",
        ("x", "y", "theta", "rho", "cov_tt", "cov_tr", "cov_rt", "cov_rr", "weight", "p", "q"),
        {
            "x": 0,
            "y": 1,
            "theta": 2,
            "rho": 3,
            "cov_tt": 4,
            "cov_tr": 5,
            "cov_rt": 6,
            "cov_rr": 7,
            "weight": 8,
            "p": 9,
            "q": 10,
        },
    ),
    "online": Layout(
        "online",
        (
            "x",
            "y",
            "velocity",
            "motion_angle",
            "cov1",
            "cov2",
            "cov3",
            "cov4",
            "weight",
            "motion_ratio",
        ),
        # (speed, angle) order in the file: cov1 = Σρρ, cov2 = Σρθ, cov3 = Σθρ, cov4 = Σθθ
        {
            "x": 0,
            "y": 1,
            "rho": 2,
            "theta": 3,
            "cov_rr": 4,
            "cov_rt": 5,
            "cov_tr": 6,
            "cov_tt": 7,
            "weight": 8,
            "count": 9,
        },
    ),
}


# ------------------------------------------------------------ shared helpers
# Used by cliffmap.io.maps.xml as well: the flat component table, its checks,
# and the assembly of a map from it.


@dataclass
class Components:
    """A flat table of mixture components, one entry per component.

    Attributes
    ----------
    owner : ndarray of int, shape (n,)
        Index of the location each component belongs to.
    weight : ndarray, shape (n,)
    mean : ndarray, shape (n, 2)
        (θ, ρ).
    cov : ndarray, shape (n, 2, 2)
        (θ, ρ) order.
    """

    owner: NDArray[np.int64]
    weight: NDArray[np.float64]
    mean: NDArray[np.float64]
    cov: NDArray[np.float64]


def format_number(value: float) -> str:
    """The shortest decimal string that reads back as the same double (``repr``)."""
    return repr(float(value))


def component_problems(comps: Components) -> tuple[NDArray[np.int64], list[tuple[str, str]]]:
    """Find the first problem of every component.

    Returns
    -------
    problem : ndarray of int, shape (n,)
        Index into ``checks`` of the first failed check, -1 for a valid component.
    checks : list of (field, message)
        ``field`` is one of :data:`FIELDS`.
    """
    c = comps.cov.reshape(-1, 4)
    with np.errstate(invalid="ignore", over="ignore"):
        det = c[:, 0] * c[:, 3] - c[:, 1] * c[:, 2]
        tests = [
            ("weight", ~np.isfinite(comps.weight), "mixing factor is not a finite number"),
            ("weight", comps.weight < 0, "mixing factor is negative"),
            ("theta", ~np.isfinite(comps.mean[:, 0]), "mean orientation is not a finite number"),
            ("rho", ~np.isfinite(comps.mean[:, 1]), "mean speed is not a finite number"),
            *(
                (name, ~np.isfinite(c[:, i]), "covariance entry is not a finite number")
                for i, name in enumerate(_COV_FIELDS)
            ),
            (
                "cov",
                ~np.isclose(c[:, 1], c[:, 2], rtol=1e-9, atol=0.0),
                "covariance is not symmetric",
            ),
            (
                "cov",
                ~((c[:, 0] > 0) & (c[:, 3] > 0) & (det > 0)),
                "covariance is not positive definite",
            ),
        ]
    problem = np.full(comps.weight.shape[0], -1, dtype=np.int64)
    for i in range(len(tests) - 1, -1, -1):  # last assignment wins: the first failed check
        problem[tests[i][1]] = i
    return problem, [(field, message) for field, _, message in tests]


#: Why a p̄ or q̄ value is refused.
PQ_RANGE_MESSAGE = "must be in [0, 1], or nan if unknown"


def pq_out_of_range(values: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Which p̄ or q̄ values are neither NaN (unknown) nor in [0, 1]."""
    return ~(np.isnan(values) | ((values >= 0) & (values <= 1)))


def _zero_sum_problem(comps: Components, keep: NDArray[np.bool_], n_loc: int) -> NDArray:
    """Valid components of locations whose valid weights sum to 0."""
    sums = np.bincount(comps.owner[keep], weights=comps.weight[keep], minlength=n_loc)
    return keep & (sums[comps.owner] == 0)


def _normalized(comps: Components, n_loc: int) -> tuple[NDArray[np.float64], int]:
    """Weights rescaled to sum to 1 where the sum is off by more than the tolerance."""
    sums = np.bincount(comps.owner, weights=comps.weight, minlength=n_loc)
    off = np.abs(sums - 1.0) > NORMALIZE_TOLERANCE
    weight = np.where(off[comps.owner], comps.weight / sums[comps.owner], comps.weight)
    return weight, int(np.count_nonzero(off & (np.bincount(comps.owner, minlength=n_loc) > 0)))


def _select(comps: Components, keep: NDArray) -> Components:
    """The components picked by a mask or an index array."""
    return Components(comps.owner[keep], comps.weight[keep], comps.mean[keep], comps.cov[keep])


def assemble_map(
    locations: dict[str, Any],
    comps: Components,
    *,
    error_at: Callable[[int, str, str], MapFormatError],
    invalid: str = "raise",
    normalize: bool = True,
    attrs: dict[str, Any] | None = None,
) -> CliffMap:
    """Check the components, drop or refuse bad ones, and build the map.

    Parameters
    ----------
    locations : dict
        ``x``, ``y`` (shape (L,)) and any per-location keyword of
        :meth:`CliffMap.from_components` (``motion_probability``, ...).
    comps : Components
        In file order; ``error_at(k, field, message)`` builds the error for
        component ``k``.
    invalid : {"raise", "drop"}
    normalize : bool
        Rescale weights whose sum is off by more than :data:`NORMALIZE_TOLERANCE`.
    attrs : dict, optional
        Map attributes; ``dropped_components`` and ``renormalized_locations``
        are added.
    """
    _check_option("invalid", invalid, ("raise", "drop"))
    n_loc = len(locations["x"])
    problem, checks = component_problems(comps)
    zero = _zero_sum_problem(comps, problem < 0, n_loc)
    problem[zero] = len(checks)
    checks.append(("weight", "the mixing factors of this location sum to 0"))
    bad = np.flatnonzero(problem >= 0)
    if bad.size and invalid == "raise":
        k = int(bad[0])
        field, message = checks[problem[k]]
        raise error_at(k, field, f"{message} (pass invalid='drop' to skip such components)")
    kept = _select(comps, problem < 0)
    kept = _select(kept, np.argsort(kept.owner, kind="stable"))
    weight, renormalized = _normalized(kept, n_loc) if normalize else (kept.weight, 0)
    mean = np.column_stack([wrap_angle(kept.mean[:, 0]), kept.mean[:, 1]])
    bounds = np.searchsorted(kept.owner, np.arange(n_loc + 1))
    per_loc = [slice(bounds[i], bounds[i + 1]) for i in range(n_loc)]
    extra = {key: value for key, value in locations.items() if key not in ("x", "y")}
    extra.setdefault("motion_probability", np.full(n_loc, np.nan))
    extra.setdefault("observation_ratio", np.full(n_loc, np.nan))
    attrs = dict(attrs or {})
    attrs.update({"dropped_components": int(bad.size), "renormalized_locations": renormalized})
    return CliffMap.from_components(
        locations["x"],
        locations["y"],
        [weight[s] for s in per_loc],
        [mean[s] for s in per_loc],
        [kept.cov[s] for s in per_loc],
        attrs=attrs,
        **extra,
    )


def component_table(ds: xr.Dataset) -> tuple[Components, NDArray[np.int64]]:
    """All components of a map's dataset, location by location, and their index within the location.

    Parameters
    ----------
    ds : xarray.Dataset
        A map's dataset (its ``n_components`` and mixture variables).
    """
    n_comp = ds["n_components"].values
    mask = np.arange(ds.sizes["component"])[None, :] < n_comp[:, None]
    owner, index = np.nonzero(mask)
    comps = Components(
        owner,
        ds["weight"].values[mask],
        np.column_stack([ds["mean_theta"].values[mask], ds["mean_speed"].values[mask]]),
        ds["covariance"].values[mask].reshape(-1, 2, 2),
    )
    return comps, index


def exportable_components(cliffmap: CliffMap) -> tuple[Components, NDArray[np.int64]]:
    """:func:`component_table`, refusing a map whose components are not valid.

    Raises
    ------
    InputError
        Naming the location and component, before any file is touched.
    """
    xy = np.column_stack([cliffmap.x, cliffmap.y])
    if not np.isfinite(xy).all():
        location = int(np.flatnonzero(~np.isfinite(xy).all(axis=1))[0])
        raise InputError(f"cannot export: location {location} has a non-finite x or y")
    comps, index = component_table(cliffmap.dataset)
    problem, checks = component_problems(comps)
    bad = np.flatnonzero(problem >= 0)
    if bad.size:
        k = int(bad[0])
        field, message = checks[problem[k]]
        raise InputError(
            f"cannot export: location {comps.owner[k]}, component {index[k]}: {field}: {message}"
        )
    return comps, index


def _check_option(name: str, value: str, allowed: Iterable[str]) -> None:
    allowed = tuple(allowed)
    if value not in allowed:
        choices = ", ".join(repr(a) for a in allowed)
        raise InputError(f"unknown {name} {value!r}; expected one of {choices}", column=name)


# ------------------------------------------------------------------- writing
def observation_share(cliffmap: CliffMap) -> NDArray[np.float64]:
    """Column 11 of the CSV: each location's observation count / the map's largest count.

    ``n_observations / max(n_observations)`` over the map's locations, 0 for a
    location whose count is unknown (-1) when others are known.  A map with no
    count at all (e.g. read from a CSV or an XML of another tool) gives its
    ``observation_share`` if it has one (read from a CSV), else q̄ as before.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.

    Returns
    -------
    ndarray of float, shape (L,)
    """
    ds = cliffmap.dataset
    count = ds["n_observations"].to_numpy()
    known = count >= 0
    if known.any():
        largest = count[known].max()
        if largest > 0:
            return np.where(known, count / largest, 0.0)
        return np.zeros(count.size)
    if SHARE_VARIABLE in ds.variables:
        return ds[SHARE_VARIABLE].to_numpy().astype(float)
    return ds["observation_ratio"].to_numpy().astype(float)


def _format_row(values: Iterable[float]) -> str:
    return ",".join(format_number(v) for v in values) + "\n"


def write_csv(cliffmap: CliffMap, path: str | os.PathLike[str]) -> Path:
    """Write a map as an 11-column CSV (module docstring), atomically.

    One row per mixture component: ``x, y, theta, rho, cov_tt, cov_tr,
    cov_rt, cov_rr, weight, p, share``, no header: ``share`` is
    :func:`observation_share`, what CLiFF-LHMP ranks locations by (module
    docstring), not q̄.  Locations without components are not written (the
    format cannot hold them), nor are q̄, trust, counts and times.

    Parameters
    ----------
    cliffmap : CliffMap
    path : str or os.PathLike

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    InputError
        A component is not valid (non-finite, negative weight, covariance not
        symmetric positive definite); nothing is written.
    """
    comps, _ = exportable_components(cliffmap)
    ds = cliffmap.dataset
    per_loc = [ds[name].to_numpy()[comps.owner] for name in ("x", "y")]
    pq = [
        ds["motion_probability"].to_numpy()[comps.owner],
        observation_share(cliffmap)[comps.owner],
    ]
    table = np.column_stack(
        [*per_loc, comps.mean, comps.cov.reshape(-1, 4), comps.weight, *pq]
    ).tolist()
    target = Path(path)
    with atomic_path(target) as tmp, tmp.open("w", encoding="utf-8", newline="\n") as out:
        for row in table:
            out.write(_format_row(row))
    return target


# ------------------------------------------------------------------- reading
@dataclass
class _Table:
    values: NDArray[np.float64]  # (n, ncol)
    rows: NDArray[np.int64]  # 1-based line number of each row


def _read_lines(path: Path) -> tuple[list[str], NDArray[np.int64]]:
    """Non-blank lines of a text file and their 1-based line numbers."""
    try:
        text = read_map_bytes(path).decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MapFormatError(f"not a UTF-8 text file (byte {exc.start})", path) from None
    numbered = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip()]
    if not numbered:
        raise MapFormatError("empty file: no rows", path)
    return [line for _, line in numbered], np.array([i for i, _ in numbered], dtype=np.int64)


def _pick_layout(layout: str, n_columns: int, path: Path, row: int) -> Layout:
    _check_option("layout", layout, ("lhmp", "online", "auto"))
    by_width = {len(lay.columns): lay for lay in LAYOUTS.values()}
    chosen = by_width.get(n_columns) if layout == "auto" else LAYOUTS[layout]
    if chosen is None or len(chosen.columns) != n_columns:
        expected = " or ".join(f"{len(v.columns)} ({k})" for k, v in LAYOUTS.items())
        if layout != "auto":
            expected = f"{len(LAYOUTS[layout].columns)} for layout={layout!r}"
        raise MapFormatError(f"{n_columns} columns; expected {expected}", path, row)
    return chosen


def _parse_cells(lines: list[str], rows: NDArray[np.int64], layout: Layout, path: Path) -> _Table:
    width = len(layout.columns)
    counts = np.fromiter((line.count(",") + 1 for line in lines), np.int64, len(lines))
    wrong = np.flatnonzero(counts != width)
    if wrong.size:
        i = int(wrong[0])
        raise MapFormatError(f"{counts[i]} columns; expected {width}", path, int(rows[i]))
    cells = np.array([line.split(",") for line in lines], dtype=str)
    try:
        return _Table(cells.astype(np.float64), rows)
    except ValueError:
        pass
    for i, row in enumerate(cells):  # only on the error path: find the cell
        for j, cell in enumerate(row):
            try:
                float(cell)
            except ValueError:
                message = f"not a number: {cell.strip()!r}"
                raise MapFormatError(message, path, int(rows[i]), layout.column_at(j)) from None
    raise AssertionError("unreachable")  # pragma: no cover


def _column(table: _Table, layout: Layout, field: str) -> NDArray[np.float64]:
    return table.values[:, layout.fields[field]]


def _group_locations(table: _Table, layout: Layout, path: Path) -> NDArray[np.int64]:
    """Location index of every row: runs of consecutive rows with the same (x, y)."""
    xy = table.values[:, [layout.fields["x"], layout.fields["y"]]]
    for k, name in enumerate(("x", "y")):
        bad = np.flatnonzero(~np.isfinite(xy[:, k]))
        if bad.size:
            row = int(table.rows[bad[0]])
            raise MapFormatError("location is not a finite number", path, row, layout.column(name))
    new = np.r_[True, np.any(xy[1:] != xy[:-1], axis=1)]
    starts = np.flatnonzero(new)
    seen: dict[tuple[float, float], int] = {}
    for start in starts.tolist():
        key = (float(xy[start, 0]), float(xy[start, 1]))
        if key in seen:
            raise MapFormatError(
                f"location {key} already had rows from row {seen[key]}; the rows of one "
                "location must be consecutive",
                path,
                int(table.rows[start]),
                layout.column("x"),
            )
        seen[key] = int(table.rows[start])
    return np.cumsum(new) - 1


def _lhmp_locations(
    table: _Table, layout: Layout, owner: NDArray, starts: NDArray, path: Path
) -> dict[str, Any]:
    """p and the observation share of each location: equal on all its rows, in [0, 1] or NaN."""
    out = {}
    for field, key in (("p", "motion_probability"), ("q", SHARE_VARIABLE)):
        col = _column(table, layout, field)
        first = col[starts][owner]
        differs = ~((col == first) | (np.isnan(col) & np.isnan(first)))
        for mask, message in (
            (pq_out_of_range(col), PQ_RANGE_MESSAGE),
            (differs, "differs from the first row of the same location"),
        ):
            if mask.any():
                row = int(table.rows[np.flatnonzero(mask)[0]])
                raise MapFormatError(message, path, row, layout.column(field))
        out[key] = col[starts]
    return out


def _online_locations(
    table: _Table, layout: Layout, owner: NDArray, starts: NDArray, path: Path
) -> dict[str, Any]:
    """The observation count of each location: the largest on its rows."""
    count = _column(table, layout, "count")
    bad = ~(np.isfinite(count) & (count >= 0) & (count == np.round(count)))
    if bad.any():
        row = int(table.rows[np.flatnonzero(bad)[0]])
        raise MapFormatError(
            "observation count must be a non-negative integer", path, row, layout.column("count")
        )
    return {"n_observations": np.maximum.reduceat(count, starts).astype(np.int64)}


def read_csv(
    path: str | os.PathLike[str],
    layout: str = "auto",
    *,
    invalid: str = "raise",
    normalize: bool = True,
) -> CliffMap:
    """Read a CSV map: ours, CLiFF-LHMP's, or online-mod's (module docstring).

    Parameters
    ----------
    path : str or os.PathLike
    layout : {"lhmp", "online", "auto"}
        Column layout; ``"auto"`` picks by the number of columns.
    invalid : {"raise", "drop"}
        What to do with a component with a non-finite parameter, a negative
        mixing factor or a covariance that is not symmetric positive definite.
    normalize : bool
        Rescale each location's weights to sum to 1 where the sum is off by
        more than 1e-9 (foreign maps pruned components, or rounded them).

    Returns
    -------
    CliffMap
        θ wrapped to [0, 2π); covariances in (θ, ρ) order.  From a ``"lhmp"``
        file, q̄ is NaN and column 11 is the variable ``observation_share``.  ``attrs`` has
        ``input_format`` (``"csv-lhmp"`` or ``"csv-online"``), ``source``,
        ``pq_semantics`` (what p and q are), ``dropped_components`` and
        ``renormalized_locations``.

    Raises
    ------
    MapFormatError
        Naming the file, row (line) and column of the first problem.
    """
    path = Path(path)
    lines, rows = _read_lines(path)
    chosen = _pick_layout(layout, lines[0].count(",") + 1, path, int(rows[0]))
    table = _parse_cells(lines, rows, chosen, path)
    owner = _group_locations(table, chosen, path)
    starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    per_location = _lhmp_locations if chosen.name == "lhmp" else _online_locations
    locations = per_location(table, chosen, owner, starts, path)
    share = locations.pop(SHARE_VARIABLE, None)
    locations["x"] = _column(table, chosen, "x")[starts]
    locations["y"] = _column(table, chosen, "y")[starts]
    cov = np.stack([_column(table, chosen, name) for name in _COV_FIELDS], axis=1)
    comps = Components(
        owner,
        _column(table, chosen, "weight"),
        np.column_stack([_column(table, chosen, "theta"), _column(table, chosen, "rho")]),
        cov.reshape(-1, 2, 2),
    )

    def error_at(k: int, field: str, message: str) -> MapFormatError:
        return MapFormatError(message, path, int(rows[k]), chosen.column(field))

    attrs = {
        "input_format": f"csv-{chosen.name}",
        "source": str(path),
        "pq_semantics": _PQ_LHMP if chosen.name == "lhmp" else _PQ_ONLINE,
    }
    cmap = assemble_map(
        locations, comps, error_at=error_at, invalid=invalid, normalize=normalize, attrs=attrs
    )
    if share is not None:
        cmap.dataset[SHARE_VARIABLE] = ("location", share)
        cmap.dataset[SHARE_VARIABLE].attrs.update(SHARE_ATTRS)
    return cmap
