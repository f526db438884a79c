"""The runner's phases through their public interfaces, without a vehicle: the pure flight plan,
fault detection, the engage sequencer (against a scripted link) and the flying phases' control."""

from __future__ import annotations

from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.control.linalg import IDENTITY3
from offboard.control.outer_loop import outer_step
from offboard.conversions.thrust_model import ThrustModel
from offboard.link.autopilot import ARDUPILOT, PX4, HeartbeatInfo
from offboard.link.commands import Command, CommandResult
from offboard.link.modes import PX4_HOLD, PX4_OFFBOARD, PX4_POSCTL, CopterMode
from offboard.link.setpoint import thrust_range
from offboard.link.telemetry import AttitudeSample, PositionSample, VehicleState
from offboard.runner import (
    Answer,
    Engage,
    EngageStep,
    Fault,
    Monitor,
    Phase,
    RunnerSettings,
    Tick,
    VehicleAtStart,
    make_plan,
)
from offboard.runner.flight import FlightControl
from offboard.runner.handover import Handover
from offboard.runner.journal import Journal
from offboard.runner.monitor import FaultFound
from offboard.runner.outcome import Abort, Outcome
from offboard.runner.params import ChangedParams
from offboard.runner.settings import AirborneAnchor

CFG = config.load()  # paper.toml: initial position (0, 0, 0), bounds +-2.2 m, origin_altitude_m 2.5
S = RunnerSettings.from_config(CFG, duration_s=1.0)
ARMED, DISARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED, 0


def state(t_s: float, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), rx_s: float | None = None) -> VehicleState:
    rx = t_s if rx_s is None else rx_s
    return VehicleState(PositionSample(t_s, rx, pos, vel), AttitudeSample(t_s, rx, IDENTITY3, (0.0, 0.0, 0.0)))


def heartbeat(custom_mode: int, armed: bool = True, rx_s: float = 0.0) -> HeartbeatInfo:
    return HeartbeatInfo(
        1, 1, mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_QUADROTOR, ARMED if armed else DISARMED, custom_mode, 4, rx_s
    )


# ---- plan --------------------------------------------------------------------------------------


def test_a_landed_vehicle_takes_off_from_its_take_off_point():
    v = VehicleAtStart(
        (1.0, 2.0, -0.4), 0.3, armed=False, custom_mode=PX4_HOLD, landed_state=mav.MAV_LANDED_STATE_ON_GROUND
    )
    plan = make_plan(CFG, S, PX4, v)
    assert plan.landed_start and plan.refusal is None and plan.prestream
    assert plan.origin_enu_m == pytest.approx((1.0, 2.0, 2.1))  # the take-off point + origin_altitude_m
    assert plan.start_scenario_enu_m == pytest.approx((0.0, 0.0, -2.5))
    assert plan.start_error_m == pytest.approx(2.5)
    assert plan.engage_steps == (EngageStep.ARM, EngageStep.OFFBOARD)
    t = plan.transfer
    assert t is not None
    assert t.duration_s == pytest.approx(1.875 * 2.5 / S.transfer_speed_m_s)  # quintic peak speed
    assert t.params.bounds.lower_m[2] == pytest.approx(-3.0) and t.params.bounds.upper_m == CFG.bounds.upper_m
    assert t.reference.sample(0.0).pos_enu_m == pytest.approx((0.0, 0.0, -2.5))
    assert t.reference.sample(t.duration_s).pos_enu_m == pytest.approx(CFG.initial_position_enu_m)
    assert plan.params.bounds == CFG.bounds  # the scenario keeps the configured bounds


def test_no_landed_state_reported_means_landed_when_disarmed():
    v = VehicleAtStart((0.0, 0.0, 0.0), 0.0, armed=False, custom_mode=PX4_HOLD, landed_state=None)
    assert make_plan(CFG, S, PX4, v).landed_start


def test_a_flying_vehicle_is_at_the_initial_position_and_re_anchors_at_the_start():
    v = VehicleAtStart((5.0, 6.0, 7.0), 0.0, armed=True, custom_mode=PX4_HOLD, landed_state=mav.MAV_LANDED_STATE_IN_AIR)
    plan = make_plan(CFG, S, PX4, v)
    assert not plan.landed_start and plan.anchored_at_vehicle and plan.transfer is None
    assert plan.origin_enu_m == (5.0, 6.0, 7.0) and plan.start_error_m == 0.0
    assert plan.engage_steps == (EngageStep.OFFBOARD,)  # already armed
    assert plan.reanchored((5.1, 6.0, 7.0)).origin_enu_m == pytest.approx((5.1, 6.0, 7.0))


