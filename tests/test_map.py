"""Building maps, the map file, and the paper's toy examples at map level (Figs. 3–4)."""

from __future__ import annotations

import h5netcdf
import numpy as np
import pandas as pd
import pytest

from cliffmap.build.driver import build_map
from cliffmap.circular import angle_difference
from cliffmap.errors import InputError, MapFormatError
from cliffmap.io.maps.netcdf import FORMAT_VERSION, load, write_netcdf
from cliffmap.map import CliffMap
from cliffmap.observations import velocities_from_tracks
from cliffmap.swgmm import undirected

TWO_PI = 2 * np.pi


def _track(rng, start, direction, speed, n=200, rate=10.0, noise=0.01, track_id=0):
    t = np.arange(n) / rate
    pos = np.asarray(start) + np.outer(t, speed * np.array([np.cos(direction), np.sin(direction)]))
    pos += rng.normal(0, noise, pos.shape)
    return pd.DataFrame({"track_id": track_id, "time": t, "x": pos[:, 0], "y": pos[:, 1]})


def _observations(tracks):
    frame = pd.concat(tracks, ignore_index=True)
    frame.index = pd.RangeIndex(1, len(frame) + 1, name="row")
    obs = velocities_from_tracks(frame)
    obs.attrs.update(sensor="fixed", period=0.1)
    return obs


def _crossing(rng, people=20):
    """Many walkers along two crossing lines through (5, 5)."""
    tracks = []
    for k in range(people):
        tracks.append(_track(rng, (0, 0), np.pi / 4, 1.0, n=150, track_id=2 * k))
        tracks.append(_track(rng, (10, 0), 3 * np.pi / 4, 1.0, n=150, track_id=2 * k + 1))
    return _observations(tracks)


def test_two_crossing_tracks_give_two_modes_where_they_cross(rng):
    """Paper Fig. 3: at the crossing, two modes in the two directions; elsewhere one."""
    m = build_map(_crossing(rng), step=1.0, radius=0.75, bounds=(0, 10, 0, 10))
    ds = m.dataset
    centre = int(np.flatnonzero((m.x == 5) & (m.y == 5))[0])
    weights, means, _ = m.mixture(centre)
    big = means[weights > 0.2]
    assert len(big) == 2
    np.testing.assert_allclose(np.sort(big[:, 0]), [np.pi / 4, 3 * np.pi / 4], atol=0.05)
    np.testing.assert_allclose(big[:, 1], 1.0, atol=0.05)
    on_one_line = int(np.flatnonzero((m.x == 2) & (m.y == 2))[0])
    weights, means, _ = m.mixture(on_one_line)
    assert means[weights > 0.2].shape[0] == 1
    assert abs(angle_difference(means[np.argmax(weights), 0], np.pi / 4)) < 0.05
    off = int(np.flatnonzero((m.x == 5) & (m.y == 9))[0])
    assert ds["n_components"][off] == 0
    assert ds["motion_probability"][off] == 0


def test_two_speeds_along_one_line(rng):
    """Paper Fig. 4: one line, walkers at 0.6 and 1.6 m/s: two modes by speed."""
    tracks = [_track(rng, (0, 5), 0.0, 0.6, n=300, track_id=k) for k in range(10)]
    tracks += [_track(rng, (0, 5), 0.0, 1.6, n=120, track_id=100 + k) for k in range(10)]
    m = build_map(_observations(tracks), step=1.0, radius=0.5, bounds=(0, 10, 4, 6))
    middle = int(np.flatnonzero((m.x == 5) & (m.y == 5))[0])
    _, means, covariances = m.mixture(middle)
    assert undirected(covariances).tolist() == [False, False, True, True]  # two flows, background
    np.testing.assert_allclose(np.sort(means[:2, 1]), [0.6, 1.6], atol=0.05)
    np.testing.assert_allclose(angle_difference(means[:2, 0], 0.0), 0.0, atol=0.05)


