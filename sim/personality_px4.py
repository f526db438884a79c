"""PX4 personality (as PX4 v1.15 / v1.16 SITL behaves on its offboard link).

Rules imitated (commander, mavlink_receiver.cpp, mavlink_messages):
- HEARTBEAT: autopilot PX4, custom_mode = main << 16 | sub << 24; STANDBY disarmed, ACTIVE armed.
- Boots disarmed in AUTO.LOITER (Hold) on the ground; `--spawn hover` starts armed in Hold in the air.
- COMPONENT_ARM_DISARM: param2 = 21196 forces. Arming in OFFBOARD needs a live setpoint stream
  (one within COM_OF_LOSS_T); arming in LAND is refused; disarming in the air is refused unless
  forced. Refusals answer TEMPORARILY_REJECTED with a STATUSTEXT, as commander does.
- DO_SET_MODE (param1 with CUSTOM_MODE_ENABLED, param2 main, param3 sub) and the SET_MODE message.
  OFFBOARD while armed needs the stream; while disarmed it is accepted without one (the stream is
  then required to arm). Manual modes are refused (no RC). POSITION is flown as a position hold
  (sticks centred).
- NAV_TAKEOFF (param7 = AMSL altitude, NaN: MIS_TAKEOFF_ALT above home) and NAV_LAND. LAND descends
  at MPC_Z_V_AUTO_DN high up and slows to MPC_LAND_SPEED below MPC_LAND_ALT2 (land_descent_speed_m_s).
- MPC_THR_HOVER reports the thrust the vehicle really hovers at (sim.params.hover_thrust_norm).
- SET_ATTITUDE_TARGET, target sysid/compid ours or 0: every one keeps the offboard stream alive;
  it is applied only in OFFBOARD. type_mask bit by bit: 1/2/4 drop that body-rate feed-forward,
  32 THRUST_BODY_SET takes thrust from -thrust_body[2], 64 keeps the previous thrust, 128 flies
  body rates only (all three needed). NaN fields or a non-unit quaternion: counted, ignored.
- Without a GPS fix (`vehicle.gps_fix = false`: local position from an external source) Hold and
  Takeoff are refused (mode and arming, TEMPORARILY_REJECTED); the vehicle boots in Position.
- Failsafes: no setpoint for COM_OF_LOSS_T in OFFBOARD -> COM_OBL_RC_ACT (0 Position, 1 Altitude
  (flown as Position), 3 Return (flown as Land), 4 Land, 5 Hold, 7 Disarm, 2 and 6 Hold; any other
  value Position, as failsafe.cpp's `default:`). COM_OF_LOSS_T is taken as commander takes it,
  cast to microseconds (`px4_offboard_timeout_us`): -1, 0, inf or 1e30 make the stream never live
  (arming and switching to OFFBOARD refused), 100 flies the last setpoint for 100 s. Auto-disarm on the ground after
  COM_DISARM_PRFLT s without a take-off and COM_DISARM_LAND s after landing. TAKEOFF ends in Hold.
"""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3, is_finite
from offboard.link.mavlink_extras import ARM_DISARM_FORCE_MAGIC
from offboard.link.modes import (
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_TAKEOFF,
    Px4AutoSubMode,
    Px4MainMode,
    px4_custom_mode,
    px4_mode_name,
    px4_split_custom_mode,
)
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
    TYPEMASK_THRUST_BODY_SET,
    ExternalSetpoint,
    external_attitude,
    position_setpoint,
    position_target_of,
    quat_unit_ok,
    thrust_body_of,
)

F, I = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32

# modes that need a global position (GPS fix); Position, Land and Offboard run on local position
NEEDS_GLOBAL_POSITION = (PX4_HOLD, PX4_TAKEOFF)

# COM_OBL_RC_ACT values
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)
_U64 = 1 << 64
_I64_MIN_AS_U64 = 1 << 63  # x86-64's "integer indefinite" 0x8000000000000000


