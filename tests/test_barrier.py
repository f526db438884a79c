"""The barrier transform: errata 1 and 2, properties, and the domain checks."""

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from paper_printed import printed_h, printed_xi

from offboard.control.barrier import AxisBarrier, BarrierForm, OutOfBoundsError, PositionBounds

finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)


@st.composite
def bounds_and_point(draw, form=BarrierForm.CENTERED):
    if form is BarrierForm.PAPER:  # drawn around 0 directly: filtering would starve hypothesis
        lo = -draw(st.floats(min_value=0.05, max_value=50.0))
        hi = draw(st.floats(min_value=0.05, max_value=50.0))
        width = hi - lo
    else:
        lo = draw(finite)
        width = draw(st.floats(min_value=0.1, max_value=20.0))
        hi = lo + width
    u = draw(st.floats(min_value=0.02, max_value=0.98))
    return AxisBarrier(lo, hi, form), lo + u * width


def numerical_derivative(fn, x, h=1e-6):
    return (fn(x + h) - fn(x - h)) / (2 * h)


# ---- erratum 1: H is d xi / d x --------------------------------------------------------------


def test_h_is_the_derivative_of_xi_where_the_paper_printed_form_is_not():
    b = AxisBarrier(-2.2, 2.2, BarrierForm.PAPER)
    for x in (-1.7, -0.4, 0.0, 0.3, 1.9):
        num = numerical_derivative(b.xi, x)
        assert b.h(x) == pytest.approx(num, rel=1e-6)
    # the printed h is zero at the origin, where the vehicle starts: H^-1 singular there
    assert printed_h(0.0, -2.2, 2.2) == 0.0
    assert b.h(0.0) == pytest.approx(1 / 2.2**2)
    assert printed_h(0.3, -2.2, 2.2) != pytest.approx(numerical_derivative(b.xi, 0.3), rel=1e-3)


# ---- erratum 2: the paper's xi needs lower < 0 < upper ------------------------------------------


def test_paper_xi_is_not_monotonic_on_bounds_that_exclude_zero_and_the_centered_form_is():
    lo, hi = 0.5, 3.0
    xs = [lo + (hi - lo) * k / 200 for k in range(1, 200)]
    paper = [printed_xi(x, lo, hi) for x in xs]
    assert any(b < a for a, b in zip(paper, paper[1:])), "the printed xi should fold over on [0.5, 3]"
    centered = AxisBarrier(lo, hi, BarrierForm.CENTERED)
    c = [centered.xi(x) for x in xs]
    assert all(b > a for a, b in zip(c, c[1:]))
    with pytest.raises(ValueError, match="not monotonic"):
        AxisBarrier(lo, hi, BarrierForm.PAPER)


def test_centered_equals_paper_form_for_symmetric_bounds():
    p, c = AxisBarrier(-2.2, 2.2, BarrierForm.PAPER), AxisBarrier(-2.2, 2.2, BarrierForm.CENTERED)
    for x in (-2.0, -0.5, 0.0, 1.1, 2.19):
        assert p.xi(x) == pytest.approx(c.xi(x), rel=1e-12)
        assert p.h(x) == pytest.approx(c.h(x), rel=1e-12)
        assert p.dh_dx(x) == pytest.approx(c.dh_dx(x), rel=1e-9, abs=1e-12)


# ---- properties --------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(bounds_and_point())
def test_centered_transform_properties(bp):
    b, x = bp
    assert b.h(x) > 0.0
    assert b.inverse(b.xi(x)) == pytest.approx(x, abs=1e-9 * max(1.0, abs(x)))
    h = 1e-6 * (b.upper - b.lower)
    assert b.h(x) == pytest.approx(numerical_derivative(b.xi, x, h), rel=1e-4)
    assert b.dh_dx(x) == pytest.approx(numerical_derivative(b.h, x, h), rel=1e-3, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(bounds_and_point(BarrierForm.PAPER))
def test_paper_form_properties_when_zero_is_inside(bp):
    b, x = bp
    assert b.h(x) > 0.0
    assert b.inverse(b.xi(x)) == pytest.approx(x, abs=1e-7 * max(1.0, abs(x)))


@settings(max_examples=200, deadline=None)
@given(bounds_and_point(), st.floats(min_value=0.01, max_value=0.99))
def test_monotonic_on_the_open_interval(bp, u):
    b, x = bp
    y = b.lower + u * (b.upper - b.lower)
    assume(abs(y - x) > 1e-9 * (b.upper - b.lower))
    assert (b.xi(y) - b.xi(x)) * (y - x) > 0


@given(st.floats(min_value=-1e12, max_value=1e12))
def test_inverse_stays_strictly_inside(xi):
    b = AxisBarrier(0.5, 3.0)
    x = b.inverse(xi)
    assert 0.5 < x < 3.0


# ---- domain -------------------------------------------------------------------------------------


@pytest.mark.parametrize("x", [-2.2, 2.2, 2.5, -10.0, math.nan, math.inf])
def test_a_state_at_or_beyond_a_bound_is_reported_never_inf_or_nan(x):
    b = AxisBarrier(-2.2, 2.2, axis=1)
    for fn in (b.xi, b.h, b.dh_dx):
        with pytest.raises(OutOfBoundsError, match="axis y"):
            fn(x)


def test_inverted_or_empty_bounds_are_refused():
    with pytest.raises(ValueError):
        AxisBarrier(1.0, 1.0)
    with pytest.raises(ValueError):
        AxisBarrier(2.0, -2.0)


def test_position_bounds_violation_and_contains():
    pb = PositionBounds((-1.0, -1.0, 0.0), (1.0, 1.0, 2.0))
    assert pb.contains((0.0, 0.5, 1.0))
    assert not pb.contains((0.0, 0.5, 2.0))
    assert pb.violation_m((1.25, 0.0, 1.0)) == pytest.approx(0.25)
    assert pb.violation_m((0.0, 0.0, 1.0)) == 0.0
