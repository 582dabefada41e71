"""The kernels' exponential (:mod:`cliffmap.fit.exp_kernel`) against NumPy's."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from cliffmap.fit.exp_kernel import (
    HIGHEST,
    LOWEST,
    SQUARED_HIGHEST,
    SQUARED_LOWEST,
    squared_exp,
    table_exp,
)
from cliffmap.fit.merge_kernel import _scaled_terms


def _elementwise(function):
    """A compiled loop of ``function`` over an array, as the kernels call it."""

    @numba.njit
    def each(x):
        out = np.empty_like(x)
        for i in range(x.size):
            out[i] = function(x[i])
        return out

    return each


_each, _each_squared = _elementwise(table_exp), _elementwise(squared_exp)


def test_within_one_ulp_of_numpy_over_the_range(rng):
    x = np.concatenate(
        [
            rng.uniform(-40.0, 0.0, 200_000),  # the kernels' terms over the peak
            rng.uniform(LOWEST, HIGHEST, 200_000),
            rng.uniform(-1e-3, 1e-3, 10_000),
            np.ldexp(1.0, -np.arange(1, 60)),  # tiny, both signs
            -np.ldexp(1.0, -np.arange(1, 60)),
            np.log(2.0) / 64 * np.arange(-200, 200),  # table nodes and the ties between them
            np.log(2.0) / 128 * np.arange(-201, 201, 2),
            [0.0, -0.0, LOWEST, HIGHEST],
        ]
    )
    ours, theirs = _each(x), np.exp(x)
    assert np.all(np.abs(ours - theirs) <= np.spacing(theirs))
    assert _each(np.array([0.0]))[0] == 1.0


def test_outside_the_range_zero_or_infinity_and_nan_stays():
    x = np.array([LOWEST - 1e-9, -1e4, -np.inf, HIGHEST + 1e-9, 1e4, np.inf, np.nan])
    out = _each(x)
    assert out[:3].tolist() == [0.0, 0.0, 0.0]
    assert out[3:6].tolist() == [np.inf] * 3
    assert np.isnan(out[6])


def test_squared_exp_within_6e_14_over_its_range(rng):
    """EM's terms over their observation's largest lie in [-40, 0], the merge's unions up to 40."""
    x = np.concatenate(
        [
            rng.uniform(SQUARED_LOWEST, SQUARED_HIGHEST, 400_000),
            -np.ldexp(1.0, -np.arange(1, 60)),
            np.ldexp(1.0, -np.arange(1, 60)),
            [0.0, -0.0, SQUARED_LOWEST, SQUARED_HIGHEST],
        ]
    )
    ours, theirs = _each_squared(x), np.exp(x)
    assert np.all(np.abs(ours - theirs) <= 6e-14 * theirs)
    assert _each_squared(np.array([0.0]))[0] == 1.0
    below = _each_squared(np.array([SQUARED_LOWEST - 1.0, -1e4, SQUARED_LOWEST]))
    assert below[0] == below[1] == below[2]  # clamped to the ends
    above = _each_squared(np.array([SQUARED_HIGHEST + 1.0, SQUARED_HIGHEST]))
    assert above[0] == above[1]


@pytest.mark.parametrize("peak", [0.0, -30.0, -100.0, -300.0])
def test_merge_terms_beyond_the_squared_range_are_summed_exactly(rng, peak):
    """A union far above the kept peak (terms beyond e^40) falls back to table_exp."""
    theta, rho = rng.uniform(0, 2 * np.pi, 300), rng.uniform(0, 2, 300)
    mu_theta, mu_rho, norm, a, b, c, n_wind = 1.0, 1.0, 0.5, 4.0, 0.3, 10.0, 1
    out = np.empty(300)
    _scaled_terms(theta, rho, (mu_theta, mu_rho, norm, a, b, c, n_wind), np.full(300, peak), out)
    d = (theta - mu_theta + np.pi) % (2 * np.pi) - np.pi
    v = rho - mu_rho
    u = d[:, None] + 2 * np.pi * np.arange(-n_wind, n_wind + 1)
    x = norm - 0.5 * (a * u * u + 2 * b * u * v[:, None] + c * v[:, None] ** 2) - peak
    expected = np.where(x > -40.0, np.exp(x), 0.0).sum(axis=1)
    np.testing.assert_allclose(out, expected, rtol=1e-12)
