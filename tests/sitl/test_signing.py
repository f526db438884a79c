"""MAVLink 2 signing (`--signing-key HEX`) on the real autopilots.

ArduPilot: the key is installed with SETUP_SIGNING (GCS_Signing.cpp: refused while armed, stored,
active at once on every link). Its SERIAL0 (channel 0) always accepts unsigned frames as "the
secure channel", so the runner flies on SERIAL1, where ArduPilot takes signed frames only: a
completed flight there means both directions were signed with the key. A watcher with the key
sees it on SERIAL2.

PX4: this build has no MAVLink signing at all (no MAV_SIGN_CFG parameter, no SETUP_SIGNING
handler in src/modules/mavlink): the test asserts that, and that a runner given a key hears
nothing it accepts and flies nothing (exit 3).
"""

from __future__ import annotations

import time

import pytest

from sitl.flights import fly_args, wait_in_flight

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

KEY_HEX = "5a" * 8 + "0123456789abcdef" * 3
KEY = bytes.fromhex(KEY_HEX)
SIGNING_EPOCH_S = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01 UTC


def signed(msg) -> bool:
    """Does the frame carry a signature (MAVLink 2, incompat flag 1)? (pymavlink's `_signed` is
    True only for a signature it checked against its own key.)"""
    buf = msg.get_msgbuf()
    return len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)


def test_signed_flight_ardupilot(sitl):
    ap = sitl.start("ardupilot")
    setup = sitl.link(ap)  # SERIAL1, unsigned
    stamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
    setup.conn.mav.setup_signing_send(ap.sysid, 1, KEY, stamp)
    signed_hb = setup.recv("HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1 and signed(m))
    assert signed_hb is not None, "ArduPilot does not sign its frames after SETUP_SIGNING"
    assert setup.param("FRAME_CLASS", timeout_s=3) is None, "ArduPilot answered an unsigned request on SERIAL1"
    setup.close()

    watch = sitl.link(ap, url=ap.third, signing_key=KEY)  # SERIAL2, signed
    assert watch.param("FRAME_CLASS") is not None, "no answer to a signed request"
    serial1 = f"tcp:127.0.0.1:{ap.ports['serial1']}"
    run = sitl.run(fly_args(ap, "--preset", "hover", "--signing-key", KEY_HEX, connect=serial1))
    assert wait_in_flight(watch, run, "ardupilot", hold_s=1.0, timeout_s=150), f"never in flight: {run.describe()}"
    run.wait(watch)
    summary = run.summary
    assert run.rc == 0 and summary["outcome"] == "completed", run.describe()
    counters = summary["info"]["link_counters"]
    assert counters["unsigned_rejected"] == 0 and counters["signed_unchecked"] == 0, counters


def test_px4_has_no_signing(sitl):
    ap = sitl.start("px4")
    link = sitl.link(ap)
    assert link.param("MAV_SIGN_CFG") is None, "this PX4 has MAV_SIGN_CFG: give it a signed-flight test"
    link.conn.mav.setup_signing_send(ap.sysid, 1, KEY, int((time.time() - SIGNING_EPOCH_S) * 1e5))
    hb = link.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1)
    assert hb is not None and not signed(hb), "PX4 signs after SETUP_SIGNING: give it a signed-flight test"
    run = sitl.run(fly_args(ap, "--preset", "hover", "--signing-key", KEY_HEX), timeout_s=90)
    run.wait(link)
    summary = run.summary
    assert run.rc == 3, run.describe()
    assert summary["outcome"] == "no_connection", run.describe()
    assert summary["info"]["link_counters"]["unsigned_rejected"] > 0
    assert "the vehicle does not sign" in summary["reason"], summary["reason"]
    assert not any(b.armed for b in link.beats), "PX4 armed for a runner it could not hear"
