"""The separation barrier between vehicles (offboard/control/separation.py): the potential and its
repulsion, the term's direction and reciprocity, the pull limit, the guarantee of its docstring
on the worst-case radial dynamics, and the extrapolation of a peer's old estimate."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.config import loading as config_mod
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.control.linalg import dot, norm, sub
from offboard.control.outer_loop import Method, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.separation import (
    Peer,
    SeparationParams,
    barrier_potential,
    extrapolated,
    guaranteed_min_gap_m,
    limit_pull,
    pull_limit,
    repulsion,
    required_accel_m_s2,
    separated_outer_step,
    separation_term,
)
from offboard.control.types import ReferenceSample, TranslationalState

P = SeparationParams()
vec = st.tuples(*[st.floats(min_value=-3.0, max_value=3.0)] * 3)
small = st.tuples(*[st.floats(min_value=-1.0, max_value=1.0)] * 3)


@given(st.floats(min_value=0.01, max_value=0.69))
def test_repulsion_is_minus_the_potentials_slope(h):
    eps = 1e-6
    slope = (barrier_potential(h + eps, P) - barrier_potential(h - eps, P)) / (2 * eps)
    assert repulsion(h, P) == pytest.approx(-slope, rel=1e-5, abs=1e-7)
    assert repulsion(h, P) > 0 and barrier_potential(h, P) > 0


def test_potential_is_a_barrier_and_vanishes_smoothly_at_the_zone_edge():
    ha = P.activation_m
    assert barrier_potential(ha, P) == 0.0 and repulsion(ha, P) == 0.0
    assert barrier_potential(ha - 1e-4, P) < 1e-7 and repulsion(ha - 1e-4, P) < 1e-3  # C^1 at h_a
    assert barrier_potential(1e-9, P) > 30.0 and math.isinf(barrier_potential(0.0, P))
    hs = [ha * k / 100 for k in range(1, 100)]
    assert all(repulsion(a, P) > repulsion(b, P) for a, b in zip(hs, hs[1:]))  # stronger the nearer


@settings(max_examples=200)
@given(vec, small, vec, small)
def test_term_pushes_away_is_zero_outside_and_is_reciprocal(p_i, v_i, p_j, v_j):
    d = math.dist(p_i, p_j)
    if d <= P.min_separation_m + P.margin_m + 1e-6:
        with pytest.raises(ValueError, match="separation lost"):
            separation_term(TranslationalState(p_i, v_i), (Peer(p_j, v_j),), P)
        return
    a = separation_term(TranslationalState(p_i, v_i), (Peer(p_j, v_j),), P)
    b = separation_term(TranslationalState(p_j, v_j), (Peer(p_i, v_i),), P)
    if d >= P.zone_m:
        assert a.accel_enu_m_s2 == (0.0, 0.0, 0.0) and not a.active
    else:
        assert a.active and dot(a.accel_enu_m_s2, sub(p_i, p_j)) > 0  # away from the peer
    assert a.accel_enu_m_s2 == pytest.approx(tuple(-x for x in b.accel_enu_m_s2), abs=1e-9)  # the mirror term
    assert a.min_distance_m == pytest.approx(d)


@settings(max_examples=200)
@given(vec, st.lists(st.tuples(vec, st.floats(min_value=0.0, max_value=5.0)), min_size=1, max_size=3))
def test_pull_limit_scales_without_turning_and_holds_every_limit(track, normals_limits):
    normals = []
    for n, _lim in normals_limits:
        if norm(n) < 1e-3:
            return
        normals.append(tuple(x / norm(n) for x in n))
    limits = tuple(lim for _n, lim in normals_limits)
    out = limit_pull(track, tuple(normals), limits)
    for n, lim in zip(normals, limits):
        assert dot(out, n) >= -lim - 1e-9
    k = norm(out) / norm(track) if norm(track) > 0 else 1.0
    assert 0.0 <= k <= 1.0 + 1e-12
    assert out == pytest.approx(tuple(k * x for x in track), abs=1e-9)  # the same direction, shorter


def test_pull_limit_grows_to_unbounded_at_the_zone_edge():
    assert pull_limit(0.0, P) == P.approach_accel_max_m_s2
    assert pull_limit(P.activation_m * 0.99, P) == pytest.approx(10 * P.approach_accel_max_m_s2)
    assert math.isinf(pull_limit(P.activation_m, P))


def _worst_case_min_gap(v0: float, a0: float, p: SeparationParams, dt: float = 1e-4) -> float:
    """The pair's radial dynamics from the zone's edge at closing speed v0, pushed together by
    A0 + 2 P(h) while approaching (the docstring's worst case), semi-implicit Euler; started a
    hair inside the edge, where P is finite (its integral over the hair is ~1e-4 of the budget)."""
    h, hd, lowest = p.activation_m * (1.0 - 1e-4), -v0 - 1e-9, p.activation_m
    for _ in range(200_000):
        if hd >= 0.0:
            break
        damping = p.damping_1_s * (1.0 - h / p.activation_m) * max(0.0, -hd)
        hdd = 2.0 * (repulsion(h, p) + damping) - 2.0 * pull_limit(h, p) - a0
        hd += hdd * dt
        h += hd * dt
        lowest = min(lowest, h)
        assert h > 0.0
    return lowest


@settings(max_examples=12, deadline=None)
@given(st.floats(min_value=0.0, max_value=2.0), st.floats(min_value=0.0, max_value=3.0))
def test_the_worst_case_encounter_stays_above_the_guaranteed_gap(v0, a0):
    bound = guaranteed_min_gap_m(v0, a0, P)
    assert 0.0 < bound < P.activation_m
    assert _worst_case_min_gap(v0, a0, P) >= bound - 1e-3


def test_guarantee_with_the_defaults_fits_a_45_degree_tilt():
    # the docstring's design point: closing at 0.9 m/s, 1 m/s^2 of other push
    h = guaranteed_min_gap_m(0.9, 1.0, P)
    assert h == pytest.approx(0.177, abs=0.002)
    assert required_accel_m_s2(0.9, 1.0, P) < 9.8 * math.tan(math.radians(45.0))
    assert guaranteed_min_gap_m(2.0, 1.0, P) < h  # faster: closer


def test_extrapolation_of_an_old_estimate():
    peer = Peer((1.0, 0.0, 0.0), (2.0, 0.0, 0.0), 0.05)
    assert extrapolated(peer, P) == pytest.approx((1.1, 0.0, 0.0))
    assert extrapolated(Peer((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 10.0), P)[0] == pytest.approx(P.max_age_s)
    # a peer accelerating at a: the extrapolation misses by a tau^2 / 2 (the margin's first part)
    a, tau = 10.0, 0.02
    true_x = 2.0 * tau + 0.5 * a * tau**2
    assert abs(extrapolated(Peer((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), tau), P)[0] - true_x) == pytest.approx(
        0.5 * a * tau**2
    )
    assert 0.5 * a * tau**2 < P.margin_m


def test_outside_the_zone_the_law_is_the_single_vehicles():
    cfg = config_mod.load(DEFAULT_CONFIG)
    params = cfg.outer_params(Method.ADAPTIVE)
    st_ = TranslationalState((0.1, -0.2, 0.05), (0.3, 0.1, -0.1))
    ref = ReferenceSample((0.0, 0.0, 0.0), (0.5, 0.0, 0.0))
    ad = PositionAdaptiveState()
    far = (Peer((2.0, 0.5, 0.0)),)
    cmd, ad1, diag = outer_step(st_, ref, params, ad, 0.01)
    cmd2, ad2, diag2, term = separated_outer_step(st_, ref, params, ad, 0.01, far, P)
    assert not term.active and cmd == cmd2 and diag.accel_cmd_enu_m_s2 == diag2.accel_cmd_enu_m_s2
    # the estimates are held while a vehicle is pushed off its reference by more than hold_error_m
    off = TranslationalState((0.5, 0.0, 0.0), (0.0, 0.0, 0.0))
    _c, held, _d, _t = separated_outer_step(off, ref, params, ad, 0.01, far, P)
    assert held.disturbance_hat_m_s2 == ad.disturbance_hat_m_s2


def test_inside_the_zone_the_command_turns_away_from_the_peer():
    cfg = config_mod.load(DEFAULT_CONFIG)
    params = cfg.outer_params(Method.ADAPTIVE)
    g = cfg.model.gravity_m_s2
    here = TranslationalState((0.0, 0.0, 0.0), (0.5, 0.0, 0.0))
    ref = ReferenceSample((0.6, 0.0, 0.0), (0.5, 0.0, 0.0))  # the reference runs into the peer
    peer = (Peer((0.8, 0.0, 0.0), (-0.5, 0.0, 0.0)),)
    _c, _a, diag, term = separated_outer_step(here, ref, params, PositionAdaptiveState(), 0.01, peer, P)
    plain = outer_step(here, ref, params, PositionAdaptiveState(), 0.01)[2]
    assert term.active and plain.accel_cmd_enu_m_s2[0] > 5.0  # the law alone would go for the reference
    assert diag.accel_cmd_enu_m_s2[0] < 0.0  # with the barrier it backs away
    assert diag.accel_cmd_enu_m_s2[2] == pytest.approx(g, abs=0.5)
