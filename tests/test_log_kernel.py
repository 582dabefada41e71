"""The vectorisable logarithm (:mod:`cliffmap.fit.log_kernel`) against NumPy's."""

from __future__ import annotations

import platform
import re

import numba
import numpy as np
import pytest

from cliffmap.fit.log_kernel import vector_log


@numba.njit(error_model="numpy")
def _each(x):
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = vector_log(x[i])
    return out


def test_within_three_ulp_of_numpy_over_the_normal_numbers(rng):
    x = np.concatenate(
        [
            np.exp(rng.uniform(-708.0, 709.0, 300_000)),
            rng.uniform(0.5, 2.0, 200_000),  # around 1, where log is small
            1.0 + rng.uniform(-1e-6, 1e-6, 10_000),
            np.sqrt([0.5, 2.0]),  # the ends of the mantissa's range, and beside them
            np.nextafter(np.sqrt([0.5, 2.0]), 0.0),
            np.ldexp(1.0, np.arange(-1022, 1024)),  # every power of two
            [np.finfo(float).tiny, np.finfo(float).max, 1e-6],
        ]
    )
    ours, theirs = _each(x), np.log(x)
    assert np.all(np.abs(ours - theirs) <= 3 * np.spacing(np.abs(theirs)))
    exact = _each(np.array([1.0, 2.0, 0.5]))
    np.testing.assert_array_equal(exact, [0.0, np.log(2.0), -np.log(2.0)])


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="reads x86 assembly")
def test_the_loop_compiles_to_vector_instructions():
    """What it is for: a loop of it divides packed doubles (``divpd``), not one at a time."""
    _each(np.ones(8))
    assembly = _each.inspect_asm(_each.signatures[0])
    assert re.search(r"\bv?divpd\b", assembly)
