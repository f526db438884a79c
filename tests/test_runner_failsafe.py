"""Each failsafe of the runner against the simulated vehicle (its own process on loopback), with a
fault-injecting UDP proxy in between: stale telemetry, a lost heartbeat, the vehicle leaving
OFFBOARD, a state outside the bounds' domain, a non-finite command. Each must lead to its defined
action, logged, within 0.5 s of the fault becoming detectable. Wall-clock margins hold through a
host stall of 100 ms; the measured latencies are printed by benchmarks/bench_runner.py. Ctrl-C /
SIGTERM are in test_cli_runner.py (they need the CLI's process)."""

from __future__ import annotations

import math
import threading
import time

import pytest
from runner_support import MSG_HEARTBEAT, MSG_ODOMETRY, FaultProxy, all_finite, wait_until, write_config

from offboard.config import loading as config
from offboard.control.outer_loop import outer_step
from offboard.control.types import AttitudeThrustCommand
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.mav import mavlink
from offboard.link.modes import PX4_HOLD, PX4_POSCTL, px4_split_custom_mode
from offboard.runner import Fault, Outcome, Pacing, Phase, Runner, RunnerSettings
from sim.vehicle_process import SimVehicle, free_port

pytestmark = pytest.mark.timeout(90)

MAX_AGE_S = 0.2
ACTION_WITHIN_S = 0.5  # detection -> action: taken in the detecting cycle, measured in benchmarks/
HEARTBEAT_TIMEOUT_S = 1.2
RUNNER = dict(
    telemetry_max_age_s=MAX_AGE_S, heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S, end_action="hold", failsafe_action="hold"
)


class Flight:
    """A runner flying the vehicle through the proxy; `trigger(proxy)` is called 1 s into the
    scenario (in another thread), its monotonic time kept in `t_fault`."""

    def __init__(self, tmp_path, trigger=None, lockstep=False, step_fn=outer_step, duration_s=20.0, **sections):
        runner = dict(RUNNER, **sections.pop("runner", {}))
        self.cfg_path = write_config(tmp_path / "flight.toml", runner=runner, **sections)
        self.cfg = config.load(self.cfg_path, "best")
        self.trigger = trigger
        self.lockstep = lockstep
        self.step_fn = step_fn
        self.duration_s = duration_s
        self.t_fault: float | None = None

    def fly(self):
        port = free_port()
        with (
            FaultProxy(port) as proxy,
            SimVehicle(
                "px4",
                self.cfg_path,
                "best",
                spawn="hover",
                lockstep=self.lockstep,
                udp_target_port=proxy.vehicle_side_port,
            ) as vehicle,
        ):
            link = Link(parse_endpoint(f"udpin:127.0.0.1:{port}"))
            pacing = Pacing.LOCKSTEP if self.lockstep else Pacing.REALTIME
            settings = RunnerSettings.from_config(self.cfg, pacing=pacing, duration_s=self.duration_s)
            runner = Runner(self.cfg, settings, link, step_fn=self.step_fn)
            if self.trigger is not None:

                def watch():
                    if wait_until(lambda: runner.phase is Phase.SCENARIO, 30.0):
                        time.sleep(1.0)
                        self.t_fault = time.monotonic()
                        self.trigger(proxy)

                threading.Thread(target=watch, daemon=True).start()
            try:
                result = runner.run()
            finally:
                link.close()
            t_end = time.monotonic()
            wait_until(lambda: proxy.modes_after(t_end), 2.5)  # the vehicle's next heartbeat (1 Hz)
            self.proxy, self.runner, self.vehicle_output = proxy, runner, vehicle.output()
        self.result = result
        return result

    def abs_time(self, rel_s: float) -> float:
        return self.result.t0_monotonic_s + rel_s

    def rel_time(self, t_mono: float) -> float:
        return t_mono - self.result.t0_monotonic_s


def assert_stopped_streaming(flight: Flight):
    """No setpoint reached the vehicle after the action (one in flight on the wire allowed)."""
    t_action = flight.abs_time(flight.result.fault.action_s)
    assert flight.proxy.setpoints_after(t_action + 0.005) <= 1


def test_stale_telemetry_commands_hold(tmp_path):
    flight = Flight(tmp_path, trigger=lambda proxy: proxy.drop_from_vehicle.add(MSG_ODOMETRY))
    result = flight.fly()
    f = result.fault
    assert result.outcome is Outcome.FAILSAFE and result.exit_code == 5
    assert f.fault is Fault.STALE_TELEMETRY and f.phase == "scenario"
    fault_rel = flight.rel_time(flight.t_fault)
    assert MAX_AGE_S - 0.02 <= f.detected_s - fault_rel <= MAX_AGE_S + 0.5
    assert f.latency_s < ACTION_WITHIN_S  # the action is taken in the cycle that detects it
    assert "AUTO.LOITER" in f.action and f.confirmed
    assert_stopped_streaming(flight)
    assert PX4_HOLD in flight.proxy.modes_after(flight.abs_time(f.action_s))
    assert any(e.kind == "failsafe" and "stale_telemetry" in e.text for e in result.events)


