"""Map queries against brute force: nearest location, densities, samples, modes."""

from __future__ import annotations

import numpy as np
import pytest

from cliffmap import swgmm
from cliffmap.map import CliffMap

TWO_PI = 2 * np.pi


@pytest.fixture
def flow_map():
    """A 4 x 3 grid at 1 m; location 5 has no distribution."""
    rng = np.random.default_rng(8)
    gx, gy = np.meshgrid(np.arange(4.0), np.arange(3.0))
    weights, means, covs = [], [], []
    for i in range(12):
        if i == 5:
            weights.append([]), means.append([]), covs.append([])
            continue
        j = 1 + i % 3
        w = rng.dirichlet(np.ones(j))
        mu = np.column_stack([rng.uniform(0, TWO_PI, j), rng.uniform(0.3, 1.5, j)])
        c = np.array([[[0.1 + 0.2 * k, 0.01], [0.01, 0.04]] for k in range(j)])
        weights.append(w), means.append(mu), covs.append(c)
    q = np.linspace(0.2, 1.0, 12)
    return CliffMap.from_components(
        gx.ravel(), gy.ravel(), weights, means, covs, np.full(12, 0.5), q,
        attrs={"step": 1.0, "radius": 0.75, "grid_nx": 4, "grid_ny": 3},
    )  # fmt: skip


def test_nearest_location_matches_brute_force(flow_map):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-1, 4, 300), rng.uniform(-1, 3, 300)
    d = np.hypot(x[:, None] - flow_map.x[None, :], y[:, None] - flow_map.y[None, :])
    np.testing.assert_array_equal(flow_map.nearest(x, y), np.argmin(d, axis=1))


def test_nearest_logpdf_matches_brute_force_and_broadcasts(flow_map):
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 3, 50), rng.uniform(0, 2, 50)
    theta, speed = rng.uniform(0, TWO_PI, 50), rng.uniform(0, 2, 50)
    got = flow_map.logpdf(x, y, theta, speed)
    for i in range(50):
        loc = int(np.argmin(np.hypot(x[i] - flow_map.x, y[i] - flow_map.y)))
        w, mu, c = flow_map.mixture(loc)
        expected = swgmm.logpdf([[theta[i], speed[i]]], w, mu, c)[0] if w.size else np.nan
        np.testing.assert_allclose(got[i], expected)
    grid = flow_map.pdf(1.2, 0.9, np.linspace(0, TWO_PI, 7)[:, None], np.array([0.5, 1.0]))
    assert grid.shape == (7, 2)
    assert np.isnan(flow_map.logpdf(1.0, 1.0, 0.3, 1.0))  # location 5 has no mixture


@pytest.mark.slow
def test_kernel_logpdf_matches_brute_force(flow_map):
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 3, 20), rng.uniform(0, 2, 20)
    theta, speed = rng.uniform(0, TWO_PI, 20), rng.uniform(0, 2, 20)
    sigma = 0.8
    got = flow_map.logpdf(x, y, theta, speed, interpolation="kernel", bandwidth=sigma)
    q = flow_map.dataset["observation_ratio"].to_numpy()
    for i in range(20):
        num = den = 0.0
        for loc in range(flow_map.n_locations):
            w, mu, c = flow_map.mixture(loc)
            d = np.hypot(x[i] - flow_map.x[loc], y[i] - flow_map.y[loc])
            if w.size == 0 or d > 3 * sigma:
                continue
            k = q[loc] * np.exp(-0.5 * (d / sigma) ** 2)
            num += k * swgmm.pdf([[theta[i], speed[i]]], w, mu, c)[0]
            den += k
        np.testing.assert_allclose(np.exp(got[i]), num / den, rtol=1e-10)
    assert np.isnan(flow_map.logpdf(50.0, 50.0, 0.0, 1.0, interpolation="kernel"))


@pytest.mark.slow
def test_kernel_density_integrates_to_one(flow_map):
    theta = np.linspace(0, TWO_PI, 241)
    speed = np.linspace(0.0, 3.0, 241)
    tt, ss = np.meshgrid(theta, speed, indexing="ij")
    dens = flow_map.pdf(1.4, 0.6, tt, ss, interpolation="kernel")
    assert flow_map.pdf(1.4, 0.6, 1.0, -0.1, interpolation="kernel") == 0.0
    total = np.trapezoid(np.trapezoid(dens, speed, axis=1), theta)
    assert total == pytest.approx(1.0, abs=2e-3)


def test_sample_modes_and_dominant_flow(flow_map):
    X = flow_map.sample(2.1, 0.1, 500, random_state=4)
    assert X.shape == (500, 2)
    w, mu, c = flow_map.mixture(2)
    np.testing.assert_array_equal(X, swgmm.sample(500, w, mu, c, 4)[0])
    with pytest.raises(ValueError, match="no fitted distribution"):
        flow_map.sample(1.0, 1.0, 5)

    table = flow_map.modes(2.0, 0.0, min_weight=0.0)
    assert list(table["weight"]) == sorted(w, reverse=True)
    theta, speed, weight = flow_map.dominant_flow([2.0, 1.0], [0.0, 1.0])
    best = np.argmax(w)
    np.testing.assert_allclose([theta[0], speed[0], weight[0]], [mu[best, 0], mu[best, 1], w[best]])
    assert np.isnan(theta[1])
    assert np.isnan(weight[1])


def test_points_that_are_not_finite_give_nan(flow_map):
    x = np.array([1.0, np.nan, np.inf])
    assert list(flow_map.nearest(x, 0.0)) == [1, -1, -1]
    for interpolation in ("nearest", "kernel"):
        values = flow_map.logpdf(x, 0.0, 0.5, 1.0, interpolation=interpolation)
        assert np.isfinite(values[0])
        assert np.isnan(values[1:]).all()
    theta, _, _ = flow_map.dominant_flow(x, 0.0)
    assert np.isfinite(theta[0])
    assert np.isnan(theta[1:]).all()
    with pytest.raises(ValueError, match="not finite"):
        flow_map.sample(np.nan, 0.0, 3)
    with pytest.raises(ValueError, match="bandwidth"):
        flow_map.logpdf(1.0, 0.0, 0.5, 1.0, interpolation="kernel", bandwidth=0)
