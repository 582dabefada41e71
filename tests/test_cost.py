"""Down-The-CLiFF cost against brute force and hand values; the wrapped against the unwrapped."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import mahalanobis as scipy_mahalanobis

from cliffmap.map import CliffMap
from cliffmap.use.cost import mahalanobis, path_cost

TWO_PI = 2 * np.pi


def one_flow(theta: float, cov=(0.1, 0.04), p=0.5, q=0.8) -> CliffMap:
    """A 3 x 3 grid at 1 m, the same single flow everywhere."""
    gx, gy = np.meshgrid(np.arange(3.0), np.arange(3.0))
    n = gx.size
    return CliffMap.from_components(
        gx.ravel(), gy.ravel(), [[1.0]] * n, [[[theta, 1.0]]] * n,
        [[np.diag(cov)]] * n, np.full(n, p), np.full(n, q), attrs={"step": 1.0, "radius": 1.0},
    )  # fmt: skip


def test_mahalanobis_matches_scipy_on_the_nearest_winding():
    rng = np.random.default_rng(3)
    theta, speed = rng.uniform(0, TWO_PI, 200), rng.uniform(0, 2, 200)
    mu = np.column_stack([rng.uniform(0, TWO_PI, 200), rng.uniform(0.2, 1.5, 200)])
    a = rng.normal(size=(200, 2, 2))
    cov = a @ a.transpose(0, 2, 1) + 0.05 * np.eye(2)
    got = mahalanobis(theta, speed, mu[:, None], cov[:, None])[:, 0]
    for i in range(200):
        shifts = theta[i] + TWO_PI * np.array([-1, 0, 1]) - mu[i, 0]
        d_theta = shifts[np.argmin(np.abs(shifts))]
        u = np.array([d_theta, speed[i] - mu[i, 1]])
        assert got[i] == pytest.approx(
            scipy_mahalanobis(u, np.zeros(2), np.linalg.inv(cov[i])), rel=1e-9
        )


def test_flow_cost_hand_values_nearest_location_and_empty_locations():
    flow_map = CliffMap.from_components(
        x=[0.0, 2.0, 4.0], y=[0.0, 0.0, 0.0],
        weights=[[0.7, 0.3], [1.0], []],
        means=[[[0.5, 1.0], [2.0, 0.5]], [[np.pi, 1.2]], []],
        covariances=[[np.diag([0.1, 0.04]), np.diag([0.2, 0.01])], [np.diag([0.3, 0.09])], []],
        motion_probability=[0.5, 0.2, 0.9], observation_ratio=[0.8, 1.0, 1.0],
    )  # fmt: skip
    theta, speed = 0.8, 1.1
    d0 = np.hypot(0.3 / np.sqrt(0.1), 0.1 / 0.2)
    d1 = np.hypot(1.2 / np.sqrt(0.2), 0.6 / 0.1)
    expected = 0.5 * 0.8 * (0.7 * d0 + 0.3 * d1)
    assert flow_map.flow_cost(0.4, 0.3, theta, speed) == pytest.approx(expected, rel=1e-12)
    capped = 0.5 * 0.8 * (0.7 * min(d0, 3.0) + 0.3 * 3.0)
    assert flow_map.flow_cost(0.4, 0.3, theta, speed, max_distance=3.0) == pytest.approx(capped)
    unweighted = 0.5 * 0.8 * (d0 + d1)
    got = flow_map.flow_cost(0.4, 0.3, theta, speed, use_mixing_factor=False)
    assert got == pytest.approx(unweighted)
    at_second = 0.2 * np.hypot((np.pi - 0.8) / np.sqrt(0.3), 0.1 / 0.3)
    assert flow_map.flow_cost(1.9, -0.2, theta, speed) == pytest.approx(at_second)
    costs = flow_map.flow_cost([4.1, np.nan], [0.0, 0.0], theta, speed)
    assert costs[0] == 0.0
    assert np.isnan(costs[1])


def test_moving_with_the_flow_is_cheapest_and_cost_grows_with_the_angle():
    flow_map = one_flow(1.0)
    angles = 1.0 + np.linspace(0, np.pi, 9)
    costs = flow_map.flow_cost(1.0, 1.0, angles, 1.0)
    assert costs[0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diff(costs) > 0)


@pytest.mark.parametrize("rotation", [0.0, 0.5, 2.0, 3.0, 4.5])
def test_wrapped_cost_is_invariant_to_rotating_flow_and_motion(rotation):
    """The wrapped cost depends only on the angle between motion and flow."""
    offsets = np.linspace(-3.0, 3.0, 25)
    base = one_flow(3.1).flow_cost(1.0, 1.0, 3.1 + offsets, 1.0)
    rotated_map = one_flow(float((3.1 + rotation) % TWO_PI))
    rotated = rotated_map.flow_cost(1.0, 1.0, 3.1 + rotation + offsets, 1.0)
    np.testing.assert_allclose(rotated, base, rtol=1e-9)


def test_unwrapped_cost_charges_a_motion_along_a_westward_flow_as_going_upstream():
    """Flow along -x (mean 3.1 rad); the motion at -3.1 rad is 0.083 rad off it.

    The wrapped cost sees that; the unwrapped (public C++) difference is 6.2
    rad, so it charges more for going *with* the flow slightly south of it
    than for going straight against it (heading 0).
    """
    flow_map = one_flow(3.1)
    with_flow, against = -3.1, 0.0
    wrapped = flow_map.flow_cost(1.0, 1.0, [with_flow, against], 1.0)
    unwrapped = flow_map.flow_cost(1.0, 1.0, [with_flow, against], 1.0, wrap=False)
    assert wrapped[0] == pytest.approx(0.4 * (TWO_PI - 6.2) / np.sqrt(0.1), rel=1e-9)
    assert wrapped[0] < 0.05 * wrapped[1]
    assert unwrapped[0] == pytest.approx(0.4 * 6.2 / np.sqrt(0.1), rel=1e-9)
    assert unwrapped[0] > unwrapped[1]  # the wrong ranking
    np.testing.assert_allclose(unwrapped[1], wrapped[1])  # away from the cut they agree


def test_path_cost_terms_against_brute_force():
    flow_map = one_flow(0.0)
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5]])
    cost = path_cost(flow_map, path, 1.2, resolution=0.5, weights=(2.0, 3.0, 0.5))
    np.testing.assert_allclose(cost.distance, [2.0, 1.5])
    # headings 0, 0, π/2: the second segment turns by π/2 over its 3 pieces, π/6 each
    np.testing.assert_allclose(cost.turning, [0.0, 3 * np.sin(np.pi / 12) ** 2], atol=1e-12)
    ends_1 = np.column_stack([np.arange(1, 5) * 0.5, np.zeros(4)])
    ends_2 = np.column_stack([np.full(3, 2.0), np.arange(1, 4) * 0.5])
    flow_1 = flow_map.flow_cost(ends_1[:, 0], ends_1[:, 1], 0.0, 1.2).sum()
    flow_2 = flow_map.flow_cost(ends_2[:, 0], ends_2[:, 1], np.pi / 2, 1.2).sum()
    np.testing.assert_allclose(cost.flow, [flow_1, flow_2])
    np.testing.assert_allclose(
        cost.total, 2.0 * cost.distance + 3.0 * cost.turning + 0.5 * cost.flow
    )


def test_path_against_the_flow_costs_more_than_along_it():
    flow_map = one_flow(0.0)
    along = path_cost(flow_map, [[0.0, 1.0], [2.0, 1.0]], 1.0).total
    against = path_cost(flow_map, [[2.0, 1.0], [0.0, 1.0]], 1.0).total
    assert along[0] < against[0]


def test_path_cost_refuses_bad_paths():
    with pytest.raises(ValueError, match="n >= 2"):
        path_cost(one_flow(0.0), [[0.0, 0.0]], 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        path_cost(one_flow(0.0), [[0.0, 0.0], [np.nan, 1.0]], 1.0)


def test_points_outside_every_cell_are_free_as_in_cliffmap_ros():
    """A CSV-like map (fitted locations only, no step) with an unobserved hole at (1, 1).

    cliffmap_ros looks a point up in its grid cell and charges nothing for an
    empty cell or beyond the grid; the nearest fitted location 1 m away, or
    the border of the map 100 m away, has nothing to say there.
    """
    full = one_flow(0.0)
    keep = ~((full.x == 1.0) & (full.y == 1.0))
    holed = CliffMap.from_components(
        full.x[keep], full.y[keep], [[1.0]] * 8, [[[0.0, 1.0]]] * 8,
        [[np.diag([0.1, 0.04])]] * 8, np.full(8, 0.5), np.full(8, 0.8),
    )  # fmt: skip
    against = np.pi
    inside = holed.flow_cost([0.4, 2.45, -0.5], [0.3, 1.9, 2.5], against, 1.0)
    np.testing.assert_allclose(inside, full.flow_cost(0.0, 0.0, against, 1.0))
    outside = holed.flow_cost(
        [1.0, 1.3, 100.0, 2.6, -0.6], [1.0, 0.8, 100.0, 0.0, 0.0], against, 1.0
    )
    np.testing.assert_array_equal(outside, 0.0)
    # the same on a grid map: its step is the cell
    assert full.flow_cost(2.49, 0.0, against, 1.0) > 0
    assert full.flow_cost(2.51, 0.0, against, 1.0) == 0.0
    beyond = path_cost(full, [[1.0, 1.0], [5.0, 1.0]], 1.0, resolution=0.5).flow
    assert beyond[0] == pytest.approx(3 * full.flow_cost(1.0, 1.0, 0.0, 1.0))  # 1.5, 2, 2.5


def test_a_singular_covariance_costs_the_cap_without_warnings():
    """The C++ code charges its threshold where |det Σ| < 1e-8; no NaN, no RuntimeWarning."""
    flat = CliffMap.from_components(
        [0.0, 1.0], [0.0, 0.0], [[0.6, 0.4], [1.0]], [[[0.5, 1.0], [2.0, 1.0]], [[0.5, 1.0]]],
        [[[[0.1, 0.1], [0.1, 0.1]], np.diag([0.1, 0.1])], [np.diag([0.1, 0.1])]],
        [0.5, 0.5], [1.0, 1.0], attrs={"step": 1.0},
    )  # fmt: skip
    d_good = np.hypot(1.5 / np.sqrt(0.1), 0.0)
    got = flat.flow_cost(0.0, 0.0, 0.5, 1.0, max_distance=4.0)
    assert got == pytest.approx(0.5 * (0.6 * 4.0 + 0.4 * min(d_good, 4.0)))
    assert flat.flow_cost(0.0, 0.0, 0.5, 1.0) == np.inf
    assert flat.flow_cost(1.0, 0.0, 0.5, 1.0) == 0.0
    assert mahalanobis(0.0, 0.0, [[0.0, 0.0]], [[[-1.0, 0.0], [0.0, 1.0]]])[0] == np.inf


def test_path_with_headings_turns_in_place_and_refuses_a_bad_resolution():
    flow_map = one_flow(0.0)
    cost = path_cost(flow_map, [[0.0, 1.0, 0.0], [1.0, 1.0, np.pi / 2]], 1.0, resolution=0.5)
    # two pieces, a quarter turn interpolated along the shortest arc: π/4 per piece
    assert cost.turning[0] == pytest.approx(2 * np.sin(np.pi / 8) ** 2)
    across = path_cost(flow_map, [[0.0, 1.0, 0.1], [1.0, 1.0, 2 * np.pi - 0.1]], 1.0, resolution=1)
    assert across.turning[0] == pytest.approx(np.sin(0.1) ** 2)  # 0.2 rad across 0, not 2π - 0.2
    with pytest.raises(ValueError, match="resolution must be positive"):
        path_cost(flow_map, [[0.0, 0.0], [1.0, 0.0]], 1.0, resolution=0.0)


def test_path_cost_on_a_map_read_from_csv(tmp_path):
    """A CSV map has neither step nor radius: the pieces are its location spacing long."""
    from cliffmap.io.maps.csv import read_csv, write_csv

    flow_map = one_flow(0.0)
    from_csv = read_csv(write_csv(flow_map, tmp_path / "map.csv"))
    assert "step" not in from_csv.dataset.attrs
    got = path_cost(from_csv, [[0.0, 1.0], [2.0, 0.0]], 1.0)
    # the CSV does not hold q̄ (column 11 is the observation share): unknown, taken as 1
    flow_map.dataset["observation_ratio"][:] = np.nan
    expected = path_cost(flow_map, [[0.0, 1.0], [2.0, 0.0]], 1.0)
    for name in ("distance", "turning", "flow"):
        np.testing.assert_allclose(getattr(got, name), getattr(expected, name))
