"""The pictures (issue 12 point 11): arrow scale from the data, keys, colour ranges, θ ticks."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.quiver import Quiver, QuiverKey

from cliffmap.grid import Grid
from cliffmap.map import CliffMap
from cliffmap.plot import layers


def _observations(extent: float, speed: float, n: int = 400) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    return pd.DataFrame(
        {"x": rng.uniform(0, extent, n), "y": rng.uniform(0, extent / 2, n),
         "theta": rng.uniform(0, 2 * np.pi, n), "speed": rng.uniform(0.5, 1.0, n) * speed}
    )  # fmt: skip


def _grid_map(nx=6, ny=3, step=1.0, p=None, trust=None, j=5) -> CliffMap:
    grid = Grid.regular((0.0, (nx - 1) * step, 0.0, (ny - 1) * step), step)
    n = len(grid)
    w = np.linspace(1, 2, j)
    weights = [w / w.sum()] * n
    means = [np.column_stack([np.linspace(0, 5, j), np.full(j, 1.0)])] * n
    covs = [np.tile(np.diag([0.1, 0.1]), (j, 1, 1))] * n
    return CliffMap.from_components(
        grid.x, grid.y, weights, means, covs,
        motion_probability=np.linspace(0.9, 1.0, n) if p is None else p,
        observation_ratio=np.ones(n), trust=trust,
        attrs={"step": step, "grid_nx": nx, "grid_ny": ny, "source": "air.csv",
               "input_format": "station", "total_time": 60.0},
    )  # fmt: skip


def _quiver(ax) -> Quiver:
    return next(c for c in ax.collections if isinstance(c, Quiver))


def _key(ax) -> QuiverKey:
    return next(a for a in ax.figure.artists + ax.artists if isinstance(a, QuiverKey))


def test_observation_arrows_scale_with_the_data():
    wind, hall = _observations(4.0, 0.05), _observations(90.0, 1.5)
    for obs in (wind, hall):  # the 95th-percentile arrow spans 1/30 of the larger side
        moving = obs[obs["speed"] > 0]
        length = layers.observation_scale(obs) * np.quantile(moving["speed"], 0.95)
        assert length == pytest.approx(np.ptp(moving["x"]) / 30)
    # the old fixed 0.3 m per m/s drew wind at 0.05 m/s as 0.015 m specks in a 4 m room
    assert layers.observation_scale(wind) * 0.05 > 0.1
    assert layers.observation_scale(hall) * 1.5 > 2.0  # and people in a 90 m hall at 2+ m


def test_observation_layer_has_a_speed_key_of_what_is_drawn():
    fig, ax = plt.subplots()
    wind = _observations(4.0, 0.05)
    wind.attrs["source"] = "/some/where/air.csv"
    layers.plot_observations(wind, ax)
    key = _key(ax)
    assert key.text.get_text() == "key: 0.02 m/s"  # 1-2-5 at or below the 95th pct (≈ 0.049)
    scale = layers.observation_scale(wind)
    assert pytest.approx(scale * 0.02) == key.U
    u = _quiver(ax).U
    assert np.max(np.abs(u)) <= scale * wind["speed"].max() + 1e-12
    assert "air.csv" in ax.get_title()
    assert "/some" not in ax.get_title()
    plt.close(fig)


@pytest.mark.parametrize(("value", "key"), [(0.049, 0.02), (1.6, 1.0), (3.0, 2.0), (7.0, 5.0)])
def test_nice_speed(value, key):
    assert layers.nice_speed(value) == pytest.approx(key)


def test_modes_layer_at_most_three_arrows_per_location_by_weight_with_key_and_title():
    cmap = _grid_map(j=5)
    fig, ax = plt.subplots()
    layers.plot_modes(cmap, ax)
    quiver = _quiver(ax)
    assert 3 * cmap.n_locations == quiver.N
    alphas = quiver.get_facecolor()[:, 3]
    assert alphas.min() >= 0.3
    assert alphas.max() <= 1.0
    assert np.ptp(alphas) > 0
    assert _key(ax).text.get_text() == "key: 1 m/s"
    assert "air.csv (station) 60 s" in ax.get_title()
    plt.close(fig)
    fig, ax = plt.subplots()
    layers.plot_modes(cmap, ax, max_per_location=None)
    assert 5 * cmap.n_locations == _quiver(ax).N
    plt.close(fig)


def test_new_figure_follows_the_map_aspect():
    wide = layers.figure_size(_grid_map(nx=91, ny=55))
    tall = layers.figure_size(_grid_map(nx=10, ny=30))
    assert wide[0] == tall[0] == 9.0
    assert wide[1] < 6.5 < tall[1]
    assert wide[1] == pytest.approx(7.5 * 56 / 92 + 1, abs=0.01)


def test_motion_colours_run_from_0_to_the_largest_p():
    for p, top in ((np.linspace(0.9, 1.0, 18), 1.0), (np.linspace(0.0, 0.02, 18), 0.02)):
        fig, ax = plt.subplots()  # windy (0.90 not black) and a forum (0.02 not all black)
        layers.plot_motion(_grid_map(p=p), ax)
        mesh = ax.collections[0]
        assert (mesh.norm.vmin, mesh.norm.vmax) == (0.0, pytest.approx(top))
        plt.close(fig)
    fig, ax = plt.subplots()
    layers.plot_motion(_grid_map(p=np.full(18, np.nan)), ax)  # nothing measured: 0-1
    assert (ax.collections[0].norm.vmin, ax.collections[0].norm.vmax) == (0.0, 1.0)
    plt.close(fig)


def test_trust_of_a_measured_map_is_not_blank():
    fig, ax = plt.subplots()
    layers.plot_trust(_grid_map(), ax)
    mesh = ax.collections[0]
    assert (mesh.norm.vmin, mesh.norm.vmax) == (0.0, 1.0)
    assert np.isfinite(np.asarray(mesh.get_array())).all()  # every fitted cell drawn, at 1
    assert "all measured" in ax.get_title()
    plt.close(fig)
    fig, ax = plt.subplots()
    layers.plot_trust(_grid_map(trust=np.linspace(0.2, 1, 18)), ax)
    assert "all measured" not in ax.get_title()
    plt.close(fig)


def test_location_cylinder_has_theta_ticks():
    fig = layers.plot_location(_grid_map(), 0)
    cylinder = fig.axes[-1]
    texts = {t.get_text() for t in cylinder.texts}
    assert {"θ=0", "θ=π/2", "θ=π", "θ=3π/2"} <= texts
    plt.close(fig)
