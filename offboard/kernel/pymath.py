"""CPython's float semantics where numba's differ: math.hypot (CPython's own correctly rounded
algorithm, Modules/mathmodule.c vector_norm; numba calls the C library's, which differs by 1 ulp
on ~0.6 % of inputs), and the builtin min/max (their NaN behaviour)."""

from __future__ import annotations

import math

from offboard.kernel.jit import kernel

_SPLIT = 134217729.0  # 2^27 + 1: Veltkamp's split, for an exact product without fma
_DBL_MIN = 2.2250738585072014e-308


@kernel
def _two_product(x: float, y: float) -> tuple[float, float]:
    """(x*y rounded, its exact error): Dekker's mul12, what CPython's dl_mul gets from fma."""
    z = x * y
    cx = _SPLIT * x
    xh = cx - (cx - x)
    xl = x - xh
    cy = _SPLIT * y
    yh = cy - (cy - y)
    yl = y - yh
    return z, ((xh * yh - z) + xh * yl + xl * yh) + xl * yl


@kernel
def _norm2(a: float, b: float, biggest: float) -> float:
    """CPython's vector_norm for two finite non-negative coordinates, biggest > 0 normal."""
    max_e = math.frexp(biggest)[1]
    scale = math.ldexp(1.0, -max_e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (a, b):
        x = v * scale
        hi, lo = _two_product(x, x)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@kernel
def hypot(x: float, y: float) -> float:
    """math.hypot(x, y) exactly as CPython 3.11 computes it."""
    a, b = abs(x), abs(y)
    biggest = 0.0
    if a > biggest:
        biggest = a
    if b > biggest:
        biggest = b
    if math.isinf(biggest):
        return biggest
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if biggest == 0.0:
        return biggest
    if math.frexp(biggest)[1] < -1023:  # tiny: scale up first, as CPython does
        return _DBL_MIN * _norm2(a / _DBL_MIN, b / _DBL_MIN, biggest / _DBL_MIN)
    return _norm2(a, b, biggest)


@kernel
def py_min(a: float, b: float) -> float:
    """Python's min(a, b): a unless b < a (so a NaN b never wins, a NaN a always does)."""
    return b if b < a else a


@kernel
def py_max(a: float, b: float) -> float:
    """Python's max(a, b): a unless b > a."""
    return b if b > a else a


@kernel
def wrap_pi(angle: float) -> float:
    """offboard.conversions.frames.wrap_pi."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi  # numba's float % is CPython's float_rem
