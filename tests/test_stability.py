"""Stability maps (paper eqs. 20–22)."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from cliffmap.cli.commands import cli
from cliffmap.errors import InputError
from cliffmap.evaluate.stability import discretised, stability, symmetric_kl
from cliffmap.map import CliffMap


def _map(thetas, x=None, y=None, step=1.0):
    """A map of one component per location (none for None); ``step=None``: of stations."""
    n = len(thetas)
    x = np.arange(n, dtype=float) if x is None else np.asarray(x, dtype=float)
    y = np.zeros(n) if y is None else np.asarray(y, dtype=float)
    weights = [[1.0] if t is not None else [] for t in thetas]
    means = [[[t, 1.0]] if t is not None else [] for t in thetas]
    covs = [[np.diag([0.05, 0.01])] if t is not None else [] for t in thetas]
    attrs = {"radius": 0.5} if step is None else {"step": step, "radius": 0.5}
    return CliffMap.from_components(x, y, weights, means, covs, np.ones(n), np.ones(n), attrs=attrs)


def test_discretised_distributions_sum_to_one():
    states = discretised(_map([0.3, 6.2, None]))
    np.testing.assert_allclose(states[:2].sum(axis=1), 1.0)
    assert np.isnan(states[2]).all()


def test_symmetric_kl_matches_its_definition():
    rng = np.random.default_rng(0)
    a, b = rng.dirichlet(np.ones(20)), rng.dirichlet(np.ones(20))
    expected = np.sum(a * np.log(a / b)) + np.sum(b * np.log(b / a))
    np.testing.assert_allclose(symmetric_kl(a, b), expected)


def test_stability_is_zero_for_identical_sessions_and_grows_with_change():
    one = _map([0.3, 1.0, 2.0, None])
    same = _map([0.3, 1.0, 2.0, None])
    turned = _map([0.3, 1.4, 4.0, None])
    values = stability([one, same, turned])
    np.testing.assert_allclose(values[0], 0.0, atol=1e-12)
    assert 0 < values[1] < values[2]
    assert np.isnan(values[3])
    # each unordered pair counted once: two identical maps and one changed give twice one pair
    pair = stability([one, turned])
    np.testing.assert_allclose(values[1:3], 2 * pair[1:3])


def test_stability_refuses_other_grids():
    with pytest.raises(InputError, match="share their locations"):
        stability([_map([0.3, 1.0]), _map([0.3, 1.0], x=[0.0, 2.0])])
    with pytest.raises(InputError, match="two maps"):
        stability([_map([0.3])])


@pytest.mark.slow
def test_stability_command(tmp_path):
    paths = []
    for k, thetas in enumerate(([0.3, 1.0], [0.3, 2.0], [0.4, 1.0])):
        paths.append(_map(thetas).save(tmp_path / f"s{k}.nc"))
    out, table = tmp_path / "stability.png", tmp_path / "stability.csv"
    result = CliRunner().invoke(cli, ["stability", *map(str, paths), "-o", str(out), "--csv",
                                      str(table)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert table.read_text().splitlines()[0] == "x,y,stability"


def test_maps_of_different_stations_are_refused_with_the_recipe():
    """Two sessions of stations at other places: the error says how to put them on one grid."""
    a, b = _map([0.3, 1.0], x=[0.0, 1.0]), _map([0.3, 1.0], x=[0.0, 1.5])
    with pytest.raises(InputError, match=r"cliffmap impute .* --step .* --bounds"):
        stability([a, b])


def test_sessions_of_the_same_stations_moved_a_little_are_compared_station_by_station():
    """Issue 12 point 5: two wind sessions built --at-stations, each station's mean a few cm off."""
    x, y, thetas = [0.0, 1.0, 2.0], [0.0, 0.5, 0.0], [0.3, 1.0, 2.0]
    first = _map(thetas, x, y, step=None)
    exact = _map([0.3, 1.4, 4.0], x, y, step=None)
    # the second session lists its stations in another order, each moved by up to 0.12 m
    order = [2, 0, 1]
    moved = _map([[0.3, 1.4, 4.0][k] for k in order], np.add(x, 0.08)[order],
                 np.subtract(y, 0.12)[order], step=None)  # fmt: skip
    np.testing.assert_allclose(stability([first, moved]), stability([first, exact]), rtol=1e-12)


def test_stations_further_than_half_their_spacing_are_other_locations():
    first = _map([0.3, 1.0], [0.0, 1.0], step=None)
    with pytest.raises(InputError, match="share their locations"):
        stability([first, _map([0.3, 1.0], [0.0, 1.5], step=None)])  # 0.5 m: half the spacing
    with pytest.raises(InputError, match="share their locations"):  # two on one station
        stability([first, _map([0.3, 1.0], [0.4, 0.45], step=None)])
    with pytest.raises(InputError, match="share their locations"):  # grids are not moved
        stability([_map([0.3, 1.0]), _map([0.3, 1.0], x=[0.1, 1.1])])
