"""ArduPilot Copter personality (as ArduCopter 4.5 SITL behaves on SERIAL0).

Rules imitated (GCS_MAVLink_Copter.cpp, GCS_Common.cpp, mode_guided.cpp, AP_Arming):
- HEARTBEAT: autopilot ARDUPILOTMEGA, custom_mode = Copter mode number. Boots disarmed in
  STABILIZE; `--spawn hover` starts armed in GUIDED holding position.
- Sends only HEARTBEAT until streams are requested (REQUEST_DATA_STREAM by group, or
  SET_MESSAGE_INTERVAL per message).
- Modes: STABILIZE (no pilot: zero throttle), GUIDED (position hold, take-off, attitude
  setpoints), GUIDED_NOGPS (attitude setpoints; arms without a GPS fix), LAND (descend at
  WPNAV_SPEED_DN high up, slowing onto LAND_SPEED at LAND_ALT_LOW, holding position; disarm on
  touchdown), LOITER and BRAKE (position hold). Others are
  refused with MAV_RESULT_FAILED. Mode requests arrive as SET_MODE (acknowledged with
  COMMAND_ACK.command = 11, the SET_MODE message id, as ArduPilot does) or MAV_CMD_DO_SET_MODE.
- Arming: param2 = 2989 skips checks; refused (FAILED) in LAND and BRAKE, and without a GPS fix
  (`vehicle.gps_fix = false`) in GUIDED, LOITER and BRAKE, which then also refuse the mode;
  GUIDED_NOGPS arms without a fix. Disarming in the air needs param2 = 21196.
- SET_ATTITUDE_TARGET, only in GUIDED / GUIDED_NOGPS and only for our sysid/compid or 0:
  throttle ignored -> message dropped; body rates all or none (a partial set is dropped);
  attitude ignored -> rates only; a quaternion that is not unit length (| |q|^2 - 1 | >= 1e-3)
  -> dropped, the previous setpoint holds. Thrust: with GUID_OPTIONS bit 3 (8) it is thrust
  (normalized, times the vehicle's max thrust); otherwise a climb rate, 0.5 holds altitude, 1.0
  climbs at WPNAV_SPEED_UP, 0.0 descends at WPNAV_SPEED_DN (cm/s). thrust_body is not read.
- GUID_TIMEOUT s without a setpoint: level at the current heading, climb rate zero (altitude hold),
  staying in GUIDED. The timeout is ModeGuided::get_timeout_ms, MAX(GUID_TIMEOUT, 0.1) * 1000 as
  a uint32 of milliseconds (`guided_timeout_ms`): -1 is 0.1 s, 100 is 100 s (measured on
  ArduCopter SITL: the last attitude and thrust flown on, 65 m up and climbing 7 s after the last
  setpoint), 1e30 never times out (a flight controller's saturating conversion; ArduCopter SITL
  aborts with a floating point exception as GUIDED runs, measured, which is not imitated).
- MAV_CMD_NAV_TAKEOFF (GUIDED, armed, landed; param7 m above home): GUIDED's take-off sub-mode
  spools up for MOT_SPOOL_TIME on the ground, climbs at WPNAV_SPEED_UP under the vehicle's own
  controller and then holds the altitude;
  EXTENDED_SYS_STATE says ON_GROUND while landed, TAKEOFF while climbing, IN_AIR once it is up
  (GCS_MAVLINK_Copter::landed_state: land_complete, then is_taking_off()). A
  SET_POSITION_TARGET_LOCAL_NED is accepted in GUIDED and replaces the take-off (the sub-mode
  becomes PosVelAccel), but while the vehicle is landed that sub-mode only keeps the motors at
  ground idle: a position target never lifts a landed ArduPilot, it stays ON_GROUND and is
  auto-disarmed (the real ArduCopter SITL did this, tests/data/ardupilot-sitl/baseline-no-takeoff).
- Auto-disarm after DISARM_DELAY s landed while armed (not during the take-off: its spool-up
  keeps ArduPilot's auto_disarm_check from counting).
- MOT_THST_HOVER reports the thrust the vehicle really hovers at (sim.params.hover_thrust_norm).
"""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3, is_finite
from offboard.link.mavlink_extras import ARM_DISARM_FORCE_MAGIC
from offboard.link.modes import CopterMode, copter_mode_name
from sim import fence as gf
from sim.estimator_reset import TakeoffResetParams
from sim.params import IntEncoding, ParamSpec, float32
from sim.personality import (
    MAX_TAKEOFF_HEIGHT_M,
    NOTHING,
    Arming,
    Behaviour,
    CommandContext,
    Decision,
    Enter,
    StatusText,
    Takeoff,
    VehicleView,
)
from sim.setpoint import (
    TYPEMASK_ATTITUDE_IGNORE,
    TYPEMASK_RATES_IGNORE,
    TYPEMASK_THROTTLE_IGNORE,
    ExternalSetpoint,
    external_attitude,
    position_setpoint,
    position_target_of,
    quat_unit_ok,
)
from sim.streams import us_of_hz

