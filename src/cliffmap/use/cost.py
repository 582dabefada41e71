r"""The flow-aware "Down-The-CLiFF" (DTC) cost of moving through a CLiFF-map.

A motion with velocity :math:`V = (\alpha, v)` (direction of motion, speed)
that ends at a point whose nearest location has the SWGMM
:math:`\{\pi_j, \mu_j, \Sigma_j\}` and the ratios :math:`\bar p, \bar q` costs

.. math:: c_c(x, V) = \bar p\,\bar q \sum_j \pi_j\,
          \min\big(D_j(V), D_{\max}\big), \qquad
          D_j(V) = \sqrt{\delta_j^T \Sigma_j^{-1} \delta_j}, \qquad
          \delta_j = \big(\mathrm{wrap}(\alpha - \mu_{j\theta}),\; v - \mu_{j\rho}\big)

— the Mahalanobis distance of the motion to each component, weighted by its
mixing factor and by the trust :math:`\bar p \bar q` of the location
(Palmieri et al., ICRA 2017, the CLiFF-RRT* planner; Swaminathan et al.,
IROS 2018, "Down the CLiFF", eq. 4).  Moving with a strong, well-observed
flow is cheap; across or against it is expensive; where nothing was
observed it is free.  A path segment from state :math:`a` to :math:`b` is cut
into pieces no longer than ``resolution``, and each piece costs

.. math:: c = w_d\,\lVert x_b - x_a \rVert + w_q\,(1 - \langle q_a, q_b \rangle^2)
          + w_c\,c_c(x_b, (\alpha_{ab}, v))

with :math:`\langle q_a, q_b\rangle = \cos\frac{h_b - h_a}{2}` the dot product
of the heading quaternions (so the middle term is
:math:`\sin^2\frac{h_b - h_a}{2}`), :math:`\alpha_{ab}` the direction from
:math:`x_a` to :math:`x_b`, and :math:`v` the robot's intended speed
(Swaminathan et al. 2018, eq. 5).

**Wrapping.**  :math:`\mathrm{wrap}` maps the orientation difference to
:math:`[-\pi, \pi)`.  The public C++ implementation
(``ompl_mod_objectives``, ``DTCOptimizationObjective::motionCost``) brings
:math:`\alpha` and :math:`\mu_\theta` each to :math:`(-\pi, \pi]` with
``atan2(sin, cos)`` and subtracts them without wrapping the difference, so a
motion at :math:`\alpha = -3.1` along a flow of mean :math:`3.1` rad — both
pointing along −x, 0.08 rad apart — is charged as if it were 6.2 rad off.
``wrap=False`` reproduces that behaviour, for comparison only.

**Where the map says nothing.**  A point answers to the location whose cell
holds it: the nearest location, if the point is no further than half a cell
(:func:`cell_size`) from it along x and along y — the grid lookup of
``cliffmap_ros`` (``CLiFFMap::operator()``), which returns an empty location
outside the grid.  A point outside every cell (beyond the map, or in an
unobserved hole of a map that lists only its fitted locations, such as a
CLiFF-LHMP CSV) and a point whose location has no distribution cost 0; points
that are not finite cost NaN.  Unknown (NaN) :math:`\bar p` or :math:`\bar q`
count as 1.  A component whose covariance is not positive definite is
infinitely far (:math:`D_j = \infty`, so it costs :math:`D_{\max}`, as the
C++ code charges its threshold for a singular :math:`\Sigma_j`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cliffmap.circular import angle_difference, wrap_angle
from cliffmap.grid import median_spacing
from cliffmap.use.query import nearest_location

if TYPE_CHECKING:
    from cliffmap.map import CliffMap

__all__ = ["PathCost", "cell_size", "flow_cost", "mahalanobis", "path_cost"]


def cell_size(cliffmap: CliffMap) -> float:
    """The side of a location's cell, m: the map's grid ``step``.

    A map without one (read from CSV, or built on explicit locations, whose
    ``step`` is NaN) gets the median distance from a location to its nearest
    neighbour; a single location without a step, its radius (NaN if it has
    none: then every point is in its cell).

    Parameters
    ----------
    cliffmap : CliffMap
        The map.
    """
    step = cliffmap.step
    if step is not None:
        return step
    if cliffmap.n_locations < 2:
        return float(cliffmap.dataset.attrs.get("radius", np.nan))
    return median_spacing(cliffmap.x, cliffmap.y)


def _signed_angle(theta: ArrayLike) -> NDArray[np.float64]:
    """``atan2(sin θ, cos θ)``: the angle in ``(-π, π]``, as the C++ code keeps it."""
    theta = np.asarray(theta, dtype=float)
    return np.arctan2(np.sin(theta), np.cos(theta))


def mahalanobis(
    theta: ArrayLike,
    speed: ArrayLike,
    means: ArrayLike,
    covariances: ArrayLike,
    *,
    wrap: bool = True,
) -> NDArray[np.float64]:
    r"""Mahalanobis distance :math:`D_j` of velocities to Gaussian components.

    .. math:: D^2 = \frac{\sigma_{\rho\rho}\delta_\theta^2
              - 2\sigma_{\theta\rho}\delta_\theta\delta_\rho
              + \sigma_{\theta\theta}\delta_\rho^2}{\det\Sigma}

    with :math:`\delta_\theta = \mathrm{wrap}(\theta - \mu_\theta) \in [-\pi, \pi)`
    (``wrap=True``), or the difference of both angles taken in
    :math:`(-\pi, \pi]` without wrapping (``wrap=False``, the public C++ code).

    Parameters
    ----------
    theta, speed : array_like, shape (...)
    means : array_like, shape (..., J, 2)
    covariances : array_like, shape (..., J, 2, 2)
        Broadcast against ``theta[..., None]``.
    wrap : bool
        Wrap the orientation difference to :math:`[-\pi, \pi)` (True) or take
        it as the public C++ code does (False).

    Returns
    -------
    numpy.ndarray, shape (..., J)
        ``inf`` for a covariance that is not positive definite.
    """
    mu = np.asarray(means, dtype=float)
    cov = np.asarray(covariances, dtype=float)
    theta = np.asarray(theta, dtype=float)[..., None]
    if wrap:
        d_theta = angle_difference(theta, mu[..., 0])
    else:
        d_theta = _signed_angle(theta) - _signed_angle(mu[..., 0])
    d_rho = np.asarray(speed, dtype=float)[..., None] - mu[..., 1]
    s00, s01, s11 = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    det = s00 * s11 - s01 * s01
    definite = (s00 > 0) & (det > 0)
    safe_det = np.where(definite, det, 1.0)
    squared = (s11 * d_theta**2 - 2.0 * s01 * d_theta * d_rho + s00 * d_rho**2) / safe_det
    return np.where(definite, np.sqrt(np.maximum(squared, 0.0)), np.inf)


def flow_cost(
    cliffmap: CliffMap,
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    speed: ArrayLike,
    *,
    wrap: bool = True,
    max_distance: float = np.inf,
    use_mixing_factor: bool = True,
) -> NDArray[np.float64]:
    r"""The flow term :math:`c_c` (module docstring) of velocities at points.

    Parameters
    ----------
    cliffmap : CliffMap
    x, y, theta, speed : array_like
        Points (m) and the velocity there (direction of motion, rad; m/s);
        broadcast against each other.
    wrap : bool
        Wrap the orientation difference (correct); False reproduces the
        public C++ code's unwrapped difference.
    max_distance : float
        :math:`D_{\max}`, the cap on each component's distance (the C++
        code's ``mahalanobis_distance_threshold``); no cap by default.
    use_mixing_factor : bool
        Weight each component by :math:`\pi_j` (the C++ option of that name).

    Returns
    -------
    numpy.ndarray
        The broadcast shape; 0 outside every cell and where the location has
        no distribution, NaN at non-finite points.
    """
    px, py, t, s = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, theta, speed)))
    location = nearest_location(cliffmap, px, py).ravel()
    pick = np.maximum(location, 0)
    half = np.nan_to_num(0.5 * cell_size(cliffmap) * (1.0 + 1e-9), nan=np.inf)
    inside = (np.abs(px.ravel() - cliffmap.x[pick]) <= half) & (
        np.abs(py.ravel() - cliffmap.y[pick]) <= half
    )
    weights, means, covs = cliffmap.components_at(np.where(inside, location, -1))
    used = weights > 0
    means = np.where(used[..., None], means, 0.0)
    covs = np.where(used[..., None, None], covs, np.eye(2))
    distance = np.minimum(mahalanobis(t.ravel(), s.ravel(), means, covs, wrap=wrap), max_distance)
    factor = weights if use_mixing_factor else used.astype(float)
    ds = cliffmap.dataset
    trust = np.nan_to_num(ds["motion_probability"].to_numpy()[pick], nan=1.0) * np.nan_to_num(
        ds["observation_ratio"].to_numpy()[pick], nan=1.0
    )
    cost = trust * np.sum(np.where(used, factor * distance, 0.0), axis=-1)
    return np.where(location < 0, np.nan, cost).reshape(px.shape)


@dataclass(frozen=True)
class PathCost:
    """The DTC cost of each segment of a path, and its three terms (unweighted).

    Attributes
    ----------
    total : ndarray, shape (n - 1,)
        :math:`w_d c_d + w_q c_q + w_c c_c` of each segment.
    distance, turning, flow : ndarray, shape (n - 1,)
        :math:`c_d` (m), :math:`c_q` and :math:`c_c`, summed over its pieces.
    """

    total: NDArray[np.float64]
    distance: NDArray[np.float64]
    turning: NDArray[np.float64]
    flow: NDArray[np.float64]


def path_cost(
    cliffmap: CliffMap,
    path: ArrayLike,
    speed: float,
    *,
    resolution: float | None = None,
    weights: tuple[float, float, float] = (1.0, 1.0, 1.0),
    wrap: bool = True,
    max_distance: float = np.inf,
    use_mixing_factor: bool = True,
) -> PathCost:
    r"""The DTC cost (module docstring) of every segment of a path.

    Parameters
    ----------
    cliffmap : CliffMap
    path : array_like, shape (n, 2) or (n, 3)
        Waypoints ``x, y`` (m), optionally with a heading ``h`` (rad).  Without
        headings each waypoint's heading is the direction of the segment
        arriving at it (the first: of the segment leaving it), so
        :math:`c_q` measures the turns.
    speed : float
        The robot's intended speed :math:`v`, m/s (the C++ code's maximum
        vehicle speed).
    resolution : float, optional
        Longest piece, m (segments are cut into equal pieces; linear in
        position, shortest arc in heading); default :func:`cell_size`.
    weights : (w_d, w_q, w_c)
    wrap, max_distance, use_mixing_factor
        As in :func:`flow_cost`.

    Returns
    -------
    PathCost
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] not in (2, 3) or path.shape[0] < 2:
        raise ValueError("path must be an (n, 2) or (n, 3) array with n >= 2")
    if not np.isfinite(path).all():
        raise ValueError("path has non-finite waypoints")
    step = float(resolution if resolution is not None else cell_size(cliffmap))
    if not step > 0:
        raise ValueError(f"resolution must be positive, not {step}")
    xy = path[:, :2]
    delta = np.diff(xy, axis=0)
    if path.shape[1] == 3:
        heading = path[:, 2]
    else:
        arriving = np.arctan2(delta[:, 1], delta[:, 0])
        heading = np.concatenate([arriving[:1], arriving])
    length = np.hypot(delta[:, 0], delta[:, 1])
    pieces = np.maximum(np.ceil(length / step).astype(np.int64), 1)
    segment = np.repeat(np.arange(length.size), pieces)
    first = np.concatenate([[0], np.cumsum(pieces)[:-1]])
    k = np.arange(pieces.sum()) - np.repeat(first, pieces)
    turn = angle_difference(heading[1:], heading[:-1])

    def at(fraction: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        points = xy[segment] + fraction[:, None] * delta[segment]
        return points, wrap_angle(heading[segment] + fraction * turn[segment])

    start, h_start = at(k / pieces[segment])
    end, h_end = at((k + 1) / pieces[segment])
    step_xy = end - start
    d = np.hypot(step_xy[:, 0], step_xy[:, 1])
    q = np.sin(angle_difference(h_end, h_start) / 2.0) ** 2
    alpha = np.arctan2(step_xy[:, 1], step_xy[:, 0])
    c = flow_cost(
        cliffmap,
        end[:, 0],
        end[:, 1],
        alpha,
        speed,
        wrap=wrap,
        max_distance=max_distance,
        use_mixing_factor=use_mixing_factor,
    )
    sums = [
        np.bincount(segment, values, minlength=length.size).astype(float, copy=False)
        for values in (d, q, c)
    ]
    w_d, w_q, w_c = weights
    return PathCost(w_d * sums[0] + w_q * sums[1] + w_c * sums[2], *sums)
