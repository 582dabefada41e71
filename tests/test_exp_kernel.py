"""The kernels' exponential (:mod:`cliffmap.fit.exp_kernel`) against NumPy's."""

from __future__ import annotations

import numba
import numpy as np

from cliffmap.fit.exp_kernel import HIGHEST, LOWEST, SQUARED_LOWEST, squared_exp, table_exp


@numba.njit
def _each(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = table_exp(x[i])
    return out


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


@numba.njit
def _each_squared(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = squared_exp(x[i])
    return out


def test_squared_exp_within_5e_14_over_the_e_steps_range(rng):
    """EM's terms over their observation's largest: [-40, 0]; clamped below."""
    x = np.concatenate(
        [
            rng.uniform(SQUARED_LOWEST, 0.0, 400_000),
            -np.ldexp(1.0, -np.arange(1, 60)),
            [0.0, -0.0, SQUARED_LOWEST],
        ]
    )
    ours, theirs = _each_squared(x), np.exp(x)
    assert np.all(np.abs(ours - theirs) <= 5e-14 * theirs)
    assert _each_squared(np.array([0.0]))[0] == 1.0
    below = _each_squared(np.array([SQUARED_LOWEST - 1.0, -1e4, SQUARED_LOWEST]))
    assert below[0] == below[1] == below[2]  # clamped to the lower end
