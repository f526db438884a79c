"""The paper's formulas exactly as printed, kept only so that each erratum's test can show that it
fails on the printed form. Nothing in the product imports this."""

from __future__ import annotations

import math


def printed_h(x: float, lower: float, upper: float) -> float:
    """The paper's h_x = (x_U + x_L - 2x) / ((x - x_L)(x_U - x))^2 (erratum 1)."""
    d = (x - lower) * (upper - x)
    return (upper + lower - 2.0 * x) / (d * d)


def printed_xi(x: float, lower: float, upper: float) -> float:
    """The paper's xi = x / ((x - x_L)(x_U - x)) (non-monotonic unless x_L < 0 < x_U, erratum 2)."""
    return x / ((x - lower) * (upper - x))


def printed_thrust_n(mass_kg: float, nu_p) -> float:
    """The paper's U1 = m ||nu_p|| with nu_p = m(...) already containing m (erratum 6)."""
    return mass_kg * math.sqrt(sum(v * v for v in nu_p))
