"""The tier's launcher on the real simulators: two instances at once on distinct instance numbers,
ports and system ids; PX4's GCS link answering the peer that talked to it (and no longer sending
to 14550); a stop that leaves nothing running and PX4's lock released."""

from __future__ import annotations

import os
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl import autopilots
from sitl.autopilots import LOOPBACK

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_two_instances_distinct_and_stopped(sitl, kind):
    a, b = sitl.start(kind), sitl.start(kind)
    assert a.instance != b.instance and a.sysid != b.sysid
    assert a.connect != b.connect and a.second != b.second
    for ap in (a, b):
        link = sitl.link(ap)
        assert link.beats and link.sysid == ap.sysid
        link.close()
    pids = [a.proc.pid, b.proc.pid]
    for ap in (a, b):
        ap.stop()
    assert all(gone(pid) for pid in pids)
    if kind == "px4":
        assert autopilots.px4_lock_holder(a.instance) is None and autopilots.px4_lock_holder(b.instance) is None
    assert all(autopilots.instance_free(kind, ap.instance) for ap in (a, b))


def test_px4_gcs_link_answers_its_peer_only(sitl):
    """Every PX4 instance on the machine sends its GCS link to 14550 until a peer talks to it: only
    the frames of this test's instance (its sysid) are counted, so that another PX4 running beside
    the test (another user's, another test's) does not count against it."""
    if not autopilots.udp_free(14550):
        pytest.skip("UDP 14550 is taken by another program: cannot watch what PX4 sends there")
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind((LOOPBACK, 14550))
    listener.setblocking(False)
    sitl.on_teardown(listener.close)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True

    def drained(sysid: int) -> int:
        """Frames from `sysid` that arrived on 14550 since the last call."""
        n = 0
        while True:
            try:
                data = listener.recv(65535)
            except BlockingIOError:
                return n
            n += sum(1 for m in parser.parse_buffer(data) or [] if m.get_srcSystem() == sysid)

    ap = sitl.start("px4")
    time.sleep(2.0)
    assert drained(ap.sysid) > 0, "PX4's GCS link sent nothing to 14550 before a peer talked to it"
    link = sitl.link(sitl.autopilots[0])  # udpout to 18570+N, heartbeats first
    drained(ap.sysid)
    link.wait(lambda: False, 2.0)
    assert drained(ap.sysid) == 0, "PX4 still sends to 14550 after a peer talked to it"
    assert sum(link.counts.values()) > 100, link.counts
