"""A ground station on a real autopilot while the runner flies it: through the runner's forward
(`--gcs URL`: it receives the vehicle's messages and its mode change goes through), and on the
vehicle's own second link (PX4's GCS link, ArduPilot's SERIAL1). Either way the runner sees the
vehicle leave its offboard mode, stops streaming and commands nothing more; the vehicle ends in
the ground station's mode."""

from __future__ import annotations

import socket
import time

import pytest

from sitl.autopilots import LOOPBACK
from sitl.flights import HOLD_MODE, OFFBOARD_MODE, after, fly_args, wait_in_flight
from sitl.peer import SecondLink

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

KINDS = ["px4", "ardupilot"]
SETTLE_AFTER_S = 5.0  # how long the vehicle is watched after the runner let go


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def assert_handed_over(run, link, kind: str, since: float) -> None:
    """The runner reported the vehicle leaving its offboard mode (exit 5, left_offboard), and the
    vehicle stays in the ground station's hold mode, armed, in the air."""
    summary = run.summary
    assert run.rc == 5, run.describe()
    assert summary["failsafe"] is not None and summary["failsafe"]["fault"] == "left_offboard", run.describe()
    assert HOLD_MODE[kind] in summary["reason"], summary["reason"]
    link.wait(lambda: False, SETTLE_AFTER_S)
    seen = after(link, since)
    assert seen.final_mode == HOLD_MODE[kind], f"vehicle ended in {seen.final_mode} ({seen.modes})"
    assert OFFBOARD_MODE[kind] not in seen.modes[1:], f"the vehicle went back to offboard: {seen.modes}"
    assert seen.final_armed is True and seen.final_height_m > 1.0, seen
    assert seen.fastest_descent_m_s < 1.0, seen


@pytest.mark.parametrize("kind", KINDS)
def test_gcs_forward_watches_and_takes_over(sitl, kind):
    ap = sitl.start(kind)
    watch = sitl.link(ap)  # the truth about the vehicle's mode, on its own second link
    port = free_udp_port()
    gcs = SecondLink(kind, f"udpin:{LOOPBACK}:{port}", ap.sysid, source_system=255)
    sitl.links.append(gcs)
    run = sitl.run(fly_args(ap, "--preset", "hover", "--gcs", f"udpout:{LOOPBACK}:{port}"))
    gcs.open(timeout_s=90)  # the runner forwards once it has connected
    assert wait_in_flight(watch, run, kind, 4.0, 120, also=(gcs,)), f"never in flight: {run.describe()}"
    assert gcs.counts.get("HEARTBEAT", 0) > 0 and gcs.counts.get("ATTITUDE_QUATERNION", 0) > 0, gcs.counts

    t_switch = time.monotonic()
    ack = gcs.set_mode(HOLD_MODE[kind])
    assert ack is not None and ack.result == 0, f"mode change through the forward: {ack}"
    run.wait(watch)
    assert_handed_over(run, watch, kind, t_switch)
    forwarded = run.summary["gcs"]
    assert forwarded["to_gcs"] > 100 and forwarded["to_vehicle"] >= 1, forwarded


@pytest.mark.parametrize("kind", KINDS)
def test_gcs_on_second_link_takes_over(sitl, kind):
    ap = sitl.start(kind)
    gcs = sitl.link(ap, source_system=255)
    run = sitl.run(fly_args(ap, "--preset", "hover"))
    assert wait_in_flight(gcs, run, kind, hold_s=4.0, timeout_s=120), f"never in flight: {run.describe()}"
    t_switch = time.monotonic()
    ack = gcs.set_mode(HOLD_MODE[kind])
    assert ack is not None and ack.result == 0, f"mode change on the second link: {ack}"
    run.wait(gcs)
    assert_handed_over(run, gcs, kind, t_switch)
