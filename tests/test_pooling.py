"""Pooling: a location's fit also takes its neighbours' observations at half weight."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import xarray as xr

import cliffmap
from cliffmap.build.driver import plan_for
from cliffmap.build.tiles import discretise
from cliffmap.errors import InputError
from cliffmap.fit import SWGMM
from cliffmap.grid import POOL_REACH, POOL_WEIGHT
from cliffmap.observations import validate
from cliffmap.use import online
from cliffmap.swgmm import undirected


def ring(rng, n, low, high, theta, t0=0.0):
    """``n`` moving observations of heading ``theta`` uniformly over the ring low < d < high."""
    d = np.sqrt(rng.uniform(low**2, high**2, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return pd.DataFrame(
        {
            "time": t0 + np.arange(n) * 0.1,
            "x": d * np.cos(a),
            "y": d * np.sin(a),
            "theta": rng.normal(theta, 0.15, n) % (2 * np.pi),
            "speed": np.abs(rng.normal(1.0, 0.1, n)),
        }
    )


def one_location(frame, **kwargs):
    return cliffmap.build_map(frame, radius=1.0, locations=np.zeros((1, 2)), period=0.1, **kwargs)


def flows(m):
    w, mu, cov = m.mixture(0)
    return w[~undirected(cov)], mu[~undirected(cov)]


def test_the_neighbours_flow_joins_at_the_pooling_weight(rng):
    frame = pd.concat([ring(rng, 600, 0.0, 1.0, 0.0), ring(rng, 600, 1.0, 1.5, 2.0, 100)])
    pooled, alone = one_location(frame), one_location(frame, pool_radius=1.0)
    w, mu = flows(pooled)
    near_two = np.abs(np.angle(np.exp(1j * (mu[:, 0] - 2.0)))) < 0.2
    # 600 own at weight 1, 600 pooled at 1/2: a third of the flows' mass
    assert w[near_two].sum() / w.sum() == pytest.approx(1 / 3, abs=0.03)
    w, mu = flows(alone)
    assert not (np.abs(np.angle(np.exp(1j * (mu[:, 0] - 2.0)))) < 0.5).any()
    # counts, T_o, T_m, p̄ and q̄ are of the radius alone
    for name in ("n_observations", "n_moving", "observed_time", "motion_time"):
        np.testing.assert_array_equal(pooled.dataset[name], alone.dataset[name])
    assert int(pooled.dataset["n_moving"][0]) == 600
    assert pooled.dataset.attrs["pool_radius"] == POOL_REACH * 1.0
    assert pooled.dataset.attrs["pool_weight"] == POOL_WEIGHT


def test_the_papers_procedure_does_not_pool(rng):
    frame = pd.concat([ring(rng, 300, 0.0, 1.0, 0.0), ring(rng, 300, 1.0, 1.5, 2.0, 100)])
    paper = one_location(frame, method="paper")
    assert paper.dataset.attrs["pool_radius"] == 1.0
    same = one_location(frame, method="paper", pool_radius=1.0)
    np.testing.assert_array_equal(paper.dataset["weight"], same.dataset["weight"])


def test_a_pooling_radius_below_the_radius_is_refused(rng):
    with pytest.raises(InputError, match="pool_radius must be at least the radius"):
        one_location(ring(rng, 50, 0.0, 1.0, 0.0), pool_radius=0.5)


def test_the_map_file_records_the_pooling(rng, tmp_path):
    m = one_location(ring(rng, 200, 0.0, 1.5, 1.0))
    m.save(tmp_path / "m.nc")
    assert cliffmap.load(tmp_path / "m.nc").dataset.attrs["pool_radius"] == 1.5
    with xr.open_dataset(tmp_path / "m.nc") as raw:  # as a netCDF reader sees it
        assert raw.attrs["pool_radius_units"] == "m"


def test_swgmm_fit_on_a_locations_pooled_sample_is_the_builds_fit(rng):
    frame = pd.concat([ring(rng, 400, 0.0, 1.0, 0.0), ring(rng, 400, 1.0, 1.5, 2.0, 100)])
    frame["track_id"] = np.arange(len(frame)) // 20
    built = one_location(frame)
    plan = plan_for(validate(frame), step=1.0, radius=1.0, locations=np.zeros((1, 2)), period=0.1)
    tile = discretise(plan, validate(frame))
    model = SWGMM().fit(tile.samples[0], groups=tile.groups[0], sample_weight=tile.weights[0])
    w, mu, cov = built.mixture(0)
    np.testing.assert_array_equal(model.weights_, w)
    np.testing.assert_array_equal(model.means_, mu)
    np.testing.assert_array_equal(model.covariances_, cov)


def test_an_update_gives_no_empty_location_components_from_pooled_observations_alone(rng):
    frame = ring(rng, 400, 0.0, 1.0, 0.0)
    two = np.array([[0.0, 0.0], [10.0, 0.0]])
    start = cliffmap.build_map(frame, radius=1.0, locations=two, period=0.1)
    assert start.dataset["n_components"].to_numpy()[1] == 0
    far = ring(rng, 400, 1.0, 1.5, 2.0, 100).assign(x=lambda f: f["x"] + 10.0)
    pooled_only = online.update(start, far)
    assert pooled_only.dataset["n_components"].to_numpy()[1] == 0  # as the build: no own data
    near = ring(rng, 400, 0.0, 1.0, 2.0, 100).assign(x=lambda f: f["x"] + 10.0)
    assert online.update(start, near).dataset["n_components"].to_numpy()[1] > 0
