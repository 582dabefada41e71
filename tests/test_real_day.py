"""A real day end to end: the bundled Edinburgh day through ``cliffmap demo`` (paper Fig. 10)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

import cliffmap
from cliffmap import swgmm
from cliffmap.cli.commands import cli
from cliffmap.io.maps import csv as map_csv
from cliffmap.io.maps import xml as map_xml

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    result = CliRunner().invoke(cli, ["demo", "-o", str(out), "-q", "-j", "2"])
    assert result.exit_code == 0, result.output
    return out


def _dominant_orientation(flow_map, x0, x1, y0, y1):
    x, y = flow_map.x, flow_map.y
    angles = []
    for location in np.flatnonzero((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)):
        weights, means, _ = flow_map.mixture(location)
        if weights.size:
            angles.append(means[np.argmax(weights), 0])
    return np.asarray(angles)


def test_demo_writes_every_output(demo):
    for name in ("map.nc", "map.xml", "map.csv", "map.png"):
        assert (demo / name).stat().st_size > 0
    flow_map = cliffmap.load(demo / "map.nc")
    ds = flow_map.dataset
    assert flow_map.grid_shape == (24, 33)
    fitted = int((ds["n_components"] > 0).sum())
    assert 600 < fitted < 792
    assert ds.attrs["dequantized"] == 1
    assert ds.attrs["sensor"] == "fixed"
    p = ds["motion_probability"].to_numpy()
    assert p.min() >= 0
    assert p.max() < 0.1
    np.testing.assert_allclose(ds["observation_ratio"], 1.0)  # a fixed camera sees everywhere


def test_the_forums_dominant_flows_appear(demo):
    """Paper Fig. 10: vertical flows along the left and right sides, a diagonal between."""
    flow_map = cliffmap.load(demo / "map.nc")
    left = _dominant_orientation(flow_map, 3.0, 4.5, 2.0, 6.0)  # front door to the stairs
    right = _dominant_orientation(flow_map, 15.0, 16.0, 3.0, 8.0)  # labs to the lift
    assert np.mean(np.abs(np.cos(left)) < 0.5) > 0.7
    assert np.mean(np.abs(np.cos(right)) < 0.5) > 0.7
    diagonal = np.degrees(_dominant_orientation(flow_map, 9.0, 13.0, 4.0, 7.0)) % 180
    assert np.mean((diagonal > 120) & (diagonal < 175)) > 0.6  # top left <-> bottom right


@pytest.mark.parametrize("name", ["map.xml", "map.csv"])
def test_exports_of_a_real_map_read_back_exactly(demo, name):
    """Every fitted location, in order, with bit-identical parameters (CSV drops empty ones)."""
    flow_map = cliffmap.load(demo / "map.nc")
    again = (map_xml.read_xml if name.endswith("xml") else map_csv.read_csv)(demo / name)
    fitted = [i for i in range(flow_map.n_locations) if flow_map.dataset["n_components"][i] > 0]
    back = [i for i in range(again.n_locations) if again.dataset["n_components"][i] > 0]
    assert len(fitted) == len(back)
    for i, j in zip(fitted, back, strict=True):
        assert (flow_map.x[i], flow_map.y[i]) == (again.x[j], again.y[j])
        for ours, theirs in zip(flow_map.mixture(i), again.mixture(j), strict=True):
            np.testing.assert_array_equal(ours, theirs)


def test_on_other_tracks_the_mixture_beats_the_histogram():
    """Held out by track, the bundled day's CLiFF-map is closer than the histogram (Table I)."""
    from cliffmap.datasets import example_path
    from cliffmap.evaluate.protocol import Protocol, evaluate_day
    from cliffmap.evaluate.report import summary

    observations = cliffmap.read(example_path())
    evaluation = evaluate_day(observations, Protocol(spacings=(), protocols=("held-out",)))
    mean = summary(evaluation.results).set_index("method")["mean_divergence_bits"]
    assert mean["cliff"] < mean["histogram"] - 0.1


def _integral(weights, means, covariances):
    """∫₀^∞∫₀^{2π} p dθ dρ of one location's density, on a grid fitted to its narrowest component.

    θ: periodic midpoint rule at half the smallest σθ|ρ (spectrally accurate);
    ρ: 8-point Gauss-Legendre on panels two smallest σρ|θ wide, up to
    max(μρ + 10 σρ).  ``benchmarks/check_density.py`` is the finer version.
    """
    c00, c01, c11 = covariances[:, 0, 0], covariances[:, 0, 1], covariances[:, 1, 1]
    n_theta = int(np.ceil(2 * np.pi / (np.sqrt(c00 - c01**2 / c11).min() / 2)))
    theta = (np.arange(n_theta) + 0.5) * 2 * np.pi / n_theta
    top = float(np.max(means[:, 1] + 10 * np.sqrt(c11)))
    n_panels = int(np.ceil(top / (2 * np.sqrt(c11 - c01**2 / c00).min())))
    nodes, node_weights = np.polynomial.legendre.leggauss(8)
    half = 0.5 * top / n_panels
    rho = ((np.arange(n_panels) * 2 + 1) * half)[:, None] + half * nodes[None, :]
    points = np.column_stack([np.tile(theta, rho.size), np.repeat(rho.ravel(), n_theta)])
    p = swgmm.pdf(points, weights, means, covariances).reshape(rho.size, n_theta)
    return float((p.sum(axis=1) * 2 * np.pi / n_theta) @ np.tile(half * node_weights, n_panels))


def test_density_integrates_to_one_at_every_fitted_location():
    """The bundled day's map, default estimator: each location's density (truncated at ρ = 0)
    integrates to 1 over [0, 2π) × [0, ∞), and its samples have ρ ≥ 0 and θ in [0, 2π)."""
    flow_map = cliffmap.build_map(cliffmap.read(cliffmap.example_path()), step=0.5, radius=0.5)
    fitted = np.flatnonzero(flow_map.dataset["n_components"].to_numpy() > 0)
    assert fitted.size > 600
    rng = np.random.default_rng(0)
    errors = []
    for location in fitted:
        weights, means, covariances = flow_map.mixture(location)
        errors.append(abs(_integral(weights, means, covariances) - 1.0))
        X, _ = swgmm.sample(2000, weights, means, covariances, rng)
        assert X[:, 1].min() >= 0, location
        assert np.all((X[:, 0] >= 0) & (X[:, 0] < 2 * np.pi)), location
    worst = int(np.argmax(errors))
    assert errors[worst] < 1e-3, (fitted[worst], errors[worst])
    X = flow_map.sample(flow_map.x[fitted[worst]], flow_map.y[fitted[worst]], 5000, rng)
    assert X[:, 1].min() >= 0