F, I8, I16, I32 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_INT32
GUID_OPTIONS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate


def guided_timeout_ms(guid_timeout_s: float) -> int:
    """`return MAX(copter.g2.guided_timeout, 0.1) * 1000;` into a uint32_t (mode_guided.cpp): the
    float parameter widened to double, then converted. Below 2^63 ms as the x86-64 SITL does it
    (cvttsd2si to 64 bits, the low 32 kept: 1e7 s wraps to 16 days); from 2^63 on the SITL's
    cvttsd2si raises FE_INVALID, which its floating point traps turn into an abort (measured with
    GUID_TIMEOUT = 1e30: "Floating point exception - aborting" once GUIDED_NOGPS runs). That is
    not imitated: what a flight controller's conversion gives is (ARM VCVT saturates: 2^32 - 1 ms,
    49.7 days, the last setpoint flown on). An attitude target is timed out when its age in ms
    exceeds this."""
    ms = max(float32(guid_timeout_s), 0.1) * 1000.0
    if ms >= 2.0**63:
        return 0xFFFFFFFF
    return int(ms) & 0xFFFFFFFF


ARDUPILOT_FORCE_ARM_MAGIC = 2989  # MAV_CMD_COMPONENT_ARM_DISARM param2: arm without checks (AP_Arming)

GUIDED_MODES = (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS)
SUPPORTED_MODES = (
    CopterMode.STABILIZE,
    CopterMode.GUIDED,
    CopterMode.GUIDED_NOGPS,
    CopterMode.LAND,
    CopterMode.LOITER,
    CopterMode.BRAKE,
)
NOT_ARMABLE = (CopterMode.LAND, CopterMode.BRAKE)
NEEDS_POSITION = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE)  # need a GPS fix here

# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) -> the messages of ArduPilot's stream groups that
# this vehicle can produce
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_RAW_SENSORS: (),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mav.MAVLINK_MSG_ID_SYS_STATUS,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    mav.MAV_DATA_STREAM_RC_CHANNELS: (),
    mav.MAV_DATA_STREAM_RAW_CONTROLLER: (mav.MAVLINK_MSG_ID_ATTITUDE_TARGET,),
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (mav.MAVLINK_MSG_ID_BATTERY_STATUS, mav.MAVLINK_MSG_ID_HOME_POSITION),
}


def sqrt_controller(error: float, p: float, second_order_limit: float) -> float:
    """ArduPilot's proportional controller with square-root sections (AP_Math control.cpp): p times
    the error near zero, sqrt(2 a (|error| - a / (2 p^2))) beyond a / p^2, so that the output's
    rate of change stays within the second-order limit a (its dt clamp never binds here)."""
    if second_order_limit <= 0.0:
        return error * p
    if p == 0.0:
        return math.copysign(math.sqrt(2.0 * second_order_limit * abs(error)), error)
    linear_dist = second_order_limit / (p * p)
    if abs(error) <= linear_dist:
        return error * p
    return math.copysign(math.sqrt(2.0 * second_order_limit * (abs(error) - linear_dist / 2.0)), error)


