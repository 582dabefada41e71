r""":math:`\log x` that a compiled loop can vectorise (:func:`vector_log`).

Hand-written because Numba calls glibc's ``log`` out of line, one value at a
time, so a loop that takes a logarithm per observation (EM's log-likelihood,
the merge's rescoring of a candidate) cannot use vector instructions; LLVM
vectorises ``log`` only with a vector maths library, which Numba does not link.
The algorithm is the textbook one (Muller, *Elementary Functions*, 2016,
§ 11.4; fdlibm's ``e_log.c`` reduces the same way): :math:`x = 2^e m` with
:math:`m \in [\sqrt{1/2}, \sqrt 2)`, read off the IEEE bits, and
:math:`\log m = 2\,\mathrm{atanh}\,s = 2(s + s^3/3 + s^5/5 + \dots)`,
:math:`s = (m - 1)/(m + 1)`, :math:`|s| \le 0.172`, to :math:`s^{21}`
(truncation below :math:`10^{-18}`); :math:`e \ln 2` is added in two parts.
Within three units in the last place of ``numpy.log`` for normal positive
:math:`x` (``tests/test_log_kernel.py``); the callers pass no other.
"""

from __future__ import annotations

from typing import Any

from numba import types
from numba.extending import intrinsic

from cliffmap.fit._jit import njit

__all__ = ["vector_log"]

_SQRT_HALF_BITS = 0x3FE6A09E667F3BCD  # the bits of sqrt(1/2)
#: ln 2 in two parts (fdlibm's ``ln2_hi``, ``ln2_lo``): ``e * _LN2_HI`` is exact for |e| < 2^11.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
#: 1.5 * 2^52 and its bits: adding a small integer to the bits adds it to the value,
#: which converts an int64 to a float64 without ``cvtsi2sd`` (AVX2 has no vector form).
_MAGIC, _MAGIC_BITS = 6755399441055744.0, 0x4338000000000000
#: 2 / (2k + 1), k = 10 .. 1, in Horner's order for the series in s².
_SERIES = tuple(2.0 / (2 * k + 1) for k in range(10, 0, -1))


def _bitcast(target: Any, source: type) -> Any:
    """A Numba intrinsic giving the ``target`` (64-bit) whose IEEE 754 bits are its argument's.

    ``source`` is the kind of argument it takes (``types.Float``,
    ``types.Integer``); the value is reinterpreted, not converted.
    """

    @intrinsic
    def reinterpret(typingctx: Any, value: Any) -> Any:
        if not (isinstance(value, source) and getattr(value, "bitwidth", 0) == 64):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], context.get_value_type(target))

        return target(value), codegen

    return reinterpret


#: A float64's bits as an int64, and the float64 of an int64's bits.
_bits, _float = _bitcast(types.int64, types.Float), _bitcast(types.float64, types.Integer)


@njit(fastmath={"contract"}, inline="always")
def vector_log(x: float) -> float:
    r""":math:`\log x` for normal positive ``x``, within three ulp; no table, no branch.

    The exponent is taken so that the mantissa lies in :math:`[\sqrt{1/2},
    \sqrt 2)`: the bits of :math:`x / \sqrt{1/2}` give it, and the
    mantissa's bits are then rebased on that exponent.  ``inline`` so that
    the loops that call it vectorise.
    """
    bits: int = _bits(x)
    exponent = (bits - _SQRT_HALF_BITS) >> 52  # floor(log2(x / sqrt(1/2)))
    mantissa = _float(bits - (exponent << 52))  # x / 2^e, in [sqrt(1/2), sqrt(2))
    s = (mantissa - 1.0) / (mantissa + 1.0)
    s2 = s * s
    series = 0.0
    for coefficient in _SERIES:
        series = series * s2 + coefficient
    e = _float(_MAGIC_BITS + exponent) - _MAGIC  # float(exponent), in vector instructions
    return e * _LN2_HI + (s * (2.0 + s2 * series) + e * _LN2_LO)