@pytest.mark.slow
def test_map_is_identical_for_any_number_of_jobs(rng):
    obs = _crossing(rng, people=6)
    one = build_map(obs, step=1.0, radius=0.75, jobs=1)
    two = build_map(obs, step=1.0, radius=0.75, jobs=2)
    assert one.equals(two)


def test_locations_without_enough_observations_keep_counts_but_no_mixture(rng):
    obs = _crossing(rng, people=2)
    m = build_map(obs, step=1.0, radius=0.75, min_observations=50)
    ds = m.dataset
    low = (ds["n_moving"] < 50).to_numpy()
    assert low.any()
    assert (ds["n_components"].to_numpy()[low] == 0).all()
    assert (ds["motion_probability"].to_numpy()[low & (ds["n_moving"].to_numpy() > 0)] > 0).all()


def test_no_observation_in_bounds_is_a_user_error(rng):
    with pytest.raises(InputError, match="radius of any map location"):
        build_map(_crossing(rng, people=1), bounds=(100, 110, 100, 110))


# ------------------------------------------------------------------ the file
def test_netcdf_round_trip_is_exact(rng, tmp_path):
    m = build_map(_crossing(rng, people=4), step=1.0, radius=0.75)
    path = m.save(tmp_path / "map.nc")
    loaded = load(path)
    assert loaded.equals(m)
    for name in ("weight", "mean_theta", "mean_speed", "covariance", "motion_probability"):
        np.testing.assert_array_equal(loaded.dataset[name].to_numpy(), m.dataset[name].to_numpy())
    assert loaded.dataset.attrs["format_version"] == FORMAT_VERSION


def test_save_replaces_atomically_and_leaves_no_temporary(rng, tmp_path, monkeypatch):
    m = build_map(_crossing(rng, people=2), step=1.0, radius=0.75)
    target = tmp_path / "map.nc"
    target.write_bytes(b"previous map")

    create = h5netcdf.Group.create_variable
    written = []

    def broken(self, *args, **kwargs):  # HDF5 fails after the first variable is written
        if written:
            raise RuntimeError("disk full")
        written.append(create(self, *args, **kwargs))
        return written[-1]

    monkeypatch.setattr(h5netcdf.Group, "create_variable", broken)
    with pytest.raises(InputError, match="map.nc: cannot write the file .*disk full"):
        m.save(target)
    assert target.read_bytes() == b"previous map"
    assert [p.name for p in tmp_path.iterdir()] == ["map.nc"]


def test_load_refuses_future_versions_and_corrupt_files(tmp_path):
    m = CliffMap.from_components(
        [0.0], [0.0], [[1.0]], [[[0.1, 1.0]]], [[np.eye(2) * 0.1]], [0.5], [1.0]
    )
    m.dataset.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(MapFormatError, match=r"not written.*newer"):
        m.save(tmp_path / "future.nc")  # save writes only what load reads
    write_netcdf(m.dataset, tmp_path / "future.nc")  # a file of a later release
    with pytest.raises(MapFormatError, match="newer"):
        load(tmp_path / "future.nc")
    m.dataset.attrs["format_version"] = FORMAT_VERSION
    good = m.save(tmp_path / "good.nc")
    (tmp_path / "truncated.nc").write_bytes(good.read_bytes()[:500])
    with pytest.raises(MapFormatError, match=r"truncated\.nc"):
        load(tmp_path / "truncated.nc")
    (tmp_path / "text.nc").write_text("not a map")
    with pytest.raises(MapFormatError):
        load(tmp_path / "text.nc")
    with pytest.raises(MapFormatError, match="no such"):
        load(tmp_path / "missing.nc")