def test_a_flying_vehicle_anchored_at_home():
    s = replace(S, airborne_anchor=AirborneAnchor.HOME)
    v = VehicleAtStart((1.0, 0.0, 3.0), 0.0, True, PX4_HOLD, mav.MAV_LANDED_STATE_IN_AIR, home_enu_m=(0.0, 0.0, 0.5))
    plan = make_plan(CFG, s, PX4, v)
    assert plan.origin_enu_m == pytest.approx((0.0, 0.0, 3.0)) and not plan.anchored_at_vehicle
    assert plan.start_scenario_enu_m == pytest.approx((1.0, 0.0, 0.0)) and plan.transfer is not None


def test_ardupilot_in_guided_is_not_pre_streamed():
    v = VehicleAtStart((0.0, 0.0, 0.0), 0.0, True, int(CopterMode.GUIDED), mav.MAV_LANDED_STATE_IN_AIR)
    plan = make_plan(CFG, S, ARDUPILOT, v)
    assert not plan.prestream and plan.engage_steps == (EngageStep.OFFBOARD,)


def test_a_vehicle_armed_in_offboard_is_refused():
    v = VehicleAtStart((0.0, 0.0, 0.0), 0.0, True, PX4_OFFBOARD, mav.MAV_LANDED_STATE_IN_AIR)
    assert "already armed in OFFBOARD" in (make_plan(CFG, S, PX4, v).refusal or "")


# ---- monitor -----------------------------------------------------------------------------------

MONITOR = Monitor(PX4, telemetry_max_age_s=0.2, heartbeat_timeout_s=0.5)


def tick(now, st, fresh=True, hb=None, **kw) -> Tick:
    return Tick(now, st, fresh, heartbeat(PX4_OFFBOARD, rx_s=now - 0.05) if hb is None else hb, **kw)


def test_monitor_quiet_when_all_is_well():
    assert MONITOR.check(tick(10.0, state(9.99)), engaged_since_s=5.0) is None


def test_monitor_lost_heartbeat_and_closed_link():
    found = MONITOR.check(tick(10.0, state(9.99), hb=heartbeat(PX4_OFFBOARD, rx_s=9.4)), None)
    assert found is not None and found.fault is Fault.LOST_HEARTBEAT and found.last_good_mono_s == 9.4
    assert "no HEARTBEAT for 0.60 s (limit 0.5 s)" in found.detail
    found = MONITOR.check(tick(10.0, state(9.99), link_closed=True), None)
    assert found is not None and found.fault is Fault.LOST_HEARTBEAT and "closed" in found.detail
    found = MONITOR.check(tick(10.0, state(9.99), link_error="link failed: reset"), None, "SIGINT")
    assert found is not None and found.fault is Fault.LOST_HEARTBEAT and found.detail == "link failed: reset"


def test_monitor_signal():
    found = MONITOR.check(tick(10.0, state(9.99)), None, "SIGTERM")
    assert found is not None and found.fault is Fault.INTERRUPTED and found.detail == "SIGTERM received"


def test_monitor_stale_telemetry():
    found = MONITOR.check(tick(10.0, state(9.9), fresh=False), None)
    assert found is not None and found.fault is Fault.STALE_TELEMETRY and found.last_good_mono_s == 9.9
    found = MONITOR.check(tick(10.0, state(9.7)), None)
    assert found is not None and found.fault is Fault.STALE_TELEMETRY and "0.300 s old" in found.detail
    found = MONITOR.check(tick(10.0, None, fresh=False), None)
    assert found is not None and found.fault is Fault.STALE_TELEMETRY and found.last_good_mono_s is None


def test_monitor_left_offboard_after_the_grace_period_only():
    posctl = heartbeat(PX4_POSCTL, rx_s=9.95)
    assert MONITOR.check(tick(10.0, state(9.99), hb=posctl), engaged_since_s=9.8) is None  # may predate the switch
    assert MONITOR.check(tick(10.0, state(9.99), hb=posctl), engaged_since_s=None) is None  # not engaged yet
    found = MONITOR.check(tick(10.0, state(9.99), hb=posctl), engaged_since_s=9.0)
    assert found is not None and found.fault is Fault.LEFT_OFFBOARD and "POSCTL" in found.detail
    disarmed = heartbeat(PX4_OFFBOARD, armed=False, rx_s=9.95)
    found = MONITOR.check(tick(10.0, state(9.99), hb=disarmed), engaged_since_s=9.0)
    assert found is not None and found.detail == "vehicle disarmed"


def test_monitor_left_offboard_within_the_grace_once_the_switch_was_seen():
    """A heartbeat after the engage that shows OFFBOARD ends the grace: a mode change right after
    it is real (a ground station switching to Land at once), not a heartbeat from before."""
    monitor = Monitor(PX4, telemetry_max_age_s=0.2, heartbeat_timeout_s=0.5)
    assert monitor.check(tick(9.92, state(9.91), hb=heartbeat(PX4_OFFBOARD, rx_s=9.9)), engaged_since_s=9.8) is None
    found = monitor.check(tick(9.97, state(9.96), hb=heartbeat(PX4_POSCTL, rx_s=9.95)), engaged_since_s=9.8)
    assert found is not None and found.fault is Fault.LEFT_OFFBOARD and "POSCTL" in found.detail
    # a new engage starts a new grace
    assert monitor.check(tick(10.5, state(10.49), hb=heartbeat(PX4_POSCTL, rx_s=10.45)), engaged_since_s=10.4) is None


