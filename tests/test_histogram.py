"""The histogram baseline: binning, sampling from it, bilinear blending weights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from cliffmap.evaluate.histogram import HistogramGrid, bilinear_weights, histogram, sample_histogram

TWO_PI = 2 * np.pi


def test_grid_has_whole_theta_bins_close_to_the_request():
    grid = HistogramGrid.make(2.3, theta_bin=0.12, speed_bin=1.0)
    assert grid.shape == (52, 3)
    assert grid.theta_edges[-1] == pytest.approx(TWO_PI)
    assert np.diff(grid.theta_edges)[0] == pytest.approx(TWO_PI / 52)
    np.testing.assert_allclose(grid.speed_edges, [0, 1, 2, 3])
    assert grid.bin_area.sum() == pytest.approx(TWO_PI * 3)


def test_histogram_counts_every_observation_in_the_right_bin():
    grid = HistogramGrid.make(2.0, theta_bin=np.pi / 2, speed_bin=1.0)
    theta = np.array([0.1, 1.7, 3.2, 6.2, -0.1, TWO_PI + 0.1])
    speed = np.array([0.5, 1.5, 2.0, 0.0, 0.2, 1.2])
    counts = histogram(grid, theta, speed)
    assert counts.sum() == 6
    assert counts[0, 0] == 1
    assert counts[0, 1] == 1
    assert counts[1, 1] == 1
    assert counts[2, 2] == 1
    assert counts[3, 0] == 2


def test_samples_follow_the_histogram():
    grid = HistogramGrid.make(2.0, theta_bin=0.5, speed_bin=0.5)
    rng = np.random.default_rng(0)
    counts = rng.integers(0, 20, grid.shape).astype(float)
    X = sample_histogram(grid, counts, 60000, random_state=1)
    again = histogram(grid, X[:, 0], X[:, 1])
    expected = counts / counts.sum() * len(X)
    keep = expected > 0
    chi2 = ((again[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    assert stats.chi2.sf(chi2, keep.sum() - 1) > 1e-3
    assert np.all(again[~keep] == 0)
    # uniform inside a bin: θ within one bin is flat
    one = np.zeros(grid.shape)
    one[3, 2] = 1
    inside = sample_histogram(grid, one, 5000, random_state=2)
    lo, hi = grid.theta_edges[3], grid.theta_edges[4]
    assert stats.kstest((inside[:, 0] - lo) / (hi - lo), "uniform").pvalue > 1e-3


def test_sampling_refuses_empty_histograms():
    grid = HistogramGrid.make(1.0)
    with pytest.raises(ValueError, match="not all zero"):
        sample_histogram(grid, np.zeros(grid.shape), 5)


def test_bilinear_weights():
    nodes, w = bilinear_weights(1.25, 2.5, 0.0, 0.0, 1.0)
    assert nodes == [(1, 2), (2, 2), (1, 3), (2, 3)]
    np.testing.assert_allclose(w, [0.375, 0.125, 0.375, 0.125])
    nodes, w = bilinear_weights(4.0, 8.0, 0.0, 0.0, 4.0)
    assert nodes[0] == (1, 2)
    np.testing.assert_allclose(w, [1, 0, 0, 0])


def test_histogram_map_bins_each_locations_observations():
    import pandas as pd

    from cliffmap.evaluate.histogram import HistogramMap
    from cliffmap.grid import Grid

    grid = Grid.regular((0, 2, 0, 0), 1.0)
    obs = pd.DataFrame(
        {"x": [0.0, 0.1, 2.0, 2.0, 1.0], "y": 0.0, "theta": [0.1, 0.2, 3.2, 3.3, 1.0],
         "speed": [0.5, 0.6, 1.5, 1.4, 0.0], "time": 0.0}
    )  # fmt: skip
    hmap = HistogramMap.from_observations(grid, obs, radius=0.4, theta_bin=0.12, speed_bin=1.0)
    assert hmap.counts.shape == (3, 52, 2)
    np.testing.assert_allclose(hmap.counts.sum(axis=(1, 2)), [2, 0, 2])  # the still one is out
    assert hmap.counts[0, 0:2, 0].sum() == 2
    assert hmap.counts[2, 26:28, 1].sum() == 2
    # 4-nearest interpolation on the 2 m sub-grid: the middle is the average of both ends
    filled = hmap.interpolate(np.array([True, False, True]), spacing=2.0)
    np.testing.assert_allclose(filled.counts[1], 0.5 * (filled.counts[0] + filled.counts[2]))
    np.testing.assert_allclose(filled.counts.sum(axis=(1, 2)), 1.0)
    X = filled.sample(1, 2000, random_state=0)
    assert (X[:, 0] < 0.25).mean() > 0.4
    assert (X[:, 1] > 1).mean() > 0.4
