"""ArduPilot Copter personality (as ArduCopter 4.5 SITL behaves on SERIAL0).

Rules imitated (GCS_MAVLink_Copter.cpp, GCS_Common.cpp, mode_guided.cpp, AP_Arming):
- HEARTBEAT: autopilot ARDUPILOTMEGA, custom_mode = Copter mode number. Boots disarmed in
  STABILIZE; `--spawn hover` starts armed in GUIDED holding position.
- Sends only HEARTBEAT until streams are requested (REQUEST_DATA_STREAM by group, or
  SET_MESSAGE_INTERVAL per message).
- Modes: STABILIZE (no pilot: zero throttle), GUIDED (position hold, take-off, attitude
  setpoints), GUIDED_NOGPS (attitude setpoints; arms without a GPS fix), LAND (descend at
  LAND_SPEED holding position, disarm on touchdown), LOITER and BRAKE (position hold). Others are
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
- GUID_TIMEOUT s without a setpoint: level at the current heading, climb rate zero (altitude hold).
- Auto-disarm after DISARM_DELAY s landed while armed.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.modes import CopterMode, copter_mode_name
from sim.params import (
    MAV_PARAM_TYPE_INT8,
    MAV_PARAM_TYPE_INT16,
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    IntEncoding,
    ParamSpec,
)
from sim.personality import (
    ARDUPILOT_FORCE_ARM_MAGIC,
    PX4_FORCE_MAGIC,
    TYPEMASK_ATTITUDE_IGNORE,
    TYPEMASK_RATES_IGNORE,
    TYPEMASK_THROTTLE_IGNORE,
    Behaviour,
    CommandContext,
    ExternalSetpoint,
    is_finite,
    position_target_of,
    quat_unit_ok,
)

F, I8, I16, I32 = MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32
GUID_OPTIONS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate
SET_MODE_MSG_ID = mav.MAVLINK_MSG_ID_SET_MODE  # what ArduPilot puts in COMMAND_ACK.command for SET_MODE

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
M = mav
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_RAW_SENSORS: (),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    mav.MAV_DATA_STREAM_RC_CHANNELS: (),
    mav.MAV_DATA_STREAM_RAW_CONTROLLER: (M.MAVLINK_MSG_ID_ATTITUDE_TARGET,),
    mav.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION),
    mav.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_HOME_POSITION),
}


class ArduPilotPersonality:
    name = "ardupilot"
    autopilot = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    int_encoding = IntEncoding.C_CAST
    flight_sw_version = (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0 official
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

    def param_specs(self, sysid: int) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec(
                "GUID_OPTIONS", 0, I32, "guided options bitmask; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust"
            ),
            ParamSpec("GUID_TIMEOUT", 3.0, F, "guided attitude-setpoint timeout, s"),
            ParamSpec("DISARM_DELAY", 10, I8, "auto-disarm delay when landed, s (0 disables)"),
            ParamSpec("LAND_SPEED", 50, I16, "final landing descent speed, cm/s"),
            ParamSpec("WPNAV_SPEED_UP", 250.0, F, "climb speed (thrust 1.0 as a climb rate), cm/s"),
            ParamSpec("WPNAV_SPEED_DN", 150.0, F, "descent speed (thrust 0.0 as a climb rate), cm/s"),
            ParamSpec("PILOT_TKOFF_ALT", 0.0, F, "default take-off altitude, cm"),
            ParamSpec("MOT_THST_HOVER", 0.35, F, "hover thrust estimate, normalized"),
            ParamSpec("ANGLE_MAX", 3000, I16, "largest lean angle, cdeg"),
            ParamSpec("ARMING_CHECK", 1, I32, "pre-arm checks bitmask"),
            ParamSpec("FRAME_CLASS", 1, I8, "frame class: 1 quad"),
            ParamSpec("FS_GCS_ENABLE", 0, I8, "GCS failsafe (off)"),
            ParamSpec("SYSID_THISMAV", sysid, I16, "MAVLink system id"),
        )

    def default_streams_hz(self) -> dict[int, float]:
        return {mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0}

    def mode_name(self, custom_mode: int) -> str:
        return copter_mode_name(custom_mode)

    def base_mode_flags(self, v) -> int:
        flags = mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if v.custom_mode in GUIDED_MODES:
            flags |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        return flags

    def autopilot_version(self, v):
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
            0x41504D00 + v.options.sysid,
            [0] * 18,
        )

    # ---- modes --------------------------------------------------------------------------------
    def spawn(self, v, spawn: str) -> None:
        if spawn == "hover":
            v.custom_mode = CopterMode.GUIDED if v.gps_fix else CopterMode.GUIDED_NOGPS
            v.set_armed(True)
            v.enter(Behaviour.HOLD if v.gps_fix else Behaviour.LEVEL_ALT_HOLD)
        else:
            v.custom_mode = CopterMode.STABILIZE
            v.enter(Behaviour.IDLE)

    def _enter_mode(self, v, mode: int) -> None:
        v.custom_mode = int(mode)
        v.setpoint = None
        if mode == CopterMode.LAND:
            v.land_speed_m_s = float(v.params.get("LAND_SPEED")) / 100.0
            v.enter(Behaviour.LAND)
        elif mode == CopterMode.GUIDED_NOGPS:
            v.enter(Behaviour.LEVEL_ALT_HOLD)
        elif mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE):
            v.enter(Behaviour.HOLD)
        else:  # STABILIZE with no pilot: throttle zero
            v.enter(Behaviour.IDLE)

    def request_mode(self, v, mode: int) -> int:
        if mode not in [int(m) for m in SUPPORTED_MODES]:
            v.statustext(mav.MAV_SEVERITY_WARNING, f"Flight mode change failed: {copter_mode_name(mode)} not supported")
            return mav.MAV_RESULT_FAILED
        if mode in [int(m) for m in NEEDS_POSITION] and not v.gps_fix:
            v.statustext(
                mav.MAV_SEVERITY_WARNING, f"Flight mode change failed: {copter_mode_name(mode)} requires position"
            )
            return mav.MAV_RESULT_FAILED
        if mode != v.custom_mode:
            self._enter_mode(v, mode)
        return mav.MAV_RESULT_ACCEPTED

    # ---- messages -----------------------------------------------------------------------------
    def on_command(self, v, c: CommandContext) -> int | None:
        p = c.params
        cmd = c.command
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(v, p)
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not (is_finite(p[0], p[1]) and int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return mav.MAV_RESULT_FAILED
            return self.request_mode(v, int(p[1]))
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if v.custom_mode != CopterMode.GUIDED or not v.armed or not v.landed or not is_finite(p[6]):
                return mav.MAV_RESULT_FAILED
            v.enter(Behaviour.TAKEOFF)
            v.takeoff_z_enu_m = v.ground.z_m + max(0.0, p[6])
            v.takeoff_speed_m_s = float(v.params.get("WPNAV_SPEED_UP")) / 100.0
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_LAND:
            return self.request_mode(v, CopterMode.LAND)
        return None

    def _arm_disarm(self, v, p) -> int:
        if not is_finite(p[0]) or round(p[0]) not in (0, 1):
            return mav.MAV_RESULT_FAILED
        magic = round(p[1]) if is_finite(p[1]) else 0
        if round(p[0]) == 1:
            if v.armed:
                return mav.MAV_RESULT_ACCEPTED
            if magic != ARDUPILOT_FORCE_ARM_MAGIC and v.custom_mode in [int(m) for m in NOT_ARMABLE]:
                v.statustext(mav.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
                return mav.MAV_RESULT_FAILED
            if (
                magic != ARDUPILOT_FORCE_ARM_MAGIC
                and v.custom_mode in [int(m) for m in NEEDS_POSITION]
                and not v.gps_fix
            ):
                v.statustext(mav.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
                return mav.MAV_RESULT_FAILED
            v.set_armed(True, "Arming motors")
            self._enter_mode(v, v.custom_mode)
            return mav.MAV_RESULT_ACCEPTED
        if not v.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not v.landed and magic != PX4_FORCE_MAGIC:
            v.statustext(mav.MAV_SEVERITY_CRITICAL, "Disarm: not landed")
            return mav.MAV_RESULT_FAILED
        v.set_armed(False, "Disarming motors")
        return mav.MAV_RESULT_ACCEPTED

    def on_set_mode_message(self, v, base_mode: int, custom_mode: int, src) -> None:
        if base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.request_mode(v, int(custom_mode))
        else:
            result = mav.MAV_RESULT_FAILED
        v.ack(SET_MODE_MSG_ID, result, src)

    def on_request_data_stream(self, v, stream_id: int, rate_hz: int, start: int) -> None:
        groups = [stream_id] if stream_id != mav.MAV_DATA_STREAM_ALL else list(DATA_STREAM_GROUPS)
        for g in groups:
            for mid in DATA_STREAM_GROUPS.get(g, ()):
                if start and rate_hz > 0:
                    v.streams.set_rate_hz(mid, float(rate_hz), v.time_usec)
                else:
                    v.streams.set_interval_us(mid, -1, v.time_usec)
        if stream_id not in DATA_STREAM_GROUPS and stream_id != mav.MAV_DATA_STREAM_ALL:
            v.counters["data_stream_unknown"] += 1

    def on_param_set(self, v, name: str) -> None:
        pass

    def on_attitude_target(self, v, m) -> bool:
        if v.custom_mode not in [int(x) for x in GUIDED_MODES]:
            v.counters["setpoint_not_in_guided"] += 1
            return True
        mask = int(m.type_mask)
        q = tuple(m.q)
        rates_frd = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        if mask & TYPEMASK_THROTTLE_IGNORE:
            v.counters["setpoint_throttle_ignored"] += 1
            return True
        rate_bits = mask & TYPEMASK_RATES_IGNORE
        if rate_bits not in (0, TYPEMASK_RATES_IGNORE):
            v.counters["setpoint_partial_rates"] += 1  # body rates all or none
            return True
        if not is_finite(m.thrust, *rates_frd) or (not mask & TYPEMASK_ATTITUDE_IGNORE and not is_finite(*q)):
            v.counters["setpoint_non_finite"] += 1
            return False
        if not mask & TYPEMASK_ATTITUDE_IGNORE and not quat_unit_ok(q):
            v.counters["setpoint_non_unit_quaternion"] += 1  # ignored: the previous setpoint holds
            return False
        from sim.vehicle import external_attitude

        R_d, rate_d = external_attitude(q, rates_frd, mask)
        if int(v.params.get("GUID_OPTIONS")) & GUID_OPTIONS_THRUST:
            thrust_norm = min(1.0, max(-1.0, m.thrust))
            sp = ExternalSetpoint(R_d, rate_d, max(0.0, thrust_norm) * v.vp.max_thrust_n, 0.0, thrust_norm, mask)
        else:
            t = min(1.0, max(0.0, m.thrust))
            if t == 0.5:
                climb = 0.0
            elif t > 0.5:
                climb = (t - 0.5) * 2.0 * float(v.params.get("WPNAV_SPEED_UP")) / 100.0
            else:
                climb = (0.5 - t) * 2.0 * -abs(float(v.params.get("WPNAV_SPEED_DN"))) / 100.0
            sp = ExternalSetpoint(R_d, rate_d, None, climb, t, mask)
        sp.received_us = v.time_usec
        v.setpoint = sp
        v.last_setpoint_us = v.time_usec
        v.counters["setpoint_accepted"] += 1
        if v.behaviour is not Behaviour.EXTERNAL:
            if v.behaviour is not Behaviour.TAKEOFF:
                v.hold.reset()
            v.enter(Behaviour.EXTERNAL)
        return True

    def on_position_target(self, v, m) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED in GUIDED (not GUIDED_NOGPS), LOCAL_NED only."""
        if v.custom_mode != CopterMode.GUIDED:
            v.counters["setpoint_not_in_guided"] += 1
            return True
        t = position_target_of(m)
        if isinstance(t, str):
            v.counters[f"position_target_{t}"] += 1
            return t not in ("non_finite",)
        v.setpoint = ExternalSetpoint(None, (0.0, 0.0, 0.0), None, 0.0, 0.0, 0, v.time_usec, position=t)
        v.last_setpoint_us = v.time_usec
        v.counters["setpoint_accepted"] += 1
        if v.behaviour is not Behaviour.EXTERNAL:
            v.hold.reset()
            v.enter(Behaviour.EXTERNAL)
        return True

    # ---- rules in time ------------------------------------------------------------------------
    def tick(self, v) -> None:
        if v.behaviour is Behaviour.EXTERNAL and v.custom_mode in [int(x) for x in GUIDED_MODES]:
            timeout = float(v.params.get("GUID_TIMEOUT"))
            sp = v.setpoint
            if sp is not None and sp.position is not None and sp.position.all_positions:
                pass  # a position target stays in force (ArduPilot times out velocity and angle control only)
            elif v.setpoint_age_s() > timeout:
                v.counters["guided_timeout"] += 1
                # angle control levels and holds altitude; velocity control stops and holds position
                v.enter(Behaviour.HOLD if sp is not None and sp.position is not None else Behaviour.LEVEL_ALT_HOLD)
        if v.armed and v.landed and v.landed_since_us is not None:
            landed_s = (v.time_usec - v.landed_since_us) * 1e-6
            since_arm_s = (v.time_usec - v.armed_at_us) * 1e-6
            delay = float(v.params.get("DISARM_DELAY"))
            if delay > 0 and min(landed_s, since_arm_s) >= delay and v.behaviour is not Behaviour.TAKEOFF:
                v.set_armed(False, "Disarming motors (auto-disarm)")

    def on_landed(self, v) -> None:
        if v.armed and v.custom_mode == CopterMode.LAND:
            v.set_armed(False, "Disarming motors (landed)")

    def after_step(self, v) -> None:
        if v.behaviour is Behaviour.TAKEOFF and v.armed and not v.landed:
            if abs(v.airframe.x[2] - v.takeoff_z_enu_m) < 0.15 and abs(v.airframe.x[5]) < 0.3:
                hp = v.hold_pos_enu_m
                v.enter(Behaviour.HOLD, (hp[0], hp[1], v.takeoff_z_enu_m))