def land_descent_speed_cm_s(
    height_cm: float,
    alt_low_cm: float,
    speed_cm_s: float,
    speed_high_cm_s: float,
    speed_dn_cm_s: float,
    p: float,
    accel_z_cm_s2: float,
) -> float:
    """ArduCopter's LAND descent speed (Mode::land_run_vertical_control, 4.x): the sqrt controller
    aims at max(LAND_ALT_LOW, 1 m) with PSC_POSZ_P and WPNAV_ACCEL_Z, and the result is held between
    LAND_SPEED and LAND_SPEED_HIGH (WPNAV_SPEED_DN when 0; never slower than LAND_SPEED): fast high
    up, a square-root deceleration onto LAND_SPEED at LAND_ALT_LOW, LAND_SPEED below it."""
    slow = abs(speed_cm_s)
    fast = max(speed_high_cm_s if speed_high_cm_s > 0 else abs(speed_dn_cm_s), slow)
    climb = sqrt_controller(max(alt_low_cm, 100.0) - height_cm, p, accel_z_cm_s2)
    return min(fast, max(slow, -climb))


def land_speed_m_s(v: VehicleView) -> float:
    """LAND's descent speed now, from the height above home (ArduPilot's get_alt_above_ground_cm
    without a rangefinder or terrain data)."""
    q = v.params
    cm_s = land_descent_speed_cm_s(
        100.0 * (v.pos_enu_m[2] + v.home.pos_ned_m[2]),
        float(q.get("LAND_ALT_LOW")),
        float(q.get("LAND_SPEED")),
        float(q.get("LAND_SPEED_HIGH")),
        float(q.get("WPNAV_SPEED_DN")),
        float(q.get("PSC_POSZ_P")),
        float(q.get("WPNAV_ACCEL_Z")),
    )
    return cm_s / 100.0


def _failed(text: str) -> Decision:
    """ArduPilot refuses with FAILED and says why in a STATUSTEXT."""
    return Decision(mav.MAV_RESULT_FAILED, (StatusText(mav.MAV_SEVERITY_CRITICAL, text),))


def _arm_refusal(v: VehicleView) -> str | None:
    """Why an unforced ARM is refused (ArduPilot's words), or None."""
    if v.custom_mode in NOT_ARMABLE:
        return "Arm: Mode not armable"
    if v.custom_mode in NEEDS_POSITION and not v.gps_fix:
        return "PreArm: Need Position Estimate"
    return v.prearm_failure  # a boot: the EKF has not converged


# ---- the geofence (AC_Fence and Copter's fence_check, FENCE_*) ----------------------------------
FENCE_REPORT_ONLY, FENCE_RTL_OR_LAND, FENCE_ALWAYS_LAND, FENCE_SMARTRTL_OR_RTL_OR_LAND, FENCE_BRAKE_OR_LAND = range(5)

ARDUPILOT_FENCE_PARAMS = (
    ParamSpec("FENCE_ENABLE", 0, I8, "fence on (1) or off (0)"),
    ParamSpec("FENCE_TYPE", 7, I8, "fences: bit 0 max altitude, 1 circle about home, 2 polygons, 3 min altitude"),
    ParamSpec("FENCE_ACTION", FENCE_RTL_OR_LAND, I8, "on a breach: 0 report, 1 RTL or Land, 2 Land, 4 Brake or Land"),
    ParamSpec("FENCE_ALT_MAX", 100.0, F, "ceiling above home, m"),
    ParamSpec("FENCE_ALT_MIN", -10.0, F, "floor above home, m (active once the vehicle climbed FENCE_MARGIN above it)"),
    ParamSpec("FENCE_RADIUS", 300.0, F, "circle about home, m"),
    ParamSpec(
        "FENCE_MARGIN", 2.0, F, "distance the autopilot keeps from the fence, m (here: the floor's enabling height)"
    ),
)


