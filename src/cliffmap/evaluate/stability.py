r"""Stability maps: how much a location's flow changes between sessions (paper eqs. 20–22).

Each location's SWGMM is discretised on a state space
:math:`\Gamma = \{(\Theta, P)\}` of orientation bins (width ΔΘ over [0, 2π))
and speed bins (width ΔP over [0, P_max]): :math:`x_\gamma` is the density
at the bin centre times the bin area, normalised over Γ.  For maps ``a`` and
``b`` of the same locations (eq. 21–22)

.. math:: \mathrm{KLD}(x^a \| x^b) = \sum_\gamma x^a_\gamma \log \frac{x^a_\gamma}{x^b_\gamma},
          \qquad \mathrm{sKLD} = \mathrm{KLD}(x^a \| x^b) + \mathrm{KLD}(x^b \| x^a),

and the stability of location ``k`` over ``n`` sessions is the sum over all
pairs (eq. 20), :math:`I(k) = \sum_{i<j} \mathrm{sKLD}(k)_{i,j}` (each unordered
pair once).  Lower is more stable.  ``eps`` is added to the density at every
state before normalising, which keeps the divergence finite where one map
puts no mass.  A location that has no distribution in one of the sessions is
NaN: there is nothing to compare (its p̄ says how often it saw motion).

Maps of stations (``--at-stations``, no grid step) are of the same locations
when each session has the same stations, each within half the distance
between two stations of where it was in the first session (a station's mean
position moves by a few centimetres between sessions): each station is
compared with itself, in the first map's order.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cliffmap import swgmm
from cliffmap.circular import TWO_PI
from cliffmap.errors import InputError
from cliffmap.map import CliffMap

__all__ = ["MAX_STATES", "discretised", "stability", "symmetric_kl"]

#: Largest discretised state space (orientation bins × speed bins).
MAX_STATES = 100_000


def discretised(
    cliffmap: CliffMap,
    theta_bin: float = np.pi / 8,
    speed_bin: float = 0.05,
    max_speed: float | None = None,
    eps: float = 1e-9,
) -> NDArray[np.float64]:
    """Every location's SWGMM on the (Θ, P) state space, shape (L, nΘ · nP).

    Rows of locations without a distribution are NaN.  ``max_speed`` defaults
    to the largest mean speed plus three standard deviations over the map.

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    theta_bin : float
        Orientation bin width, rad.
    speed_bin : float
        Speed bin width, m/s.
    max_speed : float, optional
        Largest speed of the state space, m/s.
    eps : float
        Added to the density at every state, so that the KL divergences stay finite.
    """
    if max_speed is None:
        max_speed = _speed_reach(cliffmap)
    n_theta = max(1, round(TWO_PI / theta_bin))
    n_speed = max(1, int(np.ceil(max_speed / speed_bin)))
    if n_theta * n_speed > MAX_STATES:
        raise InputError(
            f"{n_theta} x {n_speed} states exceed {MAX_STATES}: use larger bins", column="bins"
        )
    t = (np.arange(n_theta) + 0.5) * TWO_PI / n_theta
    s = (np.arange(n_speed) + 0.5) * speed_bin
    tt, ss = np.meshgrid(t, s, indexing="ij")
    states = np.column_stack([tt.ravel(), ss.ravel()])
    out = np.full((cliffmap.n_locations, states.shape[0]), np.nan)
    for location in range(cliffmap.n_locations):
        weights, means, covs = cliffmap.mixture(location)
        if weights.size:
            x = swgmm.pdf(states, weights, means, covs) + eps
            out[location] = x / x.sum()
    return out


def _speed_reach(cliffmap: CliffMap) -> float:
    """Largest mean speed plus three standard deviations over the map (1 m/s if empty)."""
    ds = cliffmap.dataset
    reach = (ds["mean_speed"] + 3 * np.sqrt(ds["covariance"].isel(i=1, j=1))).to_numpy()
    return float(np.nanmax(reach)) if np.isfinite(reach).any() else 1.0


def symmetric_kl(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. 22 row by row: ``Σ (a - b) log(a / b)`` (= KLD(a‖b) + KLD(b‖a)), in nats.

    Parameters
    ----------
    a, b : ndarray, shape (L, S)
        Discrete distributions, one per row, with no zero entries.
    """
    return np.sum((a - b) * np.log(a / b), axis=-1)


def stability(
    maps: Sequence[CliffMap],
    theta_bin: float = np.pi / 8,
    speed_bin: float = 0.05,
    max_speed: float | None = None,
) -> NDArray[np.float64]:
    """Eq. 20 for every location: summed pairwise sKLD over the sessions' maps.

    Parameters
    ----------
    maps : sequence of CliffMap
        The sessions' maps, on the same locations: the same grid, or the same
        stations (module docstring).
    theta_bin, speed_bin : float
        Bin widths of the state space, rad and m/s (:func:`discretised`).
    max_speed : float, optional
        Largest speed of the state space, m/s; default from all the maps.

    Returns
    -------
    ndarray, shape (L,)
        :math:`I(k)` for each location of the first map, in its order.

    Raises
    ------
    InputError
        Fewer than two maps, or maps whose locations differ.
    """
    if len(maps) < 2:
        raise InputError("a stability map needs at least two maps")
    first = maps[0]
    orders = [np.arange(first.n_locations)]
    for other in maps[1:]:
        order = _same_locations(first, other)
        if order is None:
            raise InputError(
                "the maps do not share their locations: build them on one grid (the same "
                "--step and --bounds), or rebuild maps of stations on one grid first, e.g. "
                "cliffmap impute s.nc --step 0.25 --bounds 0,4,0,3.5 -o dense.nc"
            )
        orders.append(order)
    if max_speed is None:
        max_speed = max(_speed_reach(m) for m in maps)
    states = [
        discretised(m, theta_bin, speed_bin, max_speed)[order]
        for m, order in zip(maps, orders, strict=True)
    ]
    total = np.zeros(first.n_locations)
    for a, b in itertools.combinations(states, 2):
        total += symmetric_kl(a, b)
    return total


def _same_locations(first: CliffMap, other: CliffMap) -> NDArray[np.int64] | None:
    """Which location of ``other`` is each of ``first``'s, or None if they are not the same.

    The same points (to 1e-6 m), or, for two maps of stations, the same
    stations moved between sessions (module docstring).

    Parameters
    ----------
    first, other : CliffMap
        Two sessions' maps.
    """
    if other.n_locations != first.n_locations:
        return None
    here = np.column_stack([first.x, first.y])
    there = np.column_stack([other.x, other.y])
    if np.allclose(there, here, atol=1e-6):
        return np.arange(first.n_locations)
    if first.step is not None or other.step is not None or first.n_locations < 2:
        return None
    tree = cKDTree(here)
    spacing = tree.query(here, k=2)[0][:, 1].min()
    distance, index = tree.query(there)  # the first map's station nearest to each of other's
    if distance.max() >= spacing / 2 or np.unique(index).size != index.size:
        return None
    order = np.empty_like(index)
    order[index] = np.arange(index.size)
    return order
