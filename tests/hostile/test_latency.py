"""A link that delivers old samples (issue 18): the latency-aware law (offboard/control/latency.py),
the barrier's margin with the link's worst age in it, and the worst age checked in flight.

The in-process flights here use the readable reference loop (sim.closed_loop); the compiled
kernel is held to it in tests/test_kernel.py, and the campaign's small envelope is
tests/hostile/test_latency_campaign.py."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.config.types import Config
from offboard.control.barrier import AxisBarrier, PositionBounds
from offboard.control.barrier_margin import AxisLoop, disturbance_gains, least_margin_m, plant_matrices
from offboard.control.compensation import ChannelLag
from offboard.control.latency import LatencyAwareOuterLoop, LatencyParams
from offboard.control.outer_loop import Method, OuterParams
from offboard.control.position import BacksteppingParams, NominalModel, PDParams, PositionAdaptiveState
from offboard.control.thrust_attitude import ThrustLimits
from offboard.control.types import ReferenceSample, TranslationalState
from offboard.records.metrics import table2
from sim.closed_loop import run
from sim.link_impairment import LinkImpairment

PAPER = DEFAULT_CONFIG
AWARE = {"latency": {"aware": True, "worst_age_s": 0.1}}


def _best(overrides: dict | None = None, duration_s: float = 14.0) -> Config:
    return dataclasses.replace(config.load(PAPER, "best", overrides), duration_s=duration_s)


def _rms(cfg: Config, imp: LinkImpairment | None) -> tuple[float | None, bool]:
    r = run(cfg, Method.ADAPTIVE, impairment=imp)
    m = table2(r.record, cfg.bounds, r.diverged)
    return m["rms_position_error_m"], r.diverged


# ---- the law on a model it knows exactly -----------------------------------------------------------

G = 9.8
MODEL = NominalModel(2.0, (0.0, 0.0, 0.0), G)
BOUNDS = PositionBounds((-5.0, -5.0, -5.0), (5.0, 5.0, 5.0))
PARAMS = OuterParams(
    Method.NON_ADAPTIVE,
    BOUNDS,
    MODEL,
    BacksteppingParams(k1=(2.0, 2.0, 2.0), k2=(3.0, 3.0, 3.0), adapt_lambda=0.0),
    PDParams(),
    ThrustLimits(math.radians(60.0), 0.1, 200.0),
)


def _reference(t: float) -> ReferenceSample:
    w = 0.8
    return ReferenceSample(
        (math.sin(w * t), 0.5 * math.cos(w * t), 0.2 * math.sin(2 * w * t)),
        (w * math.cos(w * t), -0.5 * w * math.sin(w * t), 0.4 * w * math.cos(2 * w * t)),
        (-w * w * math.sin(w * t), -0.5 * w * w * math.cos(w * t), -0.8 * w * w * math.sin(2 * w * t)),
    )


class PointMass:
    """The law's own model, exactly: p'' = s F / m - g e3 + bias (no drag, no lag), each command
    held from when it arrives (sent + setpoint delay); integrated exactly per held segment."""

    def __init__(self, scale: float = 1.0, bias=(0.0, 0.0, 0.0)):
        self.scale, self.bias = scale, bias
        self.t, self.p, self.v = 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        self.u = (0.0, 0.0, G)  # hover, as the loop's model starts

    def accel(self) -> tuple[float, ...]:
        return tuple(self.scale * self.u[i] - (G if i == 2 else 0.0) + self.bias[i] for i in range(3))

    def advance(self, t: float) -> None:
        h, a = t - self.t, self.accel()
        for i in range(3):
            self.p[i] += self.v[i] * h + 0.5 * a[i] * h * h
            self.v[i] += a[i] * h
        self.t = t

    def state(self) -> TranslationalState:
        return TranslationalState(tuple(self.p), tuple(self.v))  # type: ignore[arg-type]


def _fly_point_mass(plant: PointMass, age_periods: int, delay_periods: int, ticks: int, order=None):
    """The loop over `ticks` periods of 10 ms, each fed the sample of age_periods ago (or the
    sample `order` names); returns the loop and the prediction errors (|p_hat - p| at the instant
    each command acts) from the second second on."""
    dt = 0.01
    lp = LatencyParams(True, 1.0, delay_periods * dt, ChannelLag(), ChannelLag(), observer_time_constant_s=0.2)
    loop = LatencyAwareOuterLoop(lp, (0.0, 0.0, G))
    samples, pending, errors = [], [], []
    adaptive = PositionAdaptiveState()
    for k in range(ticks):
        t = k * dt
        while pending and pending[0][0] <= t + 1e-12:  # the commands that reach the vehicle by now
            plant.advance(pending[0][0])
            plant.u = pending.pop(0)[1]
        plant.advance(t)
        samples.append((t, plant.state()))
        j = max(0, k - age_periods) if order is None else order(k)
        cmd, adaptive, diag = loop.step(t, samples[j][0], samples[j][1], _reference, PARAMS, adaptive, dt)
        pending.append((t + delay_periods * dt, tuple(f / MODEL.mass_kg for f in diag.thrust_enu_n)))
        errors.append((t + delay_periods * dt, loop.last_prediction.pos_enu_m))
    # the true position at each action instant, from the samples (the same grid)
    truth = {round(t, 6): st.pos_enu_m for t, st in samples}
    err = [max(abs(p[i] - truth[round(ta, 6)][i]) for i in range(3)) for ta, p in errors if round(ta, 6) in truth]
    return loop, np.array(err[100:])


def test_on_an_exact_model_the_prediction_is_the_state_where_the_command_acts():
    """Five periods of age and two of setpoint delay: the predicted position is the vehicle's at
    the instant the command reaches it, to rounding (the model replays exactly what was sent)."""
    _, err = _fly_point_mass(PointMass(), age_periods=5, delay_periods=2, ticks=400)
    assert err.max() < 1e-9


def test_the_observer_learns_a_thrust_effectiveness_and_a_force_the_model_lacks():
    """A vehicle 30 % lighter than the law's model (s = 1/0.7) with an unmodelled horizontal
    force: the prediction's error falls from what the model alone leaves to a small share of it
    (b and s_hat, learnt from the samples); s_hat converges to the truth."""
    s = 1.0 / 0.7
    loop, err = _fly_point_mass(PointMass(s, (0.3, -0.2, 0.0)), age_periods=5, delay_periods=0, ticks=600)
    assert loop.thrust_scale_hat == pytest.approx(s, rel=1e-3)
    assert loop.observed_bias_m_s2[0] == pytest.approx(0.3 * 1.0, abs=0.02)
    # what an unobserved model misses over 50 ms: 0.5 (s - 1) g h^2 = 5 mm in z
    assert err[-100:].max() < 2e-4


def test_an_older_sample_never_moves_time_back_and_only_improves_the_estimate():
    """Every second sample arrives after the next one (a one-datagram swap). The loop keeps
    predicting from the newest sample it has (the prediction is that of the newest, over its
    grown age), counts the older ones, and observes them: with them it learns an unexplained
    force faster than the same link losing them."""
    # two periods late, and each pair swapped: at tick k the sample k - 1 (early), then k - 3 (late)
    late_order = lambda k: max(0, k - 1 if k % 2 == 0 else k - 3)  # noqa: E731
    lost_order = lambda k: max(0, k - 1 if k % 2 == 0 else k - 2)  # noqa: E731  (the late one lost)
    late, _ = _fly_point_mass(PointMass(bias=(0.4, 0.0, 0.0)), 2, 0, 60, order=late_order)
    lost, _ = _fly_point_mass(PointMass(bias=(0.4, 0.0, 0.0)), 2, 0, 60, order=lost_order)
    assert late.older_samples > 20 and lost.older_samples == 0
    assert abs(late.observed_bias_m_s2[0] - 0.4) < abs(lost.observed_bias_m_s2[0] - 0.4)
    # time never moved back: an older sample does not replace the newest as the state
    loop = LatencyAwareOuterLoop(LatencyParams(True), (0.0, 0.0, G))
    new, old = TranslationalState((0.1, 0.0, 0.0), (0.2, 0.0, 0.0)), TranslationalState((0.0, 0.0, 0.0), (0.0,) * 3)
    loop.step(0.0, 0.0, old, _reference, PARAMS, PositionAdaptiveState(), 0.01)
    loop.step(0.02, 0.02, new, _reference, PARAMS, PositionAdaptiveState(), 0.01)
    loop.step(0.03, 0.01, old, _reference, PARAMS, PositionAdaptiveState(), 0.01)
    assert loop.older_samples == 1 and loop.last_horizon_s == pytest.approx(0.01)
    assert loop.last_prediction.pos_enu_m[0] > 0.1


# ---- the in-process closed loop --------------------------------------------------------------------


def test_with_no_latency_the_aware_law_flies_the_plain_law_bit_for_bit():
    plain = run(_best(duration_s=3.0), Method.ADAPTIVE).record.array()
    aware = run(_best(AWARE, duration_s=3.0), Method.ADAPTIVE).record.array()
    assert np.array_equal(plain, aware)


def test_late_telemetry_costs_the_aware_law_little_and_the_plain_law_tens_of_millimetres():
    """The paper's scenario, `best`, telemetry 30 ms old (three periods): the plain law tracks the
    reference it sees 30 ms late (41.5 mm RMS measured), the aware one 0.13 mm, against 0.056 mm
    with no latency."""
    ideal, _ = _rms(_best(), None)
    imp = LinkImpairment(telemetry_latency_s=0.03, seed=11)
    plain, _ = _rms(_best(), imp)
    aware, diverged = _rms(_best(AWARE), imp)
    assert not diverged and ideal is not None and plain is not None and aware is not None
    assert aware < 3.0 * ideal and aware < 0.01 * plain


def test_fifty_ms_and_lost_setpoints_the_plain_law_crosses_the_bound_and_the_aware_law_does_not():
    """Telemetry 50 ms old and 20 % of the setpoints lost (the edge of issue 10's envelope): the
    plain law leaves the barrier's domain within seconds; the aware one flies on, sub-millimetre."""
    imp = LinkImpairment(telemetry_latency_s=0.05, setpoint_loss=0.2, seed=11)
    plain = run(_best(), Method.ADAPTIVE, impairment=imp)
    assert plain.diverged and "outside the bounds' domain" in plain.divergence_reason
    rms, diverged = _rms(_best(AWARE), imp)
    assert not diverged and rms is not None and rms < 1e-3


def test_a_sample_older_than_the_worst_age_is_the_failsafe_not_a_crossing():
    cfg = _best({"latency": {"aware": True, "worst_age_s": 0.05}}, duration_s=2.0)
    r = run(cfg, Method.ADAPTIVE, impairment=LinkImpairment(telemetry_latency_s=0.08, seed=1))
    assert r.failsafe and not r.diverged
    assert "beyond latency.worst_age_s 50 ms" in r.divergence_reason
    assert r.diverged_at_s == pytest.approx(0.0)  # the first sample is already 80 ms old
    ok = run(cfg, Method.ADAPTIVE, impairment=LinkImpairment(telemetry_latency_s=0.05, seed=1))
    assert not ok.failsafe and not ok.diverged


# ---- the margin with the link's age ----------------------------------------------------------------


def test_the_config_refuses_the_plain_law_at_the_worst_age_and_takes_the_aware_one():
    with pytest.raises(ConfigError, match=r"the link's 50 ms .* as a delay: latency.aware = true"):
        config.load(PAPER, "best", {"latency": {"worst_age_s": 0.05}})
    config.load(PAPER, "best", {"latency": {"worst_age_s": 0.01}})  # one period: the plain law holds
    for age in (0.05, 0.1):
        assert config.load(PAPER, "best", {"latency": {"aware": True, "worst_age_s": age}}).latency.aware
    px4 = PAPER.parent / "px4-sih.toml"
    with pytest.raises(ConfigError, match=r"latency.aware: not with \[compensation\]"):
        config.load(px4, "figure-eight-compensated", {"latency": {"aware": True}})


def _aware_impulse_l1(h: float, k1: float, k2: float, dt: float, lag: float, n: int, steps: int = 4000) -> float:
    """The aware loop's error impulse response by brute force: the plant's state, its history and
    the commands' history as one linear system (the law predicts x_k from x_(k-n) and the n
    commands since, with the model that cannot see d), stepped from one impulse of d."""
    kp, kd = k1 * k2 + h * h, k1 + k2
    phi, gam = plant_matrices(dt, lag)
    K = np.array([kp, kd, 0.0])
    b = np.array([0.5 * dt * dt, dt, 0.0])
    xs, us = [np.zeros(3)] * (n + 1), [0.0] * n  # x_k .. x_(k-n); u_(k-1) .. u_(k-n)
    total, d = 0.0, 1.0
    for _ in range(steps):
        x_old = xs[-1]
        pred = np.linalg.matrix_power(phi, n) @ x_old
        for j in range(1, n + 1):
            pred = pred + np.linalg.matrix_power(phi, j - 1) @ gam * us[j - 1]
        u = -float(K @ pred)
        x_new = phi @ xs[0] + gam * u + b * d
        d = 0.0
        xs = [x_new] + xs[:-1]
        us = ([u] + us)[:n] if n else []
        total += abs(x_new[0])
    return total


@pytest.mark.parametrize("n", [0, 2, 5])
def test_the_aware_margin_is_the_delay_free_loop_with_the_disturbance_filtered(n):
    """The latency-aware loop's stability margin is the delay-free loop's, whatever the horizon;
    its disturbance gain is the brute-force impulse response's l1 norm, growing with the horizon."""
    axis, dt, lag = AxisBarrier(-2.2, 2.2), 0.01, 0.027
    h = axis.h(2.2 - 0.25)
    loop = AxisLoop(5.0, 10.0, dt, 1.0, lag, 0.0, n * dt)
    assert loop.stable_from_m(axis, True) == least_margin_m(axis, 5.0, 10.0, dt, True, 1.0, lag, 0.0)
    g = disturbance_gains(h, 5.0, 10.0, dt, 1.0, lag, 0.0, n * dt).error_s2
    assert g == pytest.approx(_aware_impulse_l1(h, 5.0, 10.0, dt, lag, n), rel=1e-6)
    if n:
        assert g > disturbance_gains(h, 5.0, 10.0, dt, 1.0, lag, 0.0, 0.0).error_s2