def px4_offboard_timeout_us(com_of_loss_t_s: float) -> int:
    """`static_cast<hrt_abstime>(_param_com_of_loss_t.get() * 1_s)` (offboardCheck.cpp) as the
    x86-64 SITL computes it: the product in float32, then gcc's float-to-uint64 conversion (below
    2^63 cvttss2si, which gives 0x8000000000000000 for NaN and for what does not fit an int64, a
    negative value wrapping to 2^64 - |x|; from 2^63 on cvttss2si of x - 2^63 with bit 63 flipped,
    so inf and anything past 2^64 give 0). Measured on PX4 SITL: 1e30, inf and -1 deny arming in
    OFFBOARD (never live), 5 and 100 fly the last setpoint that long, NaN (once in force) never
    fails over. The setpoints count as live while now < (last + this) mod 2^64 (so -1 wraps to
    last - 1 s, never live, except within PX4's first second after boot)."""
    product = float32(float32(com_of_loss_t_s) * 1e6)
    if math.isnan(product):
        return _I64_MIN_AS_U64
    if product >= 2.0**63:
        rest = product - 2.0**63
        return 0 if rest >= 2.0**63 else int(rest) ^ _I64_MIN_AS_U64
    if product < -(2.0**63):
        return _I64_MIN_AS_U64
    return int(product) % _U64


def offboard_stream_live(v: VehicleView) -> bool:
    """offboardCheck.cpp: now < last setpoint + COM_OF_LOSS_T, in uint64 microseconds."""
    age_s = v.setpoint_age_s()
    if not math.isfinite(age_s):
        return False  # none yet
    last_us = v.time_usec - round(age_s * 1e6)
    deadline_us = (last_us + px4_offboard_timeout_us(float(v.params.get("COM_OF_LOSS_T")))) % _U64
    return v.time_usec < deadline_us


def land_descent_speed_m_s(
    height_m: float, alt1_m: float, alt2_m: float, land_speed_m_s: float, vel_max_dn_m_s: float, auto_dn_m_s: float
) -> float:
    """PX4's LAND descent speed at a height above home (FlightTaskAuto::_prepareLandSetpoints,
    v1.14 to v1.16): MPC_LAND_SPEED below MPC_LAND_ALT2, MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1,
    linear in the height between (math::interpolate); MPC_LAND_ALT1 is raised to MPC_LAND_ALT2
    when set below it (updateParams). The trajectory generator then caps every auto-mode descent
    at MPC_Z_V_AUTO_DN (FlightTaskAuto::_updateTrajConstraints)."""
    alt1_m = max(alt1_m, alt2_m)
    if height_m <= alt2_m:
        speed = land_speed_m_s
    elif height_m >= alt1_m:
        speed = vel_max_dn_m_s
    else:
        speed = land_speed_m_s + (height_m - alt2_m) / (alt1_m - alt2_m) * (vel_max_dn_m_s - land_speed_m_s)
    return min(speed, auto_dn_m_s)


def land_speed_m_s(v: VehicleView) -> float:
    """LAND's descent speed now. PX4 measures the height from a distance sensor when it has one,
    else above home (FlightTask::_evaluateDistanceToGround); this vehicle has none: above home."""
    p = v.params
    return land_descent_speed_m_s(
        v.pos_enu_m[2] + v.home.pos_ned_m[2],
        float(p.get("MPC_LAND_ALT1")),
        float(p.get("MPC_LAND_ALT2")),
        float(p.get("MPC_LAND_SPEED")),
        float(p.get("MPC_Z_VEL_MAX_DN")),
        float(p.get("MPC_Z_V_AUTO_DN")),
    )