def test_monitor_vehicle_clock_going_back():
    assert Monitor.vehicle_clock(None, 10.0) is None and Monitor.vehicle_clock(10.0, 10.0) is None
    found = Monitor.vehicle_clock(10.5, 10.4)
    assert found is not None and found.fault is Fault.STALE_TELEMETRY and "clock went back by 0.100 s" in found.detail


# ---- engage ------------------------------------------------------------------------------------


class ScriptedLink:
    """What the engage sequencer uses of the link (its command client, the vehicle's heartbeat,
    the vehicle's texts): commands answered by the test."""

    def __init__(self):
        self.sent: list[Command] = []
        self.vehicle = heartbeat(PX4_HOLD, armed=False)
        self.texts: list[str] = []
        self.commands = self.connection = self.telemetry = self

    def arm(self, arm: bool = True) -> Command:
        return self._command("ARM" if arm else "DISARM")

    def set_mode(self, custom_mode: int) -> Command:
        return self._command(f"SET_MODE {PX4.mode_name(custom_mode)}")

    def _command(self, name: str) -> Command:
        cmd = Command(0, (), name, first_sent_s=len(self.sent), attempts=1)
        self.sent.append(cmd)
        return cmd

    def recent_text(self, since_s: float) -> list[str]:
        return self.texts

    def signing_hint(self) -> str:
        return ""


def answer(cmd: Command, mav_result: int, at_s: float = 0.0) -> None:
    cmd.result, cmd.mav_result, cmd.ack_s = CommandResult.of_ack(mav_result), mav_result, at_s


def sequencer(steps=(EngageStep.ARM, EngageStep.OFFBOARD)) -> tuple[Engage, ScriptedLink, Journal]:
    link, journal = ScriptedLink(), Journal(lambda: 0.0)
    return Engage(link, PX4, steps, journal), link, journal  # type: ignore[arg-type]


def test_engage_sends_the_steps_in_order_each_after_the_previous_is_accepted():
    engage, link, _ = sequencer()
    assert engage.step(0.0) is False and [c.name for c in link.sent] == ["ARM"] and engage.armed_by_us
    assert engage.step(0.01) is False and len(link.sent) == 1  # waiting for the ACK
    answer(link.sent[0], mav.MAV_RESULT_ACCEPTED, 0.02)
    assert engage.step(0.03) is True and link.sent[1].name == "SET_MODE OFFBOARD"  # the flight starts
    assert engage.check(0.04) is None and engage.confirmed_s is None
    answer(link.sent[1], mav.MAV_RESULT_ACCEPTED, 0.05)
    assert engage.check(0.06) is Answer.CONFIRMED and engage.confirmed_s == 0.05 and engage.attempts == 1
    assert engage.check(0.07) is None  # answered once


def test_a_temporarily_rejected_last_step_calls_the_flight_off_and_is_sent_again():
    engage, link, journal = sequencer((EngageStep.OFFBOARD,))
    assert engage.step(0.0) is True
    answer(link.sent[0], mav.MAV_RESULT_TEMPORARILY_REJECTED)
    assert engage.check(0.1) is Answer.RETRY
    assert engage.step(0.2) is False and len(link.sent) == 1  # not before the command's retry interval
    assert engage.step(0.1 + link.sent[0].retry_s) is True and len(link.sent) == 2
    assert any("temporarily rejected; retrying" in e.text for e in journal.events)


def test_a_refusal_ends_with_the_vehicles_reason():
    engage, link, _ = sequencer()
    engage.step(0.0)
    link.texts.append("Arming denied: not allowed in Land mode")
    answer(link.sent[0], mav.MAV_RESULT_DENIED)
    with pytest.raises(Abort) as exc:
        engage.step(0.1)
    assert exc.value.outcome is Outcome.REFUSED
    assert exc.value.reason == 'vehicle refused to arm: ARM: DENIED (PX4: "Arming denied: not allowed in Land mode")'


def test_an_unanswered_step_the_heartbeat_shows_taken_is_confirmed():
    engage, link, journal = sequencer((EngageStep.ARM, EngageStep.OFFBOARD))
    engage.step(0.0)
    link.sent[0].result = CommandResult.TIMED_OUT
    link.vehicle = heartbeat(PX4_HOLD, armed=True)
    assert engage.step(2.0) is True
    assert any("no ACK, confirmed by the heartbeat" in e.text for e in journal.events)


