"""The autopilot's own offboard-loss failsafe, checked before arming (issue 17). A stranger sets
COM_OF_LOSS_T (PX4) or GUID_TIMEOUT (ArduPilot) on the vehicle before the flight so that, once
the runner dies, the vehicle would fly its last setpoint on: each such setting is refused in
set-up with its reason in one line (exit 4), before anything is armed or streamed; the defaults
fly, and summary.json carries what was read. The simulated vehicle takes PARAM_SET as the real
SITLs were measured to (sim/params.py) and acts on the values as they do. Loopback only, the
vehicles on free ports, stopped by their own PID (SimVehicle)."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import time

import pytest
from runner_support import PAPER, ROOT, FaultProxy, write_config

from offboard.config import loading as config
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.mav import mavutil
from offboard.link.modes import PX4_OFFBOARD, PX4_POSCTL, CopterMode, Px4MainMode
from offboard.records.flight_log import write_records
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from offboard.runner.loss_failsafe import LOSS_TIMEOUT_MAX_S, judge_ardupilot, judge_px4
from offboard.runner.outcome import EXIT_CODES
from sim.personality_ardupilot import guided_timeout_ms
from sim.personality_px4 import px4_offboard_timeout_us
from sim.testing import (
    VehicleThread,
    command_ack,
    q_of_euler_ned,
    set_attitude_target,
    until,
    wait_heartbeat,
    wait_msg,
)
from sim.vehicle_process import SimVehicle, free_port

pytestmark = pytest.mark.timeout(60)

mav = mavutil().mavlink
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED
F32, I32 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32
DURATION_S = 2.0


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def i32_bits(n: int) -> float:
    return struct.unpack("<f", struct.pack("<i", n))[0]


def bits_i32(x: float) -> int:
    return struct.unpack("<i", struct.pack("<f", x))[0]


def param_set(conn, name: str, value: float, ptype: int, timeout_s: float = 2.0):
    """PARAM_SET, then the PARAM_VALUE echoed (None: none came)."""
    conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
    return wait_msg(conn, "PARAM_VALUE", timeout_s, lambda m: m.param_id == name)


def stranger_sets_px4(vehicle_port: int, name: str, value: float, ptype: int = F32) -> None:
    """Another program on the machine sets a parameter on the simulated PX4 (its own UDP port)."""
    gcs = mavutil().mavlink_connection(f"udpout:127.0.0.1:{vehicle_port}", source_system=200)
    try:
        pv = param_set(gcs, name, value, ptype)
        assert pv is not None
    finally:
        gcs.close()


def stranger_sets_ardupilot(tcp_port: int, name: str, value: float) -> None:
    """The same on the simulated ArduPilot: a TCP client before the runner (one at a time)."""
    gcs = mavutil().mavlink_connection(f"tcp:127.0.0.1:{tcp_port}", source_system=200)
    try:
        assert gcs.wait_heartbeat(timeout=5) is not None
        pv = param_set(gcs, name, value, F32)
        assert pv is not None and pv.param_value == pytest.approx(f32(value))
    finally:
        gcs.close()
    time.sleep(0.2)  # the vehicle sees the client gone before the runner connects


def run(cfg, connect: str, duration_s: float = DURATION_S):
    link = Link(parse_endpoint(connect))
    try:
        return Runner(cfg, RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=duration_s), link).run()
    finally:
        link.close()


def assert_refused_in_one_line(result, *words: str) -> None:
    assert result.outcome is Outcome.REFUSED and result.exit_code == EXIT_CODES[Outcome.REFUSED] == 4, result.reason
    assert "\n" not in result.reason and "Traceback" not in result.reason
    for w in words:
        assert w in result.reason, result.reason
    assert result.info["phase_at_end"] == "setup"  # before the readiness wait, the plan, arming
    texts = " | ".join(e.text for e in result.events)
    assert "sent ARM" not in texts and "SET_MODE" not in texts
    assert result.rows == []


# ---- PX4: the runner -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def px4_ground(tmp_path_factory):
    """One simulated PX4 on the ground for the refusals (each test puts COM_OF_LOSS_T back),
    behind the proxy that records its heartbeats and every setpoint that reaches it."""
    cfg_path = write_config(tmp_path_factory.mktemp("px4") / "f.toml")
    port = free_port()
    with (
        FaultProxy(port) as proxy,
        SimVehicle(
            "px4", cfg_path, "best", spawn="ground", lockstep=True, udp_target_port=proxy.vehicle_side_port
        ) as v,
    ):
        yield v, proxy, f"udpin:127.0.0.1:{port}", config.load(cfg_path, "best")


PX4_UNSAFE = [
    (1e30, "flies its last setpoint for 1e+30 s"),
    (100.0, "flies its last setpoint for 100 s before its failsafe"),
    (LOSS_TIMEOUT_MAX_S + 0.5, "for 5.5 s before its failsafe (more than 5 s)"),
    (-1.0, "never takes our setpoints as live"),
    (0.0, "never takes our setpoints as live"),
    (math.inf, "is not a duration"),
]


@pytest.mark.parametrize(("value", "why"), PX4_UNSAFE, ids=[f"{v:g}" for v, _ in PX4_UNSAFE])
def test_px4_unsafe_offboard_loss_timeout_is_refused_before_arming(px4_ground, value, why):
    v, proxy, connect, cfg = px4_ground
    stranger_sets_px4(v.vehicle_port, "COM_OF_LOSS_T", value)
    try:
        t0 = time.monotonic()
        result = run(cfg, connect)
        t1 = time.monotonic()
    finally:
        stranger_sets_px4(v.vehicle_port, "COM_OF_LOSS_T", 1.0)
    assert_refused_in_one_line(result, f"COM_OF_LOSS_T = {f32(value):g}", why, "set COM_OF_LOSS_T to at most 5 s")
    seen = [(t, m, b) for t, m, b in proxy.modes if t0 < t < t1 + 0.2]
    assert seen and not any(b & ARMED for _t, _m, b in seen)  # heartbeats during the run: never armed
    assert proxy.setpoints_after(t0) == 0
    got = result.info["offboard_loss_failsafe"]
    assert got["refused"] == result.reason
    assert got["COM_OF_LOSS_T"] == f32(value) and got["COM_OBL_RC_ACT"] == 0 and got["COM_RCL_EXCEPT"] == 0


def test_px4_nan_offboard_loss_timeout_is_refused(px4_ground):
    """NaN: PX4 stores and reports it (and acts on it once another parameter changes)."""
    v, _proxy, connect, cfg = px4_ground
    stranger_sets_px4(v.vehicle_port, "COM_OF_LOSS_T", math.nan)
    try:
        result = run(cfg, connect)
    finally:
        stranger_sets_px4(v.vehicle_port, "COM_OF_LOSS_T", 1.0)
    assert_refused_in_one_line(result, "COM_OF_LOSS_T = nan", "not a duration")


def test_px4_defaults_fly_and_the_summary_and_console_carry_what_was_read(tmp_path):
    """The defaults (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0) fly, and so does a vehicle with
    COM_OBL_RC_ACT 99 and COM_RCL_EXCEPT 4 (both act: 99 is flown as Position, and RC loss concerns
    RC); the console line (the journal's events are what `offboard fly` prints) and summary.json."""
    cfg_path = write_config(tmp_path / "f.toml")
    cfg = config.load(cfg_path, "best")
    with SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=True) as v:
        defaults = run(cfg, v.connect)
        stranger_sets_px4(v.vehicle_port, "COM_OBL_RC_ACT", i32_bits(99), I32)
        stranger_sets_px4(v.vehicle_port, "COM_RCL_EXCEPT", i32_bits(4), I32)
        odd = run(cfg, v.connect)
    assert defaults.outcome is Outcome.COMPLETED, defaults.reason
    texts = [e.text for e in defaults.events]
    assert "offboard-loss failsafe: COM_OF_LOSS_T 1 s then COM_OBL_RC_ACT 0 (Position)" in texts
    settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=DURATION_S)
    write_records(defaults, cfg, settings, tmp_path / "run", "fly", plots=False)
    got = json.loads((tmp_path / "run" / "summary.json").read_text())["info"]["offboard_loss_failsafe"]
    assert got == {
        "COM_OF_LOSS_T": 1.0,
        "COM_OBL_RC_ACT": 0,
        "COM_RCL_EXCEPT": 0,
        "rc_loss_ignored_in_offboard": False,
        "refused": None,
    }
    assert odd.outcome is Outcome.COMPLETED, odd.reason
    line = next(e.text for e in odd.events if e.text.startswith("offboard-loss failsafe"))
    assert "COM_OBL_RC_ACT 99 (not a documented value: flown as Position)" in line
    assert line.endswith("; COM_RCL_EXCEPT 4: RC loss ignored in OFFBOARD")
    assert odd.info["offboard_loss_failsafe"]["rc_loss_ignored_in_offboard"] is True