def test_maps_at_stations_use_their_dwell_time(rng):
    """Two anemometer stops: 40 s (30 s of wind) and 20 s (all wind), at 1 Hz."""
    t = np.r_[np.arange(40.0), 100 + np.arange(20.0)]
    speed = np.r_[np.where(np.arange(40) < 30, 0.5, 0.0), np.full(20, 0.3)]
    obs = pd.DataFrame(
        {
            "time": t,
            "x": np.r_[np.zeros(40), np.full(20, 3.0)] + rng.normal(0, 0.01, 60),
            "y": np.zeros(60),
            "theta": rng.normal(1.0, 0.2, 60) % TWO_PI,
            "speed": speed * (1 + rng.normal(0, 0.05, 60)),
            "station_id": np.r_[np.ones(40, int), np.full(20, 2)],
        }
    )
    obs.attrs.update(sensor="stations", period=1.0)
    m = build_map(obs, radius=0.2, locations="stations")
    ds = m.dataset
    np.testing.assert_allclose(m.x, [0.0, 3.0], atol=0.01)
    np.testing.assert_allclose(ds["observed_time"], [40.0, 20.0])
    np.testing.assert_allclose(ds["motion_probability"], [0.75, 1.0])
    np.testing.assert_allclose(ds["observation_ratio"], [1.0, 0.5])
    assert (ds["n_components"] > 0).all()


# ------------------------------------------------------------------ parts of a map
def _grid_map(rng):
    """A built 11 x 11 grid map of the crossing (step 1 m)."""
    return build_map(_crossing(rng, people=4), step=1.0, radius=0.75, bounds=(0, 10, 0, 10))


def test_a_sliced_map_round_trips_through_save_and_load(rng, tmp_path):
    """Issue 11: `isel(location=slice(0, 5))` kept the 11 x 11 grid; load refused the file."""
    m = _grid_map(rng)
    assert m.grid_shape == (11, 11)
    part = m.isel(location=slice(0, 5))
    assert part.n_locations == 5
    assert part.grid_shape == (1, 5)  # five nodes of the first row are a 5 x 1 grid
    assert part.step == 1.0
    back = load(part.save(tmp_path / "part.nc"))
    assert back.equals(part)
    scattered = m.isel(location=[0, 7, 40, 120])
    assert scattered.grid_shape is None  # explicit locations, still a step apart
    assert scattered.step == 1.0
    assert load(scattered.save(tmp_path / "scattered.nc")).equals(scattered)
    np.testing.assert_array_equal(scattered.x, m.x[[0, 7, 40, 120]])
    assert m.grid_shape == (11, 11)  # the original map is untouched
    one = m.isel(location=60)
    assert one.n_locations == 1
    assert (one.x[0], one.y[0]) == (m.x[60], m.y[60])


def test_sel_on_x_and_y_gives_the_rectangle_as_a_grid(rng, tmp_path):
    m = _grid_map(rng)
    part = m.sel(x=slice(2, 4), y=slice(5, None))
    assert part.grid_shape == (6, 3)
    assert set(part.x) == {2.0, 3.0, 4.0}
    assert part.y.min() == 5.0
    inside = (m.x >= 2) & (m.x <= 4) & (m.y >= 5)
    np.testing.assert_array_equal(
        part.dataset["weight"].to_numpy(), m.dataset["weight"].to_numpy()[inside]
    )
    back = load(part.save(tmp_path / "rect.nc"))
    assert back.equals(part)
    # the grid's fast association on the part is the same as the tree on its points
    centre = int(np.flatnonzero((part.x == 3) & (part.y == 5))[0])
    np.testing.assert_array_equal(part.mixture(centre)[0], m.mixture(int(np.flatnonzero(
        (m.x == 3) & (m.y == 5))[0]))[0])  # fmt: skip
    column = m.sel(x=5.0)
    assert column.grid_shape == (11, 1)
    points = m.sel(x=[1.0, 3.0], y=[0.0])
    assert points.n_locations == 2
    assert points.grid_shape is None  # 1 and 3 are two steps apart: not a grid of step 1
    with pytest.raises(InputError, match="no location"):
        m.sel(x=slice(20, 30))
    with pytest.raises(InputError, match="no step"):
        m.sel(x=slice(0, 5, 2))