# ---- the flying phases -------------------------------------------------------------------------


def control(plan_vehicle: VehicleAtStart, step_fn=outer_step, settings=S) -> FlightControl:
    model = ThrustModel(CFG.model.mass_kg, CFG.model.gravity_m_s2, 0.5)
    rng = thrust_range(model, CFG.limits.thrust_min_n, CFG.limits.thrust_max_n)
    plan = make_plan(CFG, settings, PX4, plan_vehicle)
    return FlightControl(CFG, settings, plan, model, rng, step_fn, Journal(lambda: 0.0))


AIRBORNE = VehicleAtStart((0.0, 0.0, 0.0), 0.0, True, PX4_HOLD, mav.MAV_LANDED_STATE_IN_AIR)


def test_the_adaptive_laws_integrate_the_vehicle_time_between_states():
    dts: list[float] = []

    def recording_step(st, ref, params, adaptive, dt):
        dts.append(dt)
        return outer_step(st, ref, params, adaptive, dt)

    fc = control(AIRBORNE, recording_step)
    assert fc.start(state(10.0))[0] is Phase.SCENARIO
    for t in (10.0, 10.01, 10.01, 10.5):
        step = fc.step(state(t), Phase.SCENARIO, t)
        assert step.fault is None and step.setpoint is not None
    # the first step: the nominal period; the same sample twice: nothing elapsed; a gap: capped
    assert dts == pytest.approx([0.01, 0.01, 0.0, S.telemetry_max_age_s])


def test_the_scenario_finishes_after_its_duration():
    fc = control(AIRBORNE)
    fc.start(state(0.0))
    assert not fc.step(state(0.99), Phase.SCENARIO, 0.99).finished
    last = fc.step(state(1.0), Phase.SCENARIO, 1.0)
    assert last.finished and last.record is not None and last.record.t_flight_s == 1.0


def test_a_take_off_transfers_settles_then_flies_the_scenario():
    landed = VehicleAtStart((0.0, 0.0, 0.0), 0.0, False, PX4_HOLD, mav.MAV_LANDED_STATE_ON_GROUND)
    fc = control(landed)
    phase, text = fc.start(state(0.0))
    assert phase is Phase.TRANSFER and "transfer to the initial position" in text
    transfer = fc.plan.transfer
    assert transfer is not None
    at_initial = tuple(o + i for o, i in zip(fc.plan.origin_enu_m, CFG.initial_position_enu_m))
    t = transfer.duration_s
    step = fc.step(state(t, at_initial), phase, t)
    assert step.phase is Phase.SETTLE and step.notes == ("transfer done, settling",)
    while step.phase is Phase.SETTLE:
        t += 0.1
        step = fc.step(state(t, at_initial), step.phase, t)
    assert step.phase is Phase.SCENARIO and fc.scenario_t0_s == pytest.approx(transfer.duration_s + 0.5, abs=0.11)
    assert step.record is not None and step.record.phase is Phase.SCENARIO


def test_a_state_outside_the_bounds_is_a_fault_with_its_record():
    fc = control(AIRBORNE)
    fc.start(state(0.0))
    step = fc.step(state(0.01, (2.5, 0.0, 0.0)), Phase.SCENARIO, 0.01)
    assert step.fault is not None and step.fault.fault is Fault.OUT_OF_BOUNDS and step.setpoint is None
    assert step.record is not None and step.record.pos_enu_m[0] == 2.5


# ---- the failsafe's action ---------------------------------------------------------------------


class GroundedLink(ScriptedLink):
    """An armed vehicle whose autopilot still reports it landed (its land detector lags a take-off)."""

    def __init__(self):
        super().__init__()
        self.vehicle = heartbeat(PX4_OFFBOARD, armed=True)
        self.status = self  # telemetry.status.landed_state
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND


@pytest.mark.parametrize(("height_m", "disarms"), [(0.02, True), (None, True), (0.4, False)])
def test_a_failsafe_disarms_only_a_vehicle_still_on_the_ground(height_m, disarms):
    link, journal = GroundedLink(), Journal(lambda: 0.0)
    handover = Handover(link, PX4, S, journal, lambda: False, ChangedParams(link, journal))  # type: ignore[arg-type]
    found = FaultFound(Fault.NON_FINITE, "injected")
    report, sent = handover.act_on_fault(found, Phase.TRANSFER, 0.0, True, True, height_m)
    if disarms:
        assert [c.name for c in link.sent] == ["DISARM"] and sent is None
        assert report.action == "stopped streaming; still on the ground: disarm sent"
    else:  # lifting: the autopilot's landed state lags, the vehicle is held, never dropped
        assert [c.name for c in link.sent] == ["SET_MODE AUTO.LOITER"] and sent is not None
        assert report.action == "stopped streaming, sent AUTO.LOITER"
