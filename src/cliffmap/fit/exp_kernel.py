r""":math:`e^x`, compiled inline into the kernels (:func:`table_exp`, :func:`squared_exp`).

Hand-written because the kernels' inner loops spend a fifth of a build in
glibc's ``exp`` and its error-checking wrapper (``perf record`` of 24 Aug
builds: 22 % of the samples), which Numba calls out of line.  The algorithm
is the table method of Tang ("Table-driven implementation of the exponential
function in IEEE floating-point arithmetic", ACM TOMS 15, 1989): :math:`x =
(64m + j)\ln 2/64 + r` with :math:`|r| \le \ln 2/128` (the reduction in two
parts, Cody and Waite, so that :math:`r` is exact), then :math:`e^x = 2^m
\, 2^{j/64} \, e^r`, with :math:`e^r` by its Taylor polynomial of degree 5
(truncation below :math:`4\cdot10^{-17}` relative).  Within one unit in the
last place of ``numpy.exp`` over the range (``tests/test_exp_kernel.py``),
about twice as fast in a loop.  Outside :math:`[-708, 709]`, where a
result would be subnormal or overflow, it is 0 or ∞: the kernels only sum
such terms, where under :math:`10^{-307}` is nothing.
"""

from __future__ import annotations

import math

import numpy as np

from cliffmap.fit._jit import njit

__all__ = ["HIGHEST", "LOWEST", "SQUARED_HIGHEST", "SQUARED_LOWEST", "squared_exp", "table_exp"]

#: The range of :func:`table_exp` (0 below, ∞ above).
LOWEST, HIGHEST = -708.0, 709.0

#: Table steps per octave: :math:`2^{j/64}`, :math:`j = 0..63`.
_STEPS = 64
_TABLE = np.array([2.0 ** (j / _STEPS) for j in range(_STEPS)])
#: :math:`2^m`, :math:`m = -1022..1023` (exact), at ``m + 1022``.
_POWERS = np.array([2.0**m for m in range(-1022, 1024)])
_INVERSE = _STEPS / math.log(2.0)
#: ln 2 / 64 in two parts (fdlibm's ``ln2_hi``, ``ln2_lo``): ``k * _LN2_HI`` is exact.
_LN2_HI = 6.93147180369123816490e-01 / _STEPS
_LN2_LO = 1.90821492927058770002e-10 / _STEPS


@njit(fastmath={"contract"})
def table_exp(x: float) -> float:
    """:math:`e^x` within one ulp on ``[LOWEST, HIGHEST]``; 0 below, ∞ above, NaN for NaN."""
    if not x >= LOWEST:
        return 0.0 if x < LOWEST else x
    if x > HIGHEST:
        return math.inf
    k = math.floor(x * _INVERSE + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    n = int(k)
    t = _TABLE[n & (_STEPS - 1)] * _POWERS[(n >> 6) + 1022]
    return t + t * (r + r * r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0)))))


#: The range of :func:`squared_exp` (its arguments are clamped to it).
SQUARED_LOWEST, SQUARED_HIGHEST = -40.0, 40.0
#: :math:`1/k!`, :math:`k = 11 .. 0`, in Horner's order.
_TAYLOR = tuple(1.0 / math.factorial(k) for k in range(11, -1, -1))


@njit(fastmath={"contract"}, inline="always")
def squared_exp(x: float) -> float:
    r""":math:`e^x` for :math:`-40 \le x \le 40` within :math:`6\cdot10^{-14}` relative.

    As :math:`(e^{x/256})^{256}`: :math:`e^y`, :math:`|y| \le 0.16`, by its
    Taylor polynomial of degree 11 (truncation below :math:`10^{-18}`), then
    eight squarings, which multiply its rounding error by 256
    (``tests/test_exp_kernel.py``).  No table and no branch: unlike
    :func:`table_exp` (or a call to glibc), a loop of it, compiled inline,
    becomes vector instructions, four terms at a time.  That is what EM's
    E-step needs for a block of observations (:mod:`cliffmap.fit.em_kernel`),
    whose terms are all at most 0 (each is taken over its observation's
    largest), and the merge for a component's terms at every observation
    (:mod:`cliffmap.fit.merge_kernel`).  Arguments outside
    [:data:`SQUARED_LOWEST`, :data:`SQUARED_HIGHEST`] are clamped to it.
    """
    y = min(max(x, SQUARED_LOWEST), SQUARED_HIGHEST) * (1.0 / 256.0)
    p = 0.0
    for coefficient in _TAYLOR:
        p = p * y + coefficient
    for _ in range(8):
        p *= p
    return p