def test_save_writes_only_what_load_reads(rng, tmp_path):
    """The dataset sliced by hand keeps the whole grid's attributes: save refuses it."""
    m = _grid_map(rng)
    target = tmp_path / "bad.nc"
    with pytest.raises(MapFormatError, match=r"not written.*11 x 11 grid does not hold 5"):
        CliffMap(m.dataset.isel(location=slice(0, 5))).save(target)
    assert not target.exists()
    reordered = CliffMap(m.dataset.isel(location=slice(None, None, -1)))
    with pytest.raises(MapFormatError, match="not the 11 x 11 grid of step 1 m"):
        reordered.save(target)
    write_netcdf(reordered.dataset, target)
    with pytest.raises(MapFormatError, match="not the 11 x 11 grid"):
        load(target)  # the same check on the way in


def test_step_and_grid_are_read_in_one_place(rng):
    m = _grid_map(rng)
    assert m.step == 1.0
    assert m.grid.step == 1.0
    assert m.grid.shape == m.grid_shape == (11, 11)
    stations = CliffMap.from_components(
        [0.0, 3.0], [0.0, 0.0], [[1.0], [1.0]], [[[0.1, 1.0]], [[0.2, 1.0]]],
        [[np.eye(2) * 0.1]] * 2, [0.5, 0.5], [1.0, 1.0], attrs={"step": float("nan")},
    )  # fmt: skip
    assert stations.step is None
    assert stations.grid_shape is None
    from cliffmap.use.cost import cell_size

    assert cell_size(stations) == 3.0  # the spacing of the locations, not the NaN step


@pytest.mark.parametrize(
    "damage",
    [
        lambda c: c.__setitem__((0, 0), -0.1),  # negative variance
        lambda c: c.__setitem__((0, 1), 5.0) or c.__setitem__((1, 0), 5.0),  # not positive definite
        lambda c: c.__setitem__((1, 1), np.nan),
        lambda c: c.__setitem__((0, 1), c[0, 1] + 0.5),  # not symmetric
    ],
    ids=["negative", "indefinite", "nan", "asymmetric"],
)
def test_a_map_whose_covariance_is_not_a_density_is_refused_or_dropped(rng, tmp_path, damage):
    """Issue 13 point 4: load refuses it, naming where; invalid='drop' leaves it out, saying so."""
    m = build_map(_crossing(rng, people=20), step=1.0, radius=0.75)
    ds = m.dataset.copy(deep=True)
    fitted = np.flatnonzero(ds["n_components"].to_numpy() > 0)
    at = int(fitted[np.argmax(ds["n_components"].to_numpy()[fitted])])
    cov = ds["covariance"].values
    damage(cov[at, 0])
    path = write_netcdf(ds, tmp_path / "bad.nc")
    with pytest.raises(MapFormatError, match=f"not a density .*location {at}, component 0"):
        load(path)
    with pytest.warns(UserWarning, match="left out 1 component"):
        kept = load(path, invalid="drop")
    n_before = int(ds["n_components"][at])
    assert int(kept.dataset["n_components"][at]) == n_before - 1
    w, mu, _ = kept.mixture(at)
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(mu, m.mixture(at)[1][1:])  # the others, in their order
    assert np.all(np.isfinite(kept.pdf(5.0, 5.0, np.array([0.8]), np.array([1.0]))))
    assert kept.dataset.attrs["dropped_components"] == 1


def test_mixing_factors_that_do_not_sum_to_one_are_refused(rng, tmp_path):
    m = build_map(_crossing(rng, people=4), step=1.0, radius=0.75)
    ds = m.dataset.copy(deep=True)
    at = int(np.flatnonzero(ds["n_components"].to_numpy() > 0)[0])
    ds["weight"].values[at, 0] += 0.3
    with pytest.raises(MapFormatError, match=f"mixing factors of location {at} sum to 1.3"):
        load(write_netcdf(ds, tmp_path / "bad.nc"))
