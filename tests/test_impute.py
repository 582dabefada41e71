"""Imputation (paper Sec. III-D): sparse sub-grids, Monte Carlo, Nadaraya–Watson, trust."""

from __future__ import annotations

import numpy as np
import pytest

from cliffmap.circular import angle_difference
from cliffmap.errors import InputError
from cliffmap.map import CliffMap
from cliffmap.use.impute import impute, sparse_map, trust_mc, trust_nw

COV = np.diag([0.01, 0.005])


def _map(points, thetas, p=0.5, step=1.0):
    """Locations at ``points``, one flow each (θ, 1 m/s)."""
    x, y = np.asarray(points, dtype=float).T
    return CliffMap.from_components(
        x, y, [[1.0]] * len(x), [[[t, 1.0]] for t in thetas], [[COV]] * len(x),
        np.full(len(x), p), np.ones(len(x)), attrs={"step": step, "radius": 0.5},
    )  # fmt: skip


def test_sparse_map_keeps_the_sub_grid():
    dense = _map([(x, y) for y in np.arange(0, 3, 0.5) for x in np.arange(0, 4, 0.5)], [0.0] * 48,
                 step=0.5)  # fmt: skip
    dense.dataset.attrs.update(grid_nx=8, grid_ny=6)
    sparse = sparse_map(dense, 1.0)
    assert sparse.grid_shape == (3, 4)
    np.testing.assert_allclose(np.unique(sparse.x), [0, 1, 2, 3])
    np.testing.assert_allclose(np.unique(sparse.y), [0, 1, 2])
    assert sparse.dataset.attrs["dense_step"] == 0.5
    with pytest.raises(InputError, match="whole multiple"):
        sparse_map(dense, 0.75)


def test_trust_factors():
    np.testing.assert_allclose(trust_mc(np.array([0.0, 1.0, 3.0])), 3 / 7)
    np.testing.assert_allclose(trust_nw(np.array([0.5, 1.0, 10.0]), sigma=1.0), 2 / 3.5)
    assert trust_nw(np.array([10.0]), sigma=1.0) == 0.0


def test_monte_carlo_keeps_two_flows_that_nadaraya_watson_averages():
    """Sec. III-D: MC preserves multimodality; NW smooths it into the mean direction.

    (Sources always moving, p̄ = 1, as wind: with p̄ < 1 the NW rounds where one source is
    empty give that other source's velocity alone.)
    """
    sparse = _map([(0, 0), (2, 0)], [0.2, 1.4], p=1.0)
    mc = impute(sparse, "mc", kernel=1.0, step=1.0, n_samples=800, random_state=1)
    nw = impute(sparse, "nw", kernel=1.0, step=1.0, n_samples=800, random_state=1)
    middle = int(np.flatnonzero((mc.x == 1) & (mc.y == 0))[0])
    w, mu, _ = mc.mixture(middle)
    big = np.sort(mu[w > 0.2, 0])
    np.testing.assert_allclose(big, [0.2, 1.4], atol=0.05)
    w, mu, _ = nw.mixture(middle)
    assert w[0] > 0.8
    assert abs(angle_difference(mu[np.argmax(w), 0], 0.8)) < 0.1  # the mean direction
    assert mu[np.argmax(w), 1] == pytest.approx(1.0, abs=0.05)


def test_imputed_maps_keep_measured_locations_and_report_trust():
    sparse = _map([(0, 0), (4, 0), (0, 4), (4, 4)], [0.5, 0.5, 0.5, 0.5], p=0.3, step=4.0)
    dense = impute(sparse, "mc", kernel=2.0, step=1.0, n_samples=200, random_state=0)
    assert dense.grid_shape == (5, 5)
    ds = dense.dataset
    corner = int(np.flatnonzero((dense.x == 0) & (dense.y == 0))[0])
    assert ds["trust"][corner] == 1.0
    for _name in ("weight", "mean_theta", "covariance"):
        np.testing.assert_array_equal(dense.mixture(corner)[0], sparse.mixture(0)[0])
    trust = ds["trust"].to_numpy().reshape(5, 5)
    assert trust[2, 2] < trust[0, 1] < 1.0  # farther from measurements, less trust
    p = ds["motion_probability"].to_numpy()
    np.testing.assert_allclose(p, 0.3, atol=0.06)  # empty draws as often as the sources
    assert np.isnan(ds["observation_ratio"].to_numpy()[trust.ravel() < 1]).all()
    assert ds.attrs["imputation"] == "mc"
    assert ds.attrs["kernel"] == 2.0


@pytest.mark.slow
def test_imputation_does_not_depend_on_jobs():
    sparse = _map([(0, 0), (2, 0), (0, 2), (2, 2)], [0.2, 1.4, 3.0, 5.0])
    one = impute(sparse, "mc", kernel=1.0, step=0.5, n_samples=150, jobs=1)
    two = impute(sparse, "mc", kernel=1.0, step=0.5, n_samples=150, jobs=2)
    assert one.equals(two)


def test_bad_arguments():
    sparse = _map([(0, 0), (2, 0)], [0.2, 1.4])
    with pytest.raises(InputError, match="imputer"):
        impute(sparse, "magic")
    with pytest.raises(InputError, match="kernel"):
        impute(sparse, "mc", kernel=0)


def test_targets_far_from_any_motion_and_rare_motion():
    """p̄ ≈ 0.001 (Edinburgh) and targets 30 kernels away from any moving source."""
    sparse = _map([(0, 0), (8, 0)], [0.2, 1.4], p=0.001, step=8.0)
    sparse.dataset["motion_probability"][1] = 0.0  # observed, never moving
    for method in ("mc", "nw"):
        dense = impute(sparse, method, kernel=0.25, step=1.0, n_samples=100, random_state=2)
        ds = dense.dataset
        near = int(np.flatnonzero(dense.x == 1)[0])
        far = int(np.flatnonzero(dense.x == 7)[0])
        assert ds["n_components"][near] > 0  # rare motion is still modelled where it happens
        assert ds["motion_probability"][near] < 0.01
        assert ds["motion_probability"][far] < 1e-6
        assert np.isfinite(ds["trust"]).all()


@pytest.mark.slow
def test_a_damaged_checkpoint_tile_is_fitted_again(tmp_path, rng):
    import pandas as pd

    from cliffmap import build_map
    from conftest import flow

    X = np.vstack([flow(rng, 3000, 0.5, 1.0), flow(rng, 3000, 3.5, 1.0)])
    obs = pd.DataFrame(
        {
            "time": np.arange(6000.0),
            "x": rng.uniform(0, 8, 6000),
            "y": rng.uniform(0, 4, 6000),
            "theta": X[:, 0],
            "speed": X[:, 1],
        }
    )
    obs.attrs.update(sensor="fixed", period=1.0)
    fresh = build_map(obs, step=0.5, radius=0.5, checkpoint=tmp_path / "ck")
    tiles = sorted((tmp_path / "ck").glob("tile-*.npz"))
    tiles[0].write_bytes(tiles[0].read_bytes()[:300])
    tiles[1].write_bytes(b"")
    again = build_map(obs, step=0.5, radius=0.5, checkpoint=tmp_path / "ck", resume=True)
    assert again.equals(fresh)