class ArduPilotFence:
    """ArduPilot's AC_Fence as Copter runs it (25 Hz there; every control period here) on the EKF's
    position: with FENCE_ENABLE = 1, the FENCE_TYPE fences: FENCE_ALT_MAX and FENCE_ALT_MIN above
    home, FENCE_RADIUS about home, the uploaded polygons and circles. The floor is enabled only once
    the vehicle is FENCE_MARGIN above it and is disabled again while landing or landed (AC_Fence's
    auto-enable of the minimum altitude). A new breach sends "Fence Breached" (NOTICE) and, armed
    and flying, FENCE_ACTION: Brake or Land: BRAKE (LAND without a position); Land: LAND; the RTL
    and SmartRTL actions fall back to LAND (this vehicle has no RTL); a landed vehicle is disarmed;
    one already in LAND keeps landing. Leaving the breach sends "Fence breach cleared"."""

    read_back = staticmethod(gf.as_ardupilot_stores)

    def breaches(self, v: VehicleView, fence: gf.Fence, pos_enu_m: Vec3) -> frozenset[str]:
        p = v.params
        if int(p.get("FENCE_ENABLE")) != 1 or not v.armed:
            fence.rule_state["floor_enabled"] = False
            return frozenset()
        kinds, found = int(p.get("FENCE_TYPE")), set()
        h = v.home.pos_ned_m
        alt_m = pos_enu_m[2] + h[2]
        if kinds & mav.FENCE_TYPE_ALT_MAX and alt_m >= float(p.get("FENCE_ALT_MAX")):
            found.add(gf.MAX_ALT)
        if kinds & mav.FENCE_TYPE_CIRCLE and math.hypot(pos_enu_m[0] - h[1], pos_enu_m[1] - h[0]) >= float(
            p.get("FENCE_RADIUS")
        ):
            found.add(gf.CIRCLE)
        if kinds & mav.FENCE_TYPE_POLYGON and gf.outside(fence.regions, pos_enu_m):
            found.add(gf.POLYGON)
        floor_m = float(p.get("FENCE_ALT_MIN"))
        if v.landed or v.custom_mode == CopterMode.LAND or not kinds & mav.FENCE_TYPE_ALT_MIN:
            fence.rule_state["floor_enabled"] = False
        elif alt_m >= floor_m + float(p.get("FENCE_MARGIN")):
            fence.rule_state["floor_enabled"] = True
        if fence.rule_state.get("floor_enabled") and alt_m <= floor_m:
            found.add(gf.MIN_ALT)
        return frozenset(found)

    def on_breach(self, v: VehicleView, fence: gf.Fence, new: frozenset[str]) -> Decision:
        action = int(v.params.get("FENCE_ACTION"))
        texts = () if v.landed else (StatusText(mav.MAV_SEVERITY_NOTICE, "Fence Breached"),)
        if action == FENCE_REPORT_ONLY:
            return Decision(texts=texts)
        if v.landed:
            return Decision(texts=texts, arming=Arming(False, "Disarming: fence breach"))
        if v.custom_mode == CopterMode.LAND:
            return Decision(texts=texts)
        if action == FENCE_BRAKE_OR_LAND and v.gps_fix:
            return Decision(
                texts=texts, custom_mode=int(CopterMode.BRAKE), clear_setpoint=True, enter=Enter(Behaviour.HOLD)
            )
        return Decision(
            texts=texts,
            custom_mode=int(CopterMode.LAND),
            clear_setpoint=True,
            land_speed_m_s=land_speed_m_s(v),
            enter=Enter(Behaviour.LAND),
        )

    def on_cleared(self, v: VehicleView, fence: gf.Fence) -> Decision:
        return Decision(texts=(StatusText(mav.MAV_SEVERITY_NOTICE, "Fence breach cleared"),))


