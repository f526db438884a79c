"""References: analytic derivatives match numerical ones, the paper's values, blending."""

import math

import pytest

from offboard.reference.trajectory import Blend, Circle, FigureEight, Hover, PaperTrajectory, Shifted, extent

REFS = [
    PaperTrajectory(),
    Hover((1.0, 2.0, 3.0), 0.5),
    Circle(yaw_follows=True),
    Circle(),
    FigureEight(),
    Shifted(PaperTrajectory(), (0.5, -0.5, 2.0), 1.0),
    Blend(Hover((0.0, 0.0, 1.0)), Circle(), 2.0, 3.0),
]


@pytest.mark.parametrize("ref", REFS, ids=lambda r: type(r).__name__)
def test_analytic_derivatives_match_finite_differences(ref):
    h = 1e-5
    for t in (0.3, 1.7, 2.5, 3.9, 6.0, 13.1):
        a, p, m = ref.sample(t), ref.sample(t + h), ref.sample(t - h)
        for i in range(3):
            assert a.vel_enu_m_s[i] == pytest.approx((p.pos_enu_m[i] - m.pos_enu_m[i]) / (2 * h), abs=1e-6)
            assert a.acc_enu_m_s2[i] == pytest.approx((p.vel_enu_m_s[i] - m.vel_enu_m_s[i]) / (2 * h), abs=1e-6)
        assert a.yaw_rate_rad_s == pytest.approx((p.yaw_enu_rad - m.yaw_enu_rad) / (2 * h), abs=1e-6)
        assert a.yaw_acc_rad_s2 == pytest.approx((p.yaw_rate_rad_s - m.yaw_rate_rad_s) / (2 * h), abs=1e-6)


def test_paper_reference_values():
    r = PaperTrajectory().sample(0.0)
    assert r.pos_enu_m == pytest.approx((0.0, 1.5, 0.0))
    assert r.vel_enu_m_s == pytest.approx((1.0, 0.0, 0.1))
    r = PaperTrajectory().sample(10.0)
    assert r.pos_enu_m == pytest.approx((2 * math.sin(5), 1.5 * math.cos(5), math.atan(1.0)))
    assert r.yaw_enu_rad == pytest.approx(0.1 * math.sin(1.0))


def test_blend_is_continuous_at_both_ends():
    b = Blend(Hover((0.0, 0.0, 1.0)), Circle(), 2.0, 3.0)
    for t, src in ((2.0, Hover((0.0, 0.0, 1.0))), (5.0, Circle())):
        for dt in (-1e-9, 1e-9):
            assert b.sample(t + dt).pos_enu_m == pytest.approx(src.sample(t).pos_enu_m, abs=1e-6)
            assert b.sample(t + dt).vel_enu_m_s == pytest.approx(src.sample(t).vel_enu_m_s, abs=1e-6)


def test_extent_of_the_paper_reference():
    lo, hi = extent(PaperTrajectory(), 50.0)
    assert lo == pytest.approx((-2.0, -1.5, 0.0), abs=1e-3)
    assert hi == pytest.approx((2.0, 1.5, math.atan(5.0)), abs=1e-3)