def takeoff_altitude(v: VehicleView, alt_amsl_m: float) -> tuple[float | None, tuple[StatusText, ...], Decision | None]:
    """NAV_TAKEOFF's param7 as PX4's Navigator reads it (`Takeoff::set_takeoff_position`): NaN means
    MIS_TAKEOFF_ALT above home (None), a target below home + MIS_TAKEOFF_ALT is raised to it (with
    PX4's "Using minimum takeoff altitude" when more than 0.1 m below). PX4 puts any other float
    straight into its setpoint; here an infinite one, or one more than MAX_TAKEOFF_HEIGHT_M above
    home, is a DENIED refusal (the third item) instead of a climb without limit."""
    if math.isnan(alt_amsl_m):
        return None, (), None
    min_height_m = float(v.params.get("MIS_TAKEOFF_ALT"))
    height_m = alt_amsl_m - v.home.alt_m
    if not math.isfinite(height_m) or height_m > MAX_TAKEOFF_HEIGHT_M:
        text = f"Takeoff denied: {height_m:.6g} m above home (limit {MAX_TAKEOFF_HEIGHT_M:.0f} m)"
        return None, (), Decision(mav.MAV_RESULT_DENIED, (StatusText(mav.MAV_SEVERITY_CRITICAL, text),))
    if height_m >= min_height_m:
        return alt_amsl_m, (), None
    texts: tuple[StatusText, ...] = ()
    if height_m < min_height_m - 0.1:
        texts = (StatusText(mav.MAV_SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {min_height_m:.2f} m"),)
    return v.home.alt_m + min_height_m, texts, None


def _refused(text: str) -> Decision:
    """PX4's commander refuses with TEMPORARILY_REJECTED and says why in a CRITICAL STATUSTEXT."""
    return Decision(mav.MAV_RESULT_TEMPORARILY_REJECTED, (StatusText(mav.MAV_SEVERITY_CRITICAL, text),))


# ---- the geofence (Navigator's geofence, GF_*) ------------------------------------------------
GF_NONE, GF_WARN, GF_HOLD, GF_RETURN, GF_TERMINATE, GF_LAND = range(6)  # GF_ACTION values

PX4_FENCE_PARAMS = (
    ParamSpec(
        "GF_ACTION", GF_HOLD, I, "on a breach: 0 none, 1 warn, 2 Hold, 3 Return (Land here), 4 terminate, 5 Land"
    ),
    ParamSpec("GF_MAX_HOR_DIST", 0.0, F, "largest horizontal distance from home, m (0: off)"),
    ParamSpec("GF_MAX_VER_DIST", 0.0, F, "largest height above home, m (0: off)"),
    ParamSpec("GF_PREDICT", 0, I, "pre-emptive breach prediction (PX4's default off; not imitated)"),
)


class Px4Fence:
    """PX4's geofence as Navigator checks it on the estimated global position (GF_SOURCE 0): the
    uploaded polygons and circles (2-D: PX4 ignores their altitude), GF_MAX_VER_DIST above home and
    GF_MAX_HOR_DIST from home; no minimum altitude exists. A new breach while armed and flying takes
    GF_ACTION (Hold: AUTO.LOITER where the vehicle stops; Land: AUTO.LAND; Return is flown as Land,
    this vehicle has no Return; terminate disarms), announced as a CRITICAL STATUSTEXT ("Geofence
    exceeded max vertical / horizontal distance by X m", Navigator's words; "Geofence violation"
    for the polygon: our wording, PX4 1.15 words it through its failsafe framework, not verified)."""

    read_back = staticmethod(gf.as_px4_stores)

    def breaches(self, v: VehicleView, fence: gf.Fence, pos_enu_m: Vec3) -> frozenset[str]:
        if not v.armed or v.landed:
            return frozenset()
        found = set()
        if gf.outside(fence.regions, pos_enu_m):
            found.add(gf.POLYGON)
        h = v.home.pos_ned_m
        height_m = pos_enu_m[2] + h[2]
        distance_m = math.hypot(pos_enu_m[0] - h[1], pos_enu_m[1] - h[0])
        max_ver, max_hor = float(v.params.get("GF_MAX_VER_DIST")), float(v.params.get("GF_MAX_HOR_DIST"))
        if max_ver > 0 and height_m > max_ver:
            found.add(gf.MAX_ALT)
        if max_hor > 0 and distance_m > max_hor:
            found.add(gf.CIRCLE)
        fence.rule_state["excess_m"] = {gf.MAX_ALT: height_m - max_ver, gf.CIRCLE: distance_m - max_hor}
        return frozenset(found)

    def on_breach(self, v: VehicleView, fence: gf.Fence, new: frozenset[str]) -> Decision:
        action = int(v.params.get("GF_ACTION"))
        excess_m = fence.rule_state["excess_m"]
        if action == GF_NONE:
            return NOTHING
        words = {gf.MAX_ALT: "vertical", gf.CIRCLE: "horizontal"}
        texts = tuple(
            StatusText(mav.MAV_SEVERITY_CRITICAL, f"Geofence exceeded max {w} distance by {excess_m[b]:.1f} m")
            for b, w in words.items()
            if b in new
        )
        if gf.POLYGON in new:
            texts += (StatusText(mav.MAV_SEVERITY_CRITICAL, "Geofence violation"),)
        if action == GF_WARN or v.custom_mode == PX4_LAND:
            return Decision(texts=texts)
        if action == GF_TERMINATE:
            return Decision(texts=texts, arming=Arming(False, "Flight termination active"))
        if action == GF_HOLD and v.gps_fix:
            return Decision(texts=texts, custom_mode=PX4_HOLD, enter=Enter(Behaviour.HOLD))
        return Decision(
            texts=texts, custom_mode=PX4_LAND, land_speed_m_s=land_speed_m_s(v), enter=Enter(Behaviour.LAND)
        )

    def on_cleared(self, v: VehicleView, fence: gf.Fence) -> Decision:
        return NOTHING


class Px4Personality:
    name = "px4"
    autopilot = mav.MAV_AUTOPILOT_PX4
    int_encoding = IntEncoding.BYTEWISE
    set_mode_ack_command = mav.MAV_CMD_DO_SET_MODE  # PX4 answers SET_MODE as the command
    truth_messages = frozenset({mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})  # PX4 SITL's ground truth
    fence_rules: gf.FenceRules = Px4Fence()
    takeoff_reset: TakeoffResetParams | None = TakeoffResetParams()  # EKF2 resets after every take-off
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | mav.FIRMWARE_VERSION_TYPE_OFFICIAL  # v1.15.0
    capabilities = (
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )

    def param_specs(self, sysid: int, hover_thrust_norm: float) -> tuple[ParamSpec, ...]:
        return (
            ParamSpec("COM_OF_LOSS_T", 1.0, F, "offboard setpoint loss timeout, s", non_finite_in_force=True),
            ParamSpec(
                "COM_OBL_RC_ACT", 0, I, "action on offboard loss: 0 Position, 1 Altitude, 4 Land, 5 Hold, 7 Disarm"
            ),
            ParamSpec("COM_RCL_EXCEPT", 0, I, "RC loss exceptions bitmask: 0 Mission, 1 Hold, 2 Offboard"),
            ParamSpec(
                "MPC_THR_HOVER",
                hover_thrust_norm,
                F,
                "hover thrust, normalized: what the vehicle hovers at (a tuned PX4 has learned it)",
            ),
            ParamSpec("MAV_FWDEXTSP", 1, I, "forward external setpoints"),
            ParamSpec("COM_DISARM_LAND", 2.0, F, "auto-disarm after landing, s"),
            ParamSpec("COM_DISARM_PRFLT", 10.0, F, "auto-disarm when armed and not taken off, s"),
            ParamSpec("MIS_TAKEOFF_ALT", 2.5, F, "take-off altitude above home, m"),
            ParamSpec("MPC_TKO_SPEED", 1.5, F, "take-off climb speed, m/s"),
            ParamSpec("MPC_LAND_SPEED", 0.7, F, "landing descent speed below MPC_LAND_ALT2, m/s"),
            ParamSpec("MPC_LAND_ALT1", 10.0, F, "LAND slows down from MPC_Z_VEL_MAX_DN below this height, m"),
            ParamSpec("MPC_LAND_ALT2", 5.0, F, "LAND descends at MPC_LAND_SPEED below this height, m"),
            ParamSpec("MPC_Z_V_AUTO_DN", 1.5, F, "descent speed limit of the auto modes, m/s"),
            ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, F, "maximum descent speed (LAND's speed at MPC_LAND_ALT1), m/s"),
            ParamSpec("COM_RC_IN_MODE", 4, I, "RC input: 4 = none (stick input disabled)"),
            ParamSpec("NAV_DLL_ACT", 0, I, "data-link loss action (disabled)"),
            ParamSpec("MAV_SYS_ID", sysid, I, "MAVLink system id"),
            ParamSpec("MAV_COMP_ID", 1, I, "MAVLink component id"),
            ParamSpec("SYS_HITL", 0, I, "hardware in the loop (off)"),
            *PX4_FENCE_PARAMS,
        )

    def default_streams_hz(self) -> dict[int, float]:
        return {
            mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
            mav.MAVLINK_MSG_ID_ATTITUDE: 100.0,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
            mav.MAVLINK_MSG_ID_ODOMETRY: 30.0,
            mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
            mav.MAVLINK_MSG_ID_TIMESYNC: 10.0,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
            mav.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
            mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
        }

    def mode_name(self, custom_mode: int) -> str:
        return px4_mode_name(custom_mode)

    def base_mode_flags(self, custom_mode: int) -> int:
        return mav.MAV_MODE_FLAG_STABILIZE_ENABLED | (
            mav.MAV_MODE_FLAG_GUIDED_ENABLED if custom_mode != PX4_POSCTL else mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )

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
            0x26AC,
            0x0011,
            0x4F464642 + sysid,
            [0] * 18,
        )

    # ---- lifecycle --------------------------------------------------------------------------
    def spawn(self, v: VehicleView, spawn: str) -> Decision:
        mode = PX4_HOLD if v.gps_fix else PX4_POSCTL
        if spawn == "hover":
            return Decision(arming=Arming(True), custom_mode=mode, enter=Enter(Behaviour.HOLD))
        return Decision(custom_mode=mode, enter=Enter(Behaviour.IDLE))

    def _mode(self, v: VehicleView, custom_mode: int, home_z_enu_m: float | None = None) -> Decision:
        """Enter a mode whose checks passed (home_z_enu_m: the home it will be, when not the current one)."""
        if custom_mode == PX4_OFFBOARD:
            return Decision(custom_mode=custom_mode, enter=Enter(Behaviour.EXTERNAL))
        if custom_mode == PX4_LAND:
            return Decision(custom_mode=custom_mode, land_speed_m_s=land_speed_m_s(v), enter=Enter(Behaviour.LAND))
        if custom_mode == PX4_TAKEOFF:
            return self._takeoff(v, None, home_z_enu_m)
        return Decision(custom_mode=custom_mode, enter=Enter(Behaviour.HOLD))  # HOLD, POSITION

    def _takeoff(self, v: VehicleView, alt_amsl_m: float | None, home_z_enu_m: float | None = None) -> Decision:
        home_z_enu = -v.home.pos_ned_m[2] if home_z_enu_m is None else home_z_enu_m
        if alt_amsl_m is not None and math.isfinite(alt_amsl_m):
            target = home_z_enu + (alt_amsl_m - v.home.alt_m)
        else:
            target = home_z_enu + float(v.params.get("MIS_TAKEOFF_ALT"))
        return Decision(
            custom_mode=PX4_TAKEOFF,
            enter=Enter(Behaviour.TAKEOFF),
            takeoff=Takeoff(max(target, v.pos_enu_m[2]), float(v.params.get("MPC_TKO_SPEED"))),
        )

    def request_mode(self, v: VehicleView, main: int, sub: int) -> Decision:
        """The answer to a mode request: entering it when accepted, a refusal with its text when not."""
        if main == Px4MainMode.AUTO and sub == 0:
            sub = Px4AutoSubMode.LOITER
        wanted = px4_custom_mode(main, sub if main == Px4MainMode.AUTO else 0)
        if wanted in NEEDS_GLOBAL_POSITION and not v.gps_fix:
            return _refused(f"Switching to {px4_mode_name(wanted)} is currently not possible: no global position")
        accepted = mav.MAV_RESULT_ACCEPTED
        if wanted in (PX4_HOLD, PX4_POSCTL, PX4_LAND, PX4_TAKEOFF):
            if wanted != v.custom_mode or wanted == PX4_TAKEOFF:
                return replace(self._mode(v, wanted), result=accepted)
            return Decision(accepted)
        if wanted == PX4_OFFBOARD:
            if v.armed and not offboard_stream_live(v):
                return _refused("Switching to Offboard is currently not possible: no offboard signal")
            return replace(self._mode(v, wanted), result=accepted)
        if main in (Px4MainMode.MANUAL, Px4MainMode.ALTCTL, Px4MainMode.STABILIZED, Px4MainMode.ACRO):
            return _refused(f"Switching to {px4_mode_name(wanted)} is currently not possible: no manual control input")
        return _refused(f"Switching to {px4_mode_name(wanted)} is not supported by the simulated vehicle")

    # ---- messages ---------------------------------------------------------------------------
    def on_command(self, v: VehicleView, c: CommandContext) -> Decision:
        p = c.params
        cmd = c.command
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(v, p)
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not (is_finite(p[0:3]) and int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return Decision(mav.MAV_RESULT_DENIED)
            return self.request_mode(v, int(p[1]), int(p[2]))
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            alt_amsl_m, texts, refusal = takeoff_altitude(v, p[6])
            return refusal or replace(self._takeoff(v, alt_amsl_m), result=mav.MAV_RESULT_ACCEPTED, texts=texts)
        if cmd == mav.MAV_CMD_NAV_LAND:
            return replace(self._mode(v, PX4_LAND), result=mav.MAV_RESULT_ACCEPTED)
        if cmd == mav.MAV_CMD_DO_SET_HOME:
            return Decision(mav.MAV_RESULT_ACCEPTED if math.isfinite(p[0]) else mav.MAV_RESULT_DENIED)
        return NOTHING

    def _arm_disarm(self, v: VehicleView, p) -> Decision:
        if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
            return Decision(
                mav.MAV_RESULT_DENIED,
                (StatusText(mav.MAV_SEVERITY_CRITICAL, f"Unsupported ARM_DISARM param: {p[0]:.3f}"),),
            )
        forced = math.isfinite(p[1]) and round(p[1]) == ARM_DISARM_FORCE_MAGIC
        if round(p[0]) == 1:
            return self._arm(v, forced)
        if not v.armed:
            return Decision(mav.MAV_RESULT_ACCEPTED)
        if not v.landed and not forced:
            return _refused("Disarming denied: not landed")
        return Decision(mav.MAV_RESULT_ACCEPTED, arming=Arming(False, "Disarmed by external command"))

    def _arm(self, v: VehicleView, forced: bool) -> Decision:
        if v.armed:
            return Decision(mav.MAV_RESULT_ACCEPTED)
        if not forced:
            if v.prearm_failure is not None:  # a boot: the estimate has not converged
                return _refused(v.prearm_failure)
            if v.custom_mode == PX4_OFFBOARD and not offboard_stream_live(v):
                return _refused("Arming denied: no offboard signal")
            if v.custom_mode == PX4_LAND:
                return _refused("Arming denied: not allowed in Land mode")
            if v.custom_mode in NEEDS_GLOBAL_POSITION and not v.gps_fix:
                return _refused(f"Arming denied: {px4_mode_name(v.custom_mode)} requires a global position")
        # arming on the ground moves home to here (the vehicle sets it as it arms)
        mode = self._mode(v, v.custom_mode, v.pos_enu_m[2] if v.landed else None)
        return replace(mode, result=mav.MAV_RESULT_ACCEPTED, arming=Arming(True, "Armed by external command"))

    def on_set_mode_message(self, v: VehicleView, base_mode: int, custom_mode: int) -> Decision:
        if base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            main, sub = px4_split_custom_mode(custom_mode)
            return self.request_mode(v, main, sub)
        return Decision(mav.MAV_RESULT_DENIED)

    def on_request_data_stream(self, v: VehicleView, stream_id: int, rate_hz: int, start: int) -> Decision:
        v.count("request_data_stream_ignored")  # PX4 does not implement it
        return NOTHING

    def on_attitude_target(self, v: VehicleView, m) -> Decision:
        mask = int(m.type_mask)
        q = tuple(m.q)
        rates_frd = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        thrust_body = thrust_body_of(m)
        if not is_finite((m.thrust, *rates_frd, *thrust_body)) or (
            not mask & TYPEMASK_ATTITUDE_IGNORE and not is_finite(q)
        ):
            v.count("setpoint_non_finite")
            return NOTHING
        if not mask & TYPEMASK_ATTITUDE_IGNORE and not quat_unit_ok(q):
            v.count("setpoint_non_unit_quaternion")
            return NOTHING
        if mask & TYPEMASK_ATTITUDE_IGNORE and mask & TYPEMASK_RATES_IGNORE:
            v.count("setpoint_nothing_to_fly")  # PX4 publishes no setpoint for this mask
            return Decision(advances_lockstep=True)
        R_d, rate_d = external_attitude(q, rates_frd, mask)
        if mask & TYPEMASK_THROTTLE_IGNORE:
            thrust_norm = v.setpoint.thrust_norm if v.setpoint is not None else 0.0
        elif mask & TYPEMASK_THRUST_BODY_SET:
            thrust_norm = -thrust_body[2]
        else:
            thrust_norm = m.thrust
        thrust_norm = min(1.0, max(0.0, thrust_norm))
        ff = attitude_rate_feedforward_flu(rate_d) if R_d is not None else None
        sp = ExternalSetpoint(R_d, rate_d, thrust_norm * v.max_thrust_n, 0.0, thrust_norm, mask, v.time_usec,
                              rate_feedforward_flu_rad_s=ff)  # fmt: skip
        return self._setpoint_received(v, sp)

    def on_position_target(self, v: VehicleView, m) -> Decision:
        """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED only): keeps the offboard stream alive like an
        attitude setpoint and, in OFFBOARD, is flown by the position controller."""
        t = position_target_of(m)
        if isinstance(t, str):
            v.count(f"position_target_{t}")
            return Decision(advances_lockstep=t != "non_finite")
        return self._setpoint_received(v, position_setpoint(t, v.time_usec))

    def _setpoint_received(self, v: VehicleView, sp: ExternalSetpoint) -> Decision:
        v.count("setpoint_accepted")
        if v.custom_mode != PX4_OFFBOARD:
            v.count("setpoint_not_applied")  # keeps the stream alive; applied only in OFFBOARD
        return Decision(setpoint=sp, advances_lockstep=True)

    # ---- rules in time ----------------------------------------------------------------------
    def tick(self, v: VehicleView) -> Decision:
        """The rules in time, and LAND's descent speed for this step's height."""
        d = self._tick_rules(v)
        if v.behaviour is Behaviour.LAND and d.land_speed_m_s is None:
            return replace(d, land_speed_m_s=land_speed_m_s(v))
        return d

    def _tick_rules(self, v: VehicleView) -> Decision:
        failsafe = NOTHING
        if v.armed and v.custom_mode == PX4_OFFBOARD and not offboard_stream_live(v):
            failsafe = self._offboard_loss(v)
            if failsafe.arming is not None:
                return failsafe
        if v.armed and v.landed and v.landed_since_us is not None:
            landed_s = (v.time_usec - v.landed_since_us) * 1e-6
            limit = float(v.params.get("COM_DISARM_LAND" if v.flew_since_arming else "COM_DISARM_PRFLT"))
            since_arm_s = (v.time_usec - v.armed_at_us) * 1e-6
            if limit > 0 and min(landed_s, since_arm_s) >= limit and v.custom_mode != PX4_TAKEOFF:
                reason = "Disarmed by landing" if v.flew_since_arming else "Disarmed: no takeoff"
                return replace(failsafe, arming=Arming(False, reason))
        return failsafe

    def _offboard_loss(self, v: VehicleView) -> Decision:
        """COM_OBL_RC_ACT's failover, announced by a CRITICAL STATUSTEXT."""
        action = int(v.params.get("COM_OBL_RC_ACT"))
        v.count("failsafe_offboard_loss")
        text = (StatusText(mav.MAV_SEVERITY_CRITICAL, "Failsafe: no offboard signal, activating failover"),)
        if action in (OBL_POSITION, OBL_ALTITUDE) or not 0 <= action <= OBL_DISARM:  # `default:` Position
            return replace(self._mode(v, PX4_POSCTL), texts=text)
        if action in (OBL_LAND, OBL_RETURN):
            return replace(self._mode(v, PX4_LAND), texts=text)
        if action == OBL_DISARM:
            return Decision(texts=text, arming=Arming(False, "Disarmed: offboard loss"))
        return replace(self._mode(v, PX4_HOLD if v.gps_fix else PX4_LAND), texts=text)

    def on_landed(self, v: VehicleView) -> Decision:
        return Decision(texts=(StatusText(mav.MAV_SEVERITY_INFO, "Landing detected"),))

    def after_step(self, v: VehicleView) -> Decision:
        if v.custom_mode == PX4_TAKEOFF and v.armed and not v.landed:
            z, vz = v.pos_enu_m[2], v.vel_enu_m_s[2]
            if abs(z - v.takeoff_z_enu_m) < 0.15 and abs(vz) < 0.3:
                hp = v.hold_pos_enu_m
                return Decision(
                    texts=(StatusText(mav.MAV_SEVERITY_INFO, "Takeoff complete"),),
                    custom_mode=PX4_HOLD,
                    enter=Enter(Behaviour.HOLD, (hp[0], hp[1], v.takeoff_z_enu_m)),
                )
        return NOTHING


def attitude_rate_feedforward_flu(rate_flu_rad_s: Vec3) -> Vec3:
    """What PX4 keeps of SET_ATTITUDE_TARGET's body rates when an attitude is given: only the yaw
    rate (mavlink_receiver.cpp copies body_yaw_rate to vehicle_attitude_setpoint.yaw_sp_move_rate,
    the attitude controller's yaw feed-forward); the roll and pitch rates are not used. Without an
    attitude (ATTITUDE_IGNORE) the rates are the rate setpoint, all three."""
    return (0.0, 0.0, rate_flu_rad_s[2])
