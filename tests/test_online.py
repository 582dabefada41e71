"""Online updates (cliffmap.use.online): sufficient-statistics EM with decay, new components."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import cliffmap
import cliffmap.io.maps.csv
from cliffmap.errors import InputError
from cliffmap.fit import SWGMM
from cliffmap.swgmm import undirected
from cliffmap.use import online

TWO_PI = 2 * np.pi


def observations(rng, n, theta, speed, t0=0.0, sd_theta=0.2, sd_speed=0.1, extent=2.0):
    """``n`` moving observations of one flow, uniformly over [0, extent]², over 100 s."""
    return pd.DataFrame(
        {
            "time": t0 + np.sort(rng.uniform(0, 100, n)),
            "x": rng.uniform(0, extent, n),
            "y": rng.uniform(0, extent, n),
            "theta": rng.normal(theta, sd_theta, n) % TWO_PI,
            "speed": np.abs(rng.normal(speed, sd_speed, n)),
        }
    )


def build(frame, **kwargs):
    return cliffmap.build_map(frame, step=1.0, radius=1.0, period=1.0, **kwargs)


def heaviest(m, location):
    w, mu, cov = m.mixture(location)
    return w[0], mu[0], cov[0]


def test_objective_never_decreases(rng):
    two_flows = pd.concat(
        [observations(rng, 1500, 0.3, 1.0), observations(rng, 1500, 3.5, 0.6)], ignore_index=True
    )
    # F rises between removals: none here (no weight or mass floor)
    start = build(observations(rng, 800, 0.5, 1.1), method="paper", min_weight=0.0)
    result = online.update_details(start, two_flows, decay=0.7, tol=0.0, max_iter=30, min_count=0.0)
    history = np.asarray(result.objective)
    assert history.size == 31
    assert np.all(np.diff(history) >= -1e-9)
    assert history[-1] > history[0] + 0.05  # it did work: the new flow is learnt
    assert result.n_new_components > 0


def test_same_distribution_keeps_the_mixture(rng):
    # no pooling: each observation is one location's, so the masses are counts
    start = build(observations(rng, 3000, 6.1, 1.2), pool_radius=1.0)
    updated = online.update(start, observations(rng, 3000, 6.1, 1.2, t0=200))
    assert np.array_equal(updated.dataset["n_components"], start.dataset["n_components"])
    for location in range(start.n_locations):
        _w0, mu0, cov0 = start.mixture(location)
        _w1, mu1, cov1 = updated.mixture(location)
        assert np.abs(np.angle(np.exp(1j * (mu1[:, 0] - mu0[:, 0])))).max() < 0.03
        np.testing.assert_allclose(mu1[:, 1], mu0[:, 1], atol=0.02)
        np.testing.assert_allclose(cov1, cov0, rtol=0.2, atol=1e-3)
    # decay 1 counts every observation once: the masses add up to the moving counts
    mass = online.component_mass(updated).sum(axis=1)
    np.testing.assert_allclose(mass, updated.dataset["n_moving"], rtol=1e-9)


def test_a_pooled_map_adds_its_batch_at_the_pooling_weights(rng):
    start = build(observations(rng, 3000, 6.1, 1.2))
    assert start.dataset.attrs["pool_radius"] == 1.5
    batch = observations(rng, 2000, 6.1, 1.2, t0=200)
    updated = online.update(start, batch)
    added = online.component_mass(updated).sum(axis=1) - online.component_mass(start).sum(axis=1)
    grid = start.grid
    d = np.hypot(batch["x"].to_numpy()[:, None] - grid.x, batch["y"].to_numpy()[:, None] - grid.y)
    expected = np.where(d <= 1.0, 1.0, np.where(d <= 1.5, 0.5, 0.0)).sum(axis=0)
    np.testing.assert_allclose(added, expected, rtol=1e-9)
    # the counts are of the radius alone
    n_own = (d <= 1.0).sum(axis=0)
    np.testing.assert_array_equal(
        updated.dataset["n_moving"] - start.dataset["n_moving"], n_own
    )


@pytest.mark.slow
def test_decay_tracks_a_changed_flow(rng):
    m = build(observations(rng, 2000, 0.2, 1.0))
    held_out = observations(rng, 2000, 3.3, 1.5, t0=1e4)
    scores = []
    for k in range(4):
        m = online.update(m, observations(rng, 2000, 3.3, 1.5, t0=200 * (k + 1)), decay=0.3)
        scores.append(np.mean(m.logpdf(**held_out[["x", "y", "theta", "speed"]])))
    w, mu, _ = heaviest(m, 4)
    assert abs(mu[0] - 3.3) < 0.05
    assert abs(mu[1] - 1.5) < 0.02
    assert w > 0.95 * (1 - SWGMM().background)  # nearly all of the flows
    assert np.all(np.diff(scores) > 0)
    # without decay the old flow keeps its share: one old batch against four new ones
    kept = build(observations(rng, 2000, 0.2, 1.0))
    for k in range(4):
        kept = online.update(kept, observations(rng, 2000, 3.3, 1.5, t0=200 * (k + 1)))
    weights, means, covs = kept.mixture(4)
    old = (np.abs(np.angle(np.exp(1j * (means[:, 0] - 0.2)))) < 0.2) & ~undirected(covs)
    np.testing.assert_allclose(
        weights[old].sum() / weights[~undirected(covs)].sum(), 0.2, atol=0.03
    )


def test_update_from_an_empty_map_matches_a_batch_fit(rng):
    data = pd.concat(
        [observations(rng, 2000, 1.0, 1.0), observations(rng, 1000, 4.0, 0.5)], ignore_index=True
    )
    batch = build(data)
    empty = build(data.iloc[:50], min_observations=10**6)  # the same grid, no mixture
    assert int(empty.dataset["n_components"].max()) == 0
    fresh = online.update(empty, data, decay=0.0, min_observations=10)
    test = pd.concat(
        [observations(rng, 1000, 1.0, 1.0), observations(rng, 500, 4.0, 0.5)], ignore_index=True
    )
    cols = test[["x", "y", "theta", "speed"]]
    np.testing.assert_allclose(
        np.mean(fresh.logpdf(**cols)), np.mean(batch.logpdf(**cols)), atol=0.02
    )
    assert np.array_equal(fresh.dataset["n_components"], batch.dataset["n_components"])


def test_counts_and_durations_add_up(rng):
    a = observations(rng, 500, 0.2, 1.0)
    b = observations(rng, 700, 0.2, 1.0, t0=1000)
    b.loc[::7, "speed"] = 0.0  # standing still: observed, not moving
    first = build(a)
    both = online.update(first, b)
    separately = build(b)
    ds, d1, d2 = both.dataset, first.dataset, separately.dataset
    for name in ("n_observations", "n_moving", "observed_time", "motion_time"):
        np.testing.assert_allclose(ds[name], d1[name] + d2[name])
    assert ds.attrs["total_time"] == pytest.approx(d1.attrs["total_time"] + d2.attrs["total_time"])
    np.testing.assert_allclose(ds["motion_probability"], ds["motion_time"] / ds["observed_time"])
    np.testing.assert_allclose(
        ds["observation_ratio"], ds["observed_time"] / ds.attrs["total_time"]
    )
    # with decay, old durations weigh λ
    half = online.update(first, b, decay=0.5).dataset
    np.testing.assert_allclose(half["motion_time"], 0.5 * d1["motion_time"] + d2["motion_time"])


def test_locations_the_batch_misses_only_decay(rng):
    start = build(observations(rng, 2000, 0.2, 1.0))
    corner = observations(rng, 300, 2.0, 1.0, extent=0.4)  # none within 1 m of (2, 2)
    updated = online.update(start, corner, decay=0.5)
    far = 8
    assert (start.x[far], start.y[far]) == (2.0, 2.0)
    np.testing.assert_array_equal(updated.mixture(far)[1], start.mixture(far)[1])
    mass_before, mass_after = online.component_mass(start)[far], online.component_mass(updated)[far]
    np.testing.assert_allclose(mass_after[: mass_before.size], 0.5 * mass_before)
    assert updated.dataset["n_components"][0] > start.dataset["n_components"][0]


@pytest.mark.slow
def test_round_trip_keeps_the_statistics(rng, tmp_path):
    m = online.update(build(observations(rng, 500, 0.2, 1.0)), observations(rng, 500, 2.0, 1.0))
    back = cliffmap.load(m.save(tmp_path / "m.nc"))
    np.testing.assert_array_equal(online.component_mass(back), online.component_mass(m))
    again = online.update(back, observations(rng, 300, 2.0, 1.0))
    assert again.dataset.attrs["online_updates"] == 2


def test_bad_decay_is_a_user_error(rng):
    m = build(observations(rng, 200, 0.2, 1.0))
    with pytest.raises(InputError, match="decay"):
        online.update(m, observations(rng, 10, 0.2, 1.0), decay=1.5)


@pytest.mark.slow
def test_atc_next_hour_improves_and_reference_maps_update(data_dir):
    """Real data: folding hour 10 into an hour-9 map scores hour 11's people better."""
    root = data_dir / "atc-20121024-1hz"
    part = root / "split_data_random"

    def crop(frame):  # a busy 12 m x 8 m hall keeps the test short
        return frame[frame.x.between(18, 30) & frame.y.between(-20, -12)]

    hour9 = crop(cliffmap.read(part / "atc-1024-9_train.csv"))
    hour10 = crop(cliffmap.read(part / "atc-1024-10_train.csv"))
    test = crop(cliffmap.read(part / "atc-1024-11_test.csv"))
    test = test[test.speed > 0]
    # no weight floor: F then rises at every iteration (removals may lower it)
    start = cliffmap.build_map(hour9, 1.0, 1.0, bounds=(18, 30, -20, -12), min_weight=0.0)
    result = online.update_details(start, hour10, decay=0.5, min_count=0.0)
    assert np.all(np.diff(result.objective) >= -1e-9)
    cols = test[["x", "y", "theta", "speed"]]
    before, after = start.logpdf(**cols), result.map.logpdf(**cols)
    both = np.isfinite(before) & np.isfinite(after)
    assert both.sum() > 500
    assert np.mean(after[both]) > np.mean(before[both]) + 0.1
    # a foreign map (Zhu et al.'s online CSV: no moving count, no durations) can be updated
    reference = cliffmap.io.maps.csv.read_csv(
        root / "reference_cliffmaps_online" / "atc_1024_9_10.csv", layout="online", invalid="drop"
    )
    with pytest.raises(InputError, match="radius"):
        online.update(reference, hour10)
    assert np.isfinite(online.update(reference, hour10, radius=1.0).logpdf(**cols)).mean() > 0.9