class ArduPilotPersonality:
    name = "ardupilot"
    autopilot = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    int_encoding = IntEncoding.C_CAST
    set_mode_ack_command = mav.MAVLINK_MSG_ID_SET_MODE  # ArduPilot puts the message id in COMMAND_ACK.command
    truth_messages = frozenset({mav.MAVLINK_MSG_ID_SIM_STATE})  # ArduPilot SITL's ground truth
    fence_rules: gf.FenceRules = ArduPilotFence()
    takeoff_reset: TakeoffResetParams | None = None  # EKF3's resets are not seen in its telemetry (no counter)
    flight_sw_version = (4 << 24) | (5 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL  # 4.5.0
    capabilities = (
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    )

    def param_specs(self, sysid: int, hover_thrust_norm: float) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(
                "GUID_OPTIONS", 0, I32, "guided options bitmask; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust"
            ),
            ParamSpec("GUID_TIMEOUT", 3.0, F, "guided attitude-setpoint timeout, s"),
            ParamSpec("DISARM_DELAY", 10, I8, "auto-disarm delay when landed, s (0 disables)"),
            ParamSpec("LAND_SPEED", 50, I16, "final landing descent speed (below LAND_ALT_LOW), cm/s"),
            ParamSpec("LAND_SPEED_HIGH", 0, I16, "landing descent speed above LAND_ALT_LOW, cm/s (0: WPNAV_SPEED_DN)"),
            ParamSpec("LAND_ALT_LOW", 1000, I16, "height above home where LAND slows to LAND_SPEED, cm"),
            ParamSpec("WPNAV_ACCEL_Z", 100.0, F, "vertical acceleration of the auto modes, cm/s/s"),
            ParamSpec("PSC_POSZ_P", 1.0, F, "vertical position controller P gain, 1/s"),
            ParamSpec("WPNAV_SPEED_UP", 250.0, F, "climb speed (thrust 1.0 as a climb rate), cm/s"),
            ParamSpec("WPNAV_SPEED_DN", 150.0, F, "descent speed (thrust 0.0 as a climb rate), cm/s"),
            ParamSpec("PILOT_TKOFF_ALT", 0.0, F, "default take-off altitude, cm"),
            ParamSpec("MOT_SPOOL_TIME", 0.5, F, "motor spool-up time, s (a take-off stays landed meanwhile)"),
            ParamSpec("MOT_THST_HOVER", hover_thrust_norm, F, "hover thrust, normalized: what the vehicle hovers at"),
            ParamSpec("ANGLE_MAX", 3000, I16, "largest lean angle, cdeg"),
            ParamSpec("ARMING_CHECK", 1, I32, "pre-arm checks bitmask"),
            ParamSpec("FRAME_CLASS", 1, I8, "frame class: 1 quad"),
            ParamSpec("FS_GCS_ENABLE", 0, I8, "GCS failsafe action (0 off, 1 RTL, 5 Land, ...)"),
            ParamSpec("FS_GCS_TIMEOUT", 5.0, F, "GCS failsafe timeout, s"),
            ParamSpec("FS_OPTIONS", 16, I32, "failsafe options bitmask (16: continue in pilot-controlled modes)"),
            ParamSpec("MAV_GCS_SYSID", 255, I16, "the GCS whose heartbeats the GCS failsafe watches"),
            ParamSpec("SYSID_THISMAV", sysid, I16, "MAVLink system id"),
            *ARDUPILOT_FENCE_PARAMS,
        )

    def default_streams_hz(self) -> dict[int, float]:
        return {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0}

    def mode_name(self, custom_mode: int) -> str:
        return copter_mode_name(custom_mode)

    def base_mode_flags(self, custom_mode: int) -> int:
        flags = mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if custom_mode in GUIDED_MODES:
            flags |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        return flags

    def autopilot_version(self, sysid: int):
        return mav.MAVLink_autopilot_version_message(
            self.capabilities,
            self.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x1209,
            0x5740,
            0x41504D00 + sysid,
            [0] * 18,
        )

    # ---- modes --------------------------------------------------------------------------------
    def spawn(self, v: VehicleView, spawn: str) -> Decision:
        if spawn == "hover":
            mode = CopterMode.GUIDED if v.gps_fix else CopterMode.GUIDED_NOGPS
            behaviour = Behaviour.HOLD if v.gps_fix else Behaviour.LEVEL_ALT_HOLD
            return Decision(arming=Arming(True), custom_mode=mode, enter=Enter(behaviour))
        return Decision(custom_mode=CopterMode.STABILIZE, enter=Enter(Behaviour.IDLE))

    def _mode(self, v: VehicleView, mode: int) -> Decision:
        """Enter a mode whose checks passed: the previous setpoint is dropped."""
        if mode == CopterMode.LAND:
            return Decision(
                custom_mode=int(mode),
                clear_setpoint=True,
                land_speed_m_s=land_speed_m_s(v),
                enter=Enter(Behaviour.LAND),
            )
        if mode == CopterMode.GUIDED_NOGPS:
            behaviour = Behaviour.LEVEL_ALT_HOLD
        elif mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE):
            behaviour = Behaviour.HOLD
        else:  # STABILIZE with no pilot: throttle zero
            behaviour = Behaviour.IDLE
        return Decision(custom_mode=int(mode), clear_setpoint=True, enter=Enter(behaviour))

    def request_mode(self, v: VehicleView, mode: int) -> Decision:
        if mode not in SUPPORTED_MODES:
            return _warning_failed(f"Flight mode change failed: {copter_mode_name(mode)} not supported")
        if mode in NEEDS_POSITION and not v.gps_fix:
            return _warning_failed(f"Flight mode change failed: {copter_mode_name(mode)} requires position")
        if mode != v.custom_mode:
            return replace(self._mode(v, mode), result=mav.MAV_RESULT_ACCEPTED)
        return Decision(mav.MAV_RESULT_ACCEPTED)

    # ---- messages -----------------------------------------------------------------------------
    def on_command(self, v: VehicleView, c: CommandContext) -> Decision:
        p = c.params
        cmd = c.command
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(v, p)
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not (is_finite(p[0:2]) and int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return Decision(mav.MAV_RESULT_FAILED)
            return self.request_mode(v, int(p[1]))
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if v.custom_mode != CopterMode.GUIDED or not v.armed or not v.landed:
                return Decision(mav.MAV_RESULT_FAILED)
            if not math.isfinite(p[6]) or p[6] > MAX_TAKEOFF_HEIGHT_M:  # param7: m above home
                return Decision(mav.MAV_RESULT_FAILED)
            speed = float(v.params.get("WPNAV_SPEED_UP")) / 100.0
            takeoff = Takeoff(v.ground_z_enu_m + max(0.0, p[6]), speed, float(v.params.get("MOT_SPOOL_TIME")))
            return Decision(mav.MAV_RESULT_ACCEPTED, enter=Enter(Behaviour.TAKEOFF), takeoff=takeoff)
        if cmd == mav.MAV_CMD_NAV_LAND:
            return self.request_mode(v, CopterMode.LAND)
        return NOTHING

    def _arm_disarm(self, v: VehicleView, p) -> Decision:
        if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
            return Decision(mav.MAV_RESULT_FAILED)
        magic = round(p[1]) if math.isfinite(p[1]) else 0
        accepted = Decision(mav.MAV_RESULT_ACCEPTED)
        if round(p[0]) == 1:
            if v.armed:
                return accepted
            refusal = _arm_refusal(v) if magic != ARDUPILOT_FORCE_ARM_MAGIC else None
            if refusal is not None:
                return _failed(refusal)
            mode = self._mode(v, v.custom_mode)
            return replace(mode, result=mav.MAV_RESULT_ACCEPTED, arming=Arming(True, "Arming motors"))
        if not v.armed:
            return accepted
        if not v.landed and magic != ARM_DISARM_FORCE_MAGIC:  # disarming in flight needs PX4's number
            return _failed("Disarm: not landed")
        return Decision(mav.MAV_RESULT_ACCEPTED, arming=Arming(False, "Disarming motors"))

    def on_set_mode_message(self, v: VehicleView, base_mode: int, custom_mode: int) -> Decision:
        if base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self.request_mode(v, int(custom_mode))
        return Decision(mav.MAV_RESULT_FAILED)

    def on_request_data_stream(self, v: VehicleView, stream_id: int, rate_hz: int, start: int) -> Decision:
        groups = [stream_id] if stream_id != mav.MAV_DATA_STREAM_ALL else list(DATA_STREAM_GROUPS)
        interval_us = us_of_hz(float(rate_hz)) if start and rate_hz > 0 else -1
        intervals = tuple((mid, interval_us) for g in groups for mid in DATA_STREAM_GROUPS.get(g, ()))
        if stream_id not in DATA_STREAM_GROUPS and stream_id != mav.MAV_DATA_STREAM_ALL:
            v.count("data_stream_unknown")
        return Decision(stream_intervals_us=intervals)

    def on_attitude_target(self, v: VehicleView, m) -> Decision:
        if v.custom_mode not in GUIDED_MODES:
            v.count("setpoint_not_in_guided")
            return Decision(advances_lockstep=True)
        mask = int(m.type_mask)
        q = tuple(m.q)
        rates_frd = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        if mask & TYPEMASK_THROTTLE_IGNORE:
            v.count("setpoint_throttle_ignored")
            return Decision(advances_lockstep=True)
        rate_bits = mask & TYPEMASK_RATES_IGNORE
        if rate_bits not in (0, TYPEMASK_RATES_IGNORE):
            v.count("setpoint_partial_rates")  # body rates all or none
            return Decision(advances_lockstep=True)
        if not is_finite((m.thrust, *rates_frd)) or (not mask & TYPEMASK_ATTITUDE_IGNORE and not is_finite(q)):
            v.count("setpoint_non_finite")
            return NOTHING
        if not mask & TYPEMASK_ATTITUDE_IGNORE and not quat_unit_ok(q):
            v.count("setpoint_non_unit_quaternion")  # ignored: the previous setpoint holds
            return NOTHING
        # all three body rates are kept: ModeGuided::set_angle hands them to
        # AC_AttitudeControl::input_quaternion as the feed-forward of its input shaping (the target
        # rate = the feed-forward + the shaped attitude error), which both inner loops fly
        R_d, rate_d = external_attitude(q, rates_frd, mask)
        if int(v.params.get("GUID_OPTIONS")) & GUID_OPTIONS_THRUST:
            thrust_norm = min(1.0, max(-1.0, m.thrust))
            thrust_n = max(0.0, thrust_norm) * v.max_thrust_n
            sp = ExternalSetpoint(R_d, rate_d, thrust_n, 0.0, thrust_norm, mask, v.time_usec)
        else:
            sp = ExternalSetpoint(
                R_d, rate_d, None, self._climb_rate_m_s(v, m.thrust), min(1.0, max(0.0, m.thrust)), mask, v.time_usec
            )
        # taking over from TAKEOFF keeps the climb's integral; from anything else it starts fresh
        return self._setpoint_received(v, sp, reset_hold=v.behaviour is not Behaviour.TAKEOFF)

    def _climb_rate_m_s(self, v: VehicleView, thrust: float) -> float:
        """Thrust as a climb rate: 0.5 holds altitude, 1.0 climbs at WPNAV_SPEED_UP, 0.0 descends at
        WPNAV_SPEED_DN."""
        t = min(1.0, max(0.0, thrust))
        if t == 0.5:
            return 0.0
        if t > 0.5:
            return (t - 0.5) * 2.0 * float(v.params.get("WPNAV_SPEED_UP")) / 100.0
        return (0.5 - t) * 2.0 * -abs(float(v.params.get("WPNAV_SPEED_DN"))) / 100.0

    def on_position_target(self, v: VehicleView, m) -> Decision:
        """SET_POSITION_TARGET_LOCAL_NED in GUIDED (not GUIDED_NOGPS), LOCAL_NED only."""
        if v.custom_mode != CopterMode.GUIDED:
            v.count("setpoint_not_in_guided")
            return Decision(advances_lockstep=True)
        t = position_target_of(m)
        if isinstance(t, str):
            v.count(f"position_target_{t}")
            return Decision(advances_lockstep=t != "non_finite")
        # accepted, landed or not: it switches GUIDED's sub-mode (set_destination_posvelaccel ->
        # posvelaccel_control_start), and while landed that sub-mode keeps the motors at ground idle:
        # only the take-off sub-mode clears land_complete (mode_guided.cpp, takeoff.cpp)
        return self._setpoint_received(v, position_setpoint(t, v.time_usec, lifts_off=False), reset_hold=True)

    def _setpoint_received(self, v: VehicleView, sp: ExternalSetpoint, reset_hold: bool) -> Decision:
        """An accepted setpoint in GUIDED is flown at once."""
        v.count("setpoint_accepted")
        enter = None if v.behaviour is Behaviour.EXTERNAL else Enter(Behaviour.EXTERNAL, reset_hold=reset_hold)
        return Decision(setpoint=sp, enter=enter, advances_lockstep=True)

    # ---- rules in time ------------------------------------------------------------------------
    def tick(self, v: VehicleView) -> Decision:
        """The rules in time, and LAND's descent speed for this step's height."""
        d = self._tick_rules(v)
        if v.behaviour is Behaviour.LAND and d.land_speed_m_s is None:
            return replace(d, land_speed_m_s=land_speed_m_s(v))
        return d

    def _tick_rules(self, v: VehicleView) -> Decision:
        timeout = NOTHING
        if v.behaviour is Behaviour.EXTERNAL and v.custom_mode in GUIDED_MODES:
            sp = v.setpoint
            if sp is not None and sp.position is not None and sp.position.all_positions:
                pass  # a position target stays in force (ArduPilot times out velocity and angle control only)
            elif math.floor(v.setpoint_age_s() * 1e3) > guided_timeout_ms(float(v.params.get("GUID_TIMEOUT"))):
                v.count("guided_timeout")
                # angle control levels and holds altitude; velocity control stops and holds position
                held = sp is not None and sp.position is not None
                timeout = Decision(enter=Enter(Behaviour.HOLD if held else Behaviour.LEVEL_ALT_HOLD))
        if v.armed and v.landed and v.landed_since_us is not None:
            landed_s = (v.time_usec - v.landed_since_us) * 1e-6
            since_arm_s = (v.time_usec - v.armed_at_us) * 1e-6
            delay = float(v.params.get("DISARM_DELAY"))
            if delay > 0 and min(landed_s, since_arm_s) >= delay and v.behaviour is not Behaviour.TAKEOFF:
                return replace(timeout, arming=Arming(False, "Disarming motors (auto-disarm)"))
        return timeout

    def on_landed(self, v: VehicleView) -> Decision:
        if v.armed and v.custom_mode == CopterMode.LAND:
            return Decision(arming=Arming(False, "Disarming motors (landed)"))
        return NOTHING

    def after_step(self, v: VehicleView) -> Decision:
        reached = abs(v.pos_enu_m[2] - v.takeoff_z_enu_m) < 0.15 and abs(v.vel_enu_m_s[2]) < 0.3
        if v.behaviour is Behaviour.TAKEOFF and v.armed and not v.landed and reached:
            hp = v.hold_pos_enu_m
            return Decision(enter=Enter(Behaviour.HOLD, (hp[0], hp[1], v.takeoff_z_enu_m)))
        return NOTHING


def _warning_failed(text: str) -> Decision:
    return Decision(mav.MAV_RESULT_FAILED, (StatusText(mav.MAV_SEVERITY_WARNING, text),))
