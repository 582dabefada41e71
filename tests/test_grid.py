"""Discretisation (Fig. 2) and the motion probability / observation ratio (eqs. 6–7)."""

from __future__ import annotations

import numpy as np
import pytest

from cliffmap.errors import InputError
from cliffmap.grid import Grid, associate, associate_pooled, motion_times


def test_regular_grid_layout():
    grid = Grid.regular((0, 2, 10, 11), 0.5)
    assert grid.shape == (3, 5)
    assert len(grid) == 15
    np.testing.assert_allclose(grid.x[:5], [0, 0.5, 1, 1.5, 2])
    np.testing.assert_allclose(grid.y[::5], [10, 10.5, 11])


def test_grid_refuses_bad_step_and_bounds():
    with pytest.raises(InputError, match="step"):
        Grid.regular((0, 1, 0, 1), 0)
    with pytest.raises(InputError, match="bounds"):
        Grid.regular((1, 0, 0, 1), 0.5)


def _brute_force(grid, x, y, radius):
    d = np.hypot(grid.x[:, None] - x[None, :], grid.y[:, None] - y[None, :])
    loc, obs = np.nonzero(d <= radius)
    return loc, obs


@pytest.mark.parametrize("radius", [0.2, 0.5, 0.75, 1.3])
def test_association_matches_brute_force(rng, radius):
    grid = Grid.regular((0, 5, 0, 4), 0.5)
    x, y = rng.uniform(-1, 6, 3000), rng.uniform(-1, 5, 3000)
    loc, obs = associate(grid, x, y, radius)
    b_loc, b_obs = _brute_force(grid, x, y, radius)
    np.testing.assert_array_equal(loc, b_loc)
    np.testing.assert_array_equal(obs, b_obs)
    # arbitrary locations go through the k-d tree and agree as well
    points = Grid.points(grid.x, grid.y)
    p_loc, p_obs = associate(points, x, y, radius)
    np.testing.assert_array_equal(p_loc, b_loc)
    np.testing.assert_array_equal(p_obs, b_obs)


@pytest.mark.parametrize("grid", [Grid.regular((0, 5, 0, 4), 0.5), Grid.points([0.3, 2.2], [1, 3])])
def test_pooled_association_holds_the_plain_one_as_its_own_pairs(rng, grid):
    x, y = rng.uniform(-1, 6, 3000), rng.uniform(-1, 5, 3000)
    loc, obs, own = associate_pooled(grid, x, y, 0.5, pool_radius=0.75)
    np.testing.assert_array_equal(
        np.column_stack([loc, obs]), np.column_stack(_brute_force(grid, x, y, 0.75))
    )
    near = associate(grid, x, y, 0.5)
    np.testing.assert_array_equal(loc[own], near[0])
    np.testing.assert_array_equal(obs[own], near[1])
    # no pooling: every pair is its own
    loc, obs, own = associate_pooled(grid, x, y, 0.5, pool_radius=0.5)
    assert own.all() and np.array_equal(loc, near[0])
    with pytest.raises(InputError, match="pool radius"):
        associate_pooled(grid, x, y, 0.5, pool_radius=float("nan"))


def test_an_observation_belongs_to_every_location_within_the_radius():
    """Fig. 2: with radius > step/2 an observation is shared by neighbours."""
    grid = Grid.regular((0, 2, 0, 2), 1.0)
    loc, _obs = associate(grid, np.array([0.5]), np.array([0.5]), 0.75)
    assert sorted(loc) == [0, 1, 3, 4]
    loc, _ = associate(grid, np.array([0.5]), np.array([0.5]), 0.5)
    assert loc.size == 0  # the nearest nodes are 0.707 m away


def test_motion_probability_for_a_fixed_sensor():
    """A camera watching 100 s at 1 Hz; motion seen at location 0 in 10 distinct seconds."""
    time = np.r_[np.arange(10.0), np.arange(10.0) + 0.2, [50.0]]  # two people, same 10 s
    loc = np.r_[np.zeros(20, int), [1]]
    moving = np.r_[np.ones(20, bool), [False]]
    times = motion_times(loc, time, moving, 3, period=1.0, sensor="fixed", span=(0.0, 99.5))
    assert times.total == 100.0
    np.testing.assert_allclose(times.observed, 100.0)
    np.testing.assert_allclose(times.moving, [10.0, 0.0, 0.0])
    np.testing.assert_allclose(times.motion_probability, [0.1, 0.0, 0.0])
    np.testing.assert_allclose(times.observation_ratio, 1.0)


def test_motion_probability_for_stations():
    """Way-points: location 0 measured 120 s (90 s of wind), location 1 measured 60 s."""
    t0 = np.arange(120.0)
    t1 = 500 + np.arange(60.0)
    time = np.r_[t0, t1]
    loc = np.r_[np.zeros(120, int), np.ones(60, int)]
    moving = np.r_[np.arange(120) < 90, np.ones(60, bool)]
    times = motion_times(loc, time, moving, 3, period=1.0, sensor="stations")
    np.testing.assert_allclose(times.observed, [120, 60, 0])
    np.testing.assert_allclose(times.motion_probability, [0.75, 1.0, 0.0])
    np.testing.assert_allclose(times.observation_ratio, [1.0, 0.5, 0.0])


def test_motion_times_refuse_unknown_sensor():
    with pytest.raises(InputError, match="sensor"):
        motion_times(np.zeros(1, int), np.zeros(1), np.ones(1, bool), 1, period=1, sensor="x")