def test_lost_heartbeat_stops_streaming(tmp_path):
    flight = Flight(tmp_path, trigger=lambda proxy: proxy.drop_from_vehicle.add(MSG_HEARTBEAT))
    result = flight.fly()
    f = result.fault
    assert result.outcome is Outcome.FAILSAFE
    assert f.fault is Fault.LOST_HEARTBEAT
    # the vehicle agreed to 10 Hz heartbeats: the timeout is 0.5 s, not the configured 1.2 s
    limit = flight.result.info["heartbeat_timeout_s"]
    assert flight.result.info["heartbeat_hz"] == 10.0 and limit == 0.5
    # detected once the last heartbeat is older than the limit, and acted on at once
    assert limit <= f.detected_s - f.last_good_s <= limit + 0.3
    assert f.detected_s - flight.rel_time(flight.t_fault) <= limit + 0.3
    assert f.latency_s < ACTION_WITHIN_S
    assert f.action.startswith("stopped streaming") and "best effort" in f.action
    assert_stopped_streaming(flight)
    # the proxy still sees the vehicle's heartbeats (it drops them after reading): our best-effort
    # hold command got through
    assert PX4_HOLD in flight.proxy.modes_after(flight.abs_time(f.action_s))


def _posctl_command() -> bytes:
    m = mavlink()
    gcs = m.MAVLink(None, srcSystem=250, srcComponent=190)
    main, sub = px4_split_custom_mode(PX4_POSCTL)
    return gcs.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0).pack(gcs)


def test_vehicle_leaving_offboard_stops_streaming(tmp_path):
    flight = Flight(tmp_path, trigger=lambda proxy: proxy.inject_to_vehicle(_posctl_command()))
    result = flight.fly()
    f = result.fault
    assert result.outcome is Outcome.FAILSAFE
    assert f.fault is Fault.LEFT_OFFBOARD and "POSCTL" in f.detail
    # visible at the next heartbeat (10 Hz), acted on at once
    assert f.detected_s - flight.rel_time(flight.t_fault) <= 0.5
    assert f.detected_s - f.last_good_s < 0.3
    assert f.action == "stopped streaming"  # someone else has the vehicle: no command from us
    assert_stopped_streaming(flight)
    after = flight.proxy.modes_after(flight.abs_time(f.action_s))
    assert after and all(m == PX4_POSCTL for m in after)


def test_state_outside_the_bounds_domain_commands_hold(tmp_path):
    # a force disturbance that grows past what 45 degrees of tilt can hold pushes the vehicle out of
    # the bounds: the barrier law has no answer outside its domain
    flight = Flight(
        tmp_path,
        lockstep=True,
        duration_s=30.0,
        plant=dict(
            force_disturbance_bias_n=[0.0, 0.0, 0.0],
            force_disturbance_amplitude_n=[80.0, 0.0, 0.0],
            force_disturbance_omega_rad_s=0.05,
        ),
    )
    result = flight.fly()
    f = result.fault
    assert result.outcome is Outcome.FAILSAFE
    assert f.fault is Fault.OUT_OF_BOUNDS and "bounds" in f.detail
    assert f.latency_s < ACTION_WITHIN_S and f.confirmed and "AUTO.LOITER" in f.action
    assert_stopped_streaming(flight)
    last = result.rows[-1]
    assert last.pos_enu_m[0] > 0.9 * flight.cfg.bounds.upper_m[0]  # x was at the upper bound when it ended
    assert last.phase is Phase.SCENARIO and math.isnan(last.thrust_n)  # its state, no command


def test_non_finite_command_is_never_sent(tmp_path):
    calls = {"n": 0}

    def failing_step(state, ref, params, adaptive, dt):
        calls["n"] += 1
        cmd, adaptive, diag = outer_step(state, ref, params, adaptive, dt)
        if calls["n"] > 150:
            cmd = AttitudeThrustCommand(math.nan, cmd.R_enu_from_flu_d, cmd.rate_flu_rad_s_d)
        return cmd, adaptive, diag

    flight = Flight(tmp_path, lockstep=True, step_fn=failing_step)
    result = flight.fly()
    f = result.fault
    assert result.outcome is Outcome.FAILSAFE
    assert f.fault is Fault.NON_FINITE and "non-finite" in f.detail
    assert f.latency_s < ACTION_WITHIN_S and f.confirmed
    sent = flight.proxy.setpoints
    assert len(sent) > 150 and all(all_finite(v) for _, v in sent)
    assert_stopped_streaming(flight)


def test_vehicle_closing_the_tcp_link_stops_streaming(tmp_path):
    """ArduPilot over TCP: the vehicle process dies mid-flight; EOF is a lost link, at once."""
    cfg_path = write_config(tmp_path / "ap.toml", runner=RUNNER)
    cfg = config.load(cfg_path, "best")
    with SimVehicle("ardupilot", cfg_path, "best", spawn="hover", lockstep=False) as vehicle:
        link = Link(parse_endpoint(vehicle.connect))
        runner = Runner(cfg, RunnerSettings.from_config(cfg, duration_s=20.0), link)
        killed = {}

        def kill():
            if wait_until(lambda: runner.phase is Phase.SCENARIO, 30.0):
                time.sleep(1.0)
                killed["t"] = time.monotonic()
                vehicle.stop()

        threading.Thread(target=kill, daemon=True).start()
        try:
            result = runner.run()
        finally:
            link.close()
    f = result.fault
    assert result.outcome is Outcome.FAILSAFE and f.fault is Fault.LOST_HEARTBEAT
    assert f.detected_s - (killed["t"] - result.t0_monotonic_s) < 0.5 + 0.3
    assert f.latency_s < ACTION_WITHIN_S and f.action.startswith("stopped streaming")