def test_px4_refusal_through_the_cli_is_one_line_exit_4_and_in_the_summary(px4_ground, tmp_path):
    v, _proxy, connect, _cfg = px4_ground
    stranger_sets_px4(v.vehicle_port, "COM_OF_LOSS_T", 100.0)
    try:
        args = ["fly", "--connect", connect, "--config", str(PAPER), "--lockstep", "--log-dir", str(tmp_path)]
        proc = subprocess.run(
            [sys.executable, "-m", "offboard_cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
    finally:
        stranger_sets_px4(v.vehicle_port, "COM_OF_LOSS_T", 1.0)
    assert proc.returncode == 4, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "offboard-loss failsafe: COM_OF_LOSS_T 100 s then COM_OBL_RC_ACT 0 (Position)" in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "COM_OF_LOSS_T = 100 s: if this runner dies, PX4 flies its last setpoint for 100 s" in last
    info = json.loads((tmp_path / "summary.json").read_text())["info"]
    assert info["offboard_loss_failsafe"]["COM_OF_LOSS_T"] == 100.0 and info["offboard_loss_failsafe"]["refused"]


# ---- ArduPilot: the runner ------------------------------------------------------------------


def test_ardupilot_unsafe_guid_timeout_is_refused_before_anything_changes():
    cfg = config.load(PAPER, "best")
    with SimVehicle("ardupilot", PAPER, "best", spawn="ground", lockstep=True) as v:
        port = int(v.connect.rsplit(":", 1)[1])
        results = {}
        for value in (100.0, 1e30, LOSS_TIMEOUT_MAX_S + 0.5):
            stranger_sets_ardupilot(port, "GUID_TIMEOUT", value)
            results[value] = run(cfg, v.connect)
            time.sleep(0.2)
    for value, result in results.items():
        why = f"if this runner dies, ArduPilot flies its last setpoint for {f32(value):g} s before its failsafe"
        assert_refused_in_one_line(result, f"GUID_TIMEOUT = {f32(value):g} s", why)
        texts = " | ".join(e.text for e in result.events)
        assert "GUID_OPTIONS" not in texts  # refused before the runner changed anything
        assert "GUID_OPTIONS_before" not in result.info
        got = result.info["offboard_loss_failsafe"]
        assert got["GUID_TIMEOUT"] == f32(value) and got["FS_GCS_ENABLE"] == 0


def test_ardupilot_defaults_fly_and_a_short_timeout_is_taken_as_ardupilot_takes_it():
    cfg = config.load(PAPER, "best")
    with SimVehicle("ardupilot", PAPER, "best", spawn="hover", lockstep=True) as v:
        result = run(cfg, v.connect)
        port = int(v.connect.rsplit(":", 1)[1])
        time.sleep(0.3)
        stranger_sets_ardupilot(port, "GUID_TIMEOUT", -1.0)
        short = run(cfg, v.connect)
        time.sleep(0.3)
        stranger_sets_ardupilot(port, "FS_GCS_ENABLE", 5)
        stranger_sets_ardupilot(port, "MAV_GCS_SYSID", 245)  # the runner's own sysid
        gcs = run(cfg, v.connect)
    assert result.outcome is Outcome.COMPLETED, result.reason
    texts = [e.text for e in result.events]
    line = (
        "offboard-loss failsafe: GUID_TIMEOUT 3 s then level, climb rate zero, in GUIDED (altitude held, not position)"
        "; GCS failsafe off (FS_GCS_ENABLE 0)"
    )
    assert line in texts
    got = result.info["offboard_loss_failsafe"]
    assert (got["GUID_TIMEOUT"], got["FS_GCS_ENABLE"], got["refused"]) == (3.0, 0, None)
    assert short.outcome is Outcome.COMPLETED, short.reason  # -1 s is 0.1 s to ArduPilot: it acts
    assert any("GUID_TIMEOUT -1 s (ArduPilot uses 0.1 s)" in e.text for e in short.events)
    assert gcs.outcome is Outcome.COMPLETED, gcs.reason
    line = "; GCS failsafe FS_GCS_ENABLE 5 (Land) after FS_GCS_TIMEOUT 5 s without heartbeats from sysid 245, ours"
    assert any(e.text.endswith(line) for e in gcs.events), [e.text for e in gcs.events][:12]
    got = gcs.info["offboard_loss_failsafe"]
    assert (got["FS_GCS_ENABLE"], got["FS_GCS_TIMEOUT"], got["MAV_GCS_SYSID"], got["gcs_failsafe_watches_us"]) == (
        5,
        5.0,
        245,
        True,
    )


# ---- the judgement alone ---------------------------------------------------------------------


def test_the_limits_of_the_judgement():
    assert judge_px4(LOSS_TIMEOUT_MAX_S, 0, 0).refusal is None
    assert judge_px4(f32(5.0001), 0, 0).refusal is not None
    assert judge_px4(1e-3, 0, 0).refusal is None  # short is the autopilot acting early, not late
    assert "did not report COM_OF_LOSS_T" in (judge_px4(None, 0, 0).refusal or "")
    assert judge_px4(1.0, None, None).refusal is None  # every COM_OBL_RC_ACT acts
    assert "Disarm: the vehicle falls" in judge_px4(1.0, 7, 0).line
    assert judge_ardupilot(LOSS_TIMEOUT_MAX_S, 0, None, None, 245).refusal is None
    assert judge_ardupilot(-5.0, 0, None, None, 245).refusal is None  # 0.1 s to ArduPilot
    assert "did not report GUID_TIMEOUT" in (judge_ardupilot(None, 0, None, None, 245).refusal or "")
    ours = judge_ardupilot(3.0, 5, 5.0, 245, 245)
    assert ours.info["gcs_failsafe_watches_us"] is True and "sysid 245, ours" in ours.line
    theirs = judge_ardupilot(3.0, 1, 5.0, 255, 245)
    assert theirs.info["gcs_failsafe_watches_us"] is False and "(RTL) after FS_GCS_TIMEOUT 5 s" in theirs.line


# ---- the simulated vehicle: PARAM_SET as the real SITLs, and acting on the values ----------------


def test_simulated_px4_takes_param_set_as_px4_sitl_does():
    """Measured on PX4 SITL: any value of the parameter's type is stored and echoed (no range, no
    STATUSTEXT); the other type gets no answer."""
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        for value in (1e30, 100.0, -1.0, 61.0, math.inf):
            pv = param_set(c, "COM_OF_LOSS_T", value, F32)
            assert pv.param_value == f32(value) and pv.param_type == F32
        assert math.isnan(param_set(c, "COM_OF_LOSS_T", math.nan, F32).param_value)
        for n in (99, -1):
            pv = param_set(c, "COM_OBL_RC_ACT", i32_bits(n), I32)
            assert bits_i32(pv.param_value) == n and pv.param_type == I32
        assert bits_i32(param_set(c, "COM_RCL_EXCEPT", i32_bits(99), I32).param_value) == 99  # metadata 0..31
        assert param_set(c, "COM_OF_LOSS_T", 5.0, I32, timeout_s=0.5) is None  # the wrong type: dropped
        assert param_set(c, "COM_OBL_RC_ACT", 3.0, F32, timeout_s=0.5) is None
        assert vt.vehicle.params.stored("COM_OBL_RC_ACT") == -1
        assert vt.vehicle.counters["param_set_dropped"] == 2
        texts = []
        while (m := c.recv_match(type="STATUSTEXT", blocking=False)) is not None:
            texts.append(m.text)
        assert texts == []


def test_simulated_ardupilot_takes_param_set_as_ardupilot_sitl_does():
    """NaN and inf get no answer; a finite value is stored as the parameter's own type whatever
    PARAM_SET says: a float as float32, an integer constrained to its type and truncated."""
    with VehicleThread("ardupilot") as vt:
        c = vt.client
        wait_heartbeat(c)
        for value in (1e30, -1.0, 100.0):
            assert param_set(c, "GUID_TIMEOUT", value, F32).param_value == f32(value)
        assert param_set(c, "GUID_TIMEOUT", math.nan, F32, timeout_s=0.5) is None
        assert param_set(c, "GUID_TIMEOUT", math.inf, F32, timeout_s=0.5) is None
        assert vt.vehicle.params.get("GUID_TIMEOUT") == 100.0
        assert param_set(c, "FS_GCS_ENABLE", 1000.0, I32).param_value == 127.0  # INT8
        assert param_set(c, "FS_GCS_ENABLE", -1000.0, I32).param_value == -128.0
        assert param_set(c, "FS_GCS_ENABLE", 2.98, F32).param_value == 2.0  # +0.01, then truncated
        assert param_set(c, "FS_GCS_ENABLE", 1.995, F32).param_value == 2.0


def test_the_loss_timeouts_as_the_sitl_binaries_compute_them():
    """PX4 `static_cast<hrt_abstime>(COM_OF_LOSS_T * 1_s)` and ArduPilot
    `MAX(GUID_TIMEOUT, 0.1) * 1000` into a uint32, as x86-64 gcc builds compute them."""
    assert px4_offboard_timeout_us(1.0) == 1_000_000 and px4_offboard_timeout_us(100.0) == 100_000_000
    assert px4_offboard_timeout_us(1e30) == px4_offboard_timeout_us(math.inf) == px4_offboard_timeout_us(0.0) == 0
    assert px4_offboard_timeout_us(-1.0) == 2**64 - 1_000_000  # wraps: now < last - 1 s never holds
    assert px4_offboard_timeout_us(math.nan) == px4_offboard_timeout_us(-1e30) == 2**63  # never fires
    assert guided_timeout_ms(3.0) == 3000 and guided_timeout_ms(-1.0) == guided_timeout_ms(0.0) == 100
    assert guided_timeout_ms(1e7) == 10**10 % 2**32  # wraps to 16 days
    assert guided_timeout_ms(1e30) == 2**32 - 1  # saturated (the SITL aborts there instead)


def _offboard_hover(c) -> None:
    for _ in range(10):
        set_attitude_target(c, thrust=0.4)
        time.sleep(0.005)
    assert command_ack(c, mav.MAV_CMD_DO_SET_MODE, 1, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED


def test_simulated_px4_acts_on_the_offboard_loss_parameters():
    """1e30 or -1: arming in OFFBOARD denied, the stream never live (PX4 SITL: TEMPORARILY_REJECTED,
    "Resolve system health failures first"); 100: no failover 5 s after the stream stops;
    COM_OBL_RC_ACT 99: Position, as PX4 SITL fails over."""
    with VehicleThread("px4", speed_up=4.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        # past PX4's first second: before it, last - 1 s wraps below zero and -1 still lets arm
        assert until(lambda: vt.vehicle.sim_time_s > 1.5)
        for value in (1e30, -1.0):
            param_set(c, "COM_OF_LOSS_T", value, F32)
            for _ in range(10):
                set_attitude_target(c, thrust=0.1)
                time.sleep(0.005)
            command_ack(c, mav.MAV_CMD_DO_SET_MODE, 1, Px4MainMode.OFFBOARD, 0)
            ack = command_ack(c, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED and not vt.vehicle.armed
    with VehicleThread("px4", spawn="hover", speed_up=10.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        param_set(c, "COM_OF_LOSS_T", 100.0, F32)
        _offboard_hover(c)
        t_stop = vt.vehicle.sim_time_s
        assert until(lambda: vt.vehicle.sim_time_s - t_stop > 5.0, 10.0)
        assert vt.vehicle.custom_mode == PX4_OFFBOARD and vt.vehicle.armed
        assert vt.vehicle.counters["failsafe_offboard_loss"] == 0
    with VehicleThread("px4", spawn="hover", speed_up=4.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        param_set(c, "COM_OBL_RC_ACT", i32_bits(99), I32)
        _offboard_hover(c)
        assert wait_heartbeat(c, 3.0, lambda m: m.custom_mode == PX4_POSCTL)


def test_simulated_ardupilot_flies_the_last_setpoint_for_guid_timeout():
    """GUID_TIMEOUT 100 s (accepted by ArduPilot; on its SITL the last attitude and thrust flew on,
    65 m up 7 s after the last setpoint): the simulated one keeps the last roll past 5 s too."""
    with VehicleThread("ardupilot", spawn="hover", speed_up=8.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        assert param_set(c, "GUID_TIMEOUT", 100.0, F32).param_value == 100.0
        attitude = mav.MAVLINK_MSG_ID_ATTITUDE
        assert command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 50_000).result == mav.MAV_RESULT_ACCEPTED
        assert command_ack(c, mav.MAV_CMD_DO_SET_MODE, 1, CopterMode.GUIDED_NOGPS).result == mav.MAV_RESULT_ACCEPTED
        q = q_of_euler_ned(0.1, 0.0, 0.0)
        for _ in range(5):
            set_attitude_target(c, q_wxyz=q, thrust=0.5, type_mask=7)
            time.sleep(0.02)
        t_stop = vt.vehicle.sim_time_s
        assert until(lambda: vt.vehicle.sim_time_s - t_stop > 5.0, 10.0)
        assert vt.vehicle.counters["guided_timeout"] == 0 and vt.vehicle.setpoint is not None
        att = wait_msg(c, "ATTITUDE", 2.0, lambda m: m.time_boot_ms > 1e3 * (t_stop + 5.0))
        assert att is not None and att.roll == pytest.approx(0.1, abs=0.03)
