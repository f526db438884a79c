"""Faults in flight on a real autopilot, watched on a second link of our own:

- the runner killed (SIGKILL, by its PID): nothing of ours can act; the autopilot's own
  offboard-loss action takes over (PX4: COM_OF_LOSS_T, then its failsafe leaves OFFBOARD;
  ArduPilot: GUID_TIMEOUT, then GUIDED_NOGPS levels the vehicle and holds its altitude);
- the link frozen (a proxy between the runner and the autopilot that stops carrying anything):
  the runner's stale-telemetry failsafe fires and it stops, and the autopilot's own loss action
  takes over as above;
- (the ground station taking over is in test_gcs.py).

"Not falls": the vehicle never descends faster than a landing does and, when it is not landed
and disarmed, stays in the air.
"""

from __future__ import annotations

import signal
import time

import pytest

from sitl.flights import OFFBOARD_MODE, TcpFreezer, UdpFreezer, after, fly_args, wait_in_flight

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

KINDS = ["px4", "ardupilot"]
WATCH_AFTER_S = 15.0
PX4_TAKEOVER_S = 4.0  # COM_OF_LOSS_T (1 s) and PX4's failsafe hold-off, with margin
PX4_OWN_MODES = ("AUTO.LOITER", "AUTO.LAND", "AUTO.RTL", "POSCTL", "ALTCTL")
MAX_DESCENT_M_S = 2.0  # faster than any landing: a fall


def assert_autopilot_took_over(link, kind: str, t_fault: float) -> None:
    seen = after(link, t_fault)
    print(f"{kind} after the fault: {seen}")
    assert seen.fastest_descent_m_s < MAX_DESCENT_M_S, f"fell: {seen}"
    assert seen.landed or (seen.final_armed and seen.lowest_height_m > 0.5), f"neither in the air nor landed: {seen}"
    if kind == "px4":
        left = [b for b in link.beats if b.t >= t_fault and b.mode != OFFBOARD_MODE[kind]]
        assert left, f"PX4 stayed in OFFBOARD: {seen.modes}"
        assert left[0].t - t_fault < PX4_TAKEOVER_S, f"PX4 left OFFBOARD {left[0].t - t_fault:.1f} s after the fault"
        own = seen.armed_modes[1:]  # after OFFBOARD, while armed
        assert own and all(m in PX4_OWN_MODES for m in own), f"PX4's modes after the fault: {seen.armed_modes}"
    else:
        # ArduPilot's loss action keeps GUIDED_NOGPS: level, climb rate zero (GUID_TIMEOUT, 3 s)
        assert seen.final_armed is True and seen.final_mode == OFFBOARD_MODE[kind], seen
        heights = [p.z_up_m for p in link.positions if p.t >= t_fault]
        assert max(heights) - min(heights) < 1.0, f"altitude not held: {min(heights):.2f} .. {max(heights):.2f} m"


@pytest.mark.parametrize("kind", KINDS)
def test_runner_killed_autopilot_takes_over(sitl, kind):
    ap = sitl.start(kind)
    link = sitl.link(ap)
    run = sitl.run(fly_args(ap, "--preset", "hover"))
    assert wait_in_flight(link, run, kind, hold_s=3.0, timeout_s=120), f"never in flight: {run.describe()}"
    t_kill = time.monotonic()
    run.kill(signal.SIGKILL)
    run.wait(link)
    assert run.rc == -signal.SIGKILL
    link.wait(lambda: False, WATCH_AFTER_S)
    assert_autopilot_took_over(link, kind, t_kill)


@pytest.mark.parametrize("kind", KINDS)
def test_link_frozen_both_failsafes(sitl, kind):
    ap = sitl.start(kind)
    link = sitl.link(ap)
    if kind == "px4":
        proxy = UdpFreezer(ap.ports["client"], ap.ports["api"]).start()
    else:
        proxy = TcpFreezer(ap.ports["serial0"]).start()
    sitl.on_teardown(proxy.close)
    run = sitl.run(fly_args(ap, "--preset", "hover", connect=proxy.connect))
    assert wait_in_flight(link, run, kind, hold_s=3.0, timeout_s=120), f"never in flight: {run.describe()}"
    t_freeze = time.monotonic()
    proxy.freeze()
    run.wait(link)
    summary = run.summary
    assert run.rc == 5, run.describe()
    failsafe = summary["failsafe"]
    assert failsafe is not None and failsafe["fault"] in ("stale_telemetry", "lost_heartbeat"), failsafe
    assert failsafe["detected_s"] is not None
    link.wait(lambda: False, max(0.0, WATCH_AFTER_S - (time.monotonic() - t_freeze)))
    assert_autopilot_took_over(link, kind, t_freeze)
    assert proxy.passed["dropped"] > 0
