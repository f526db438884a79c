"""Every difference between PX4 and ArduPilot Copter that the runner has to know, in one place.

                    PX4 (v1.15 SITL)                         ArduPilot Copter (SITL)
identify            HEARTBEAT.autopilot = PX4 (12)           ARDUPILOTMEGA (3)
offboard mode       OFFBOARD (main 6)                        GUIDED_NOGPS (20), GUID_OPTIONS bit 3
                                                             (value 8) so thrust is thrust
setpoints applied   only in OFFBOARD                         in GUIDED and GUIDED_NOGPS
telemetry           ODOMETRY (one consistent message)        LOCAL_POSITION_NED + ATTITUDE_QUATERNION
                                                             (nothing but HEARTBEAT until requested;
                                                             LOCAL_POSITION_NED once the EKF has an
                                                             origin, ~40 s after boot)
hover thrust        MPC_THR_HOVER                            MOT_THST_HOVER
engage order        arm (in its hold mode), then OFFBOARD    GUIDED_NOGPS, then arm
                    (arming in OFFBOARD needs the stream)
hold / land         AUTO.LOITER / AUTO.LAND                  GUIDED (needs a position) / LAND
stream loss         COM_OF_LOSS_T then COM_OBL_RC_ACT        GUID_TIMEOUT: levels and holds altitude
int parameters      bytewise in the float field              cast to float
ground truth (SITL) HIL_STATE_QUATERNION (time_usec 0)       SIM_STATE (no timestamp)
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.modes import (
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    CopterMode,
    Px4MainMode,
    copter_mode_name,
    px4_mode_name,
    px4_split_custom_mode,
)
from offboard.link.telemetry import Source

MULTIROTOR_TYPES = frozenset(
    {
        mav.MAV_TYPE_QUADROTOR,
        mav.MAV_TYPE_COAXIAL,
        mav.MAV_TYPE_HELICOPTER,
        mav.MAV_TYPE_HEXAROTOR,
        mav.MAV_TYPE_OCTOROTOR,
        mav.MAV_TYPE_TRICOPTER,
        mav.MAV_TYPE_DODECAROTOR,
    }
)

# ArduPilot's GUID_OPTIONS bit 3 (value 8): SET_ATTITUDE_TARGET's thrust field is thrust
GUID_OPTIONS_THRUST_AS_THRUST = 8

# PARAM_VALUE.param_type values that are integers (PX4 sends those bytewise in the float field)
INT_PARAM_TYPES = frozenset(
    {
        mav.MAV_PARAM_TYPE_UINT8,
        mav.MAV_PARAM_TYPE_INT8,
        mav.MAV_PARAM_TYPE_UINT16,
        mav.MAV_PARAM_TYPE_INT16,
        mav.MAV_PARAM_TYPE_UINT32,
        mav.MAV_PARAM_TYPE_INT32,
        mav.MAV_PARAM_TYPE_UINT64,
        mav.MAV_PARAM_TYPE_INT64,
    }
)


class AutopilotKind(str, Enum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


@dataclass(frozen=True, slots=True)
class HeartbeatInfo:
    sysid: int
    compid: int
    autopilot: int
    mav_type: int
    base_mode: int
    custom_mode: int
    system_status: int
    rx_s: float

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def heartbeat_info(msg, rx_s: float) -> HeartbeatInfo:
    return HeartbeatInfo(
        msg.get_srcSystem(),
        msg.get_srcComponent(),
        msg.autopilot,
        msg.type,
        msg.base_mode,
        msg.custom_mode,
        msg.system_status,
        rx_s,
    )


# MAV_TYPEs of components that are not the vehicle's flight controller, whatever MAV_AUTOPILOT they
# claim (a companion computer, a gimbal or a camera may say GENERIC, a tracker runs ArduPilot)
COMPONENT_TYPES = frozenset(
    {
        mav.MAV_TYPE_GCS,
        mav.MAV_TYPE_ONBOARD_CONTROLLER,
        mav.MAV_TYPE_ANTENNA_TRACKER,
        mav.MAV_TYPE_GIMBAL,
        mav.MAV_TYPE_CAMERA,
        mav.MAV_TYPE_ADSB,
        mav.MAV_TYPE_CHARGING_STATION,
        mav.MAV_TYPE_FLARM,
        mav.MAV_TYPE_SERVO,
        mav.MAV_TYPE_ODID,
        mav.MAV_TYPE_BATTERY,
        mav.MAV_TYPE_PARACHUTE,
        mav.MAV_TYPE_LOG,
        mav.MAV_TYPE_OSD,
        mav.MAV_TYPE_IMU,
        mav.MAV_TYPE_GPS,
        mav.MAV_TYPE_WINCH,
        mav.MAV_TYPE_ILLUMINATOR,
        mav.MAV_TYPE_GRIPPER,
    }
)


def is_autopilot_heartbeat(hb: HeartbeatInfo) -> bool:
    """A flight controller's heartbeat (not a GCS's, a companion computer's, a camera's or our own)."""
    return hb.autopilot != mav.MAV_AUTOPILOT_INVALID and hb.mav_type not in COMPONENT_TYPES


class IdentifyError(ValueError):
    """The heartbeat is not from an autopilot this runner can fly."""


def identify(hb: HeartbeatInfo, requested: str = "auto") -> Autopilot:
    """The profile for this heartbeat; `requested` (auto|px4|ardupilot) must agree with it."""
    if hb.autopilot == mav.MAV_AUTOPILOT_PX4:
        kind = AutopilotKind.PX4
    elif hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        kind = AutopilotKind.ARDUPILOT
    else:
        kind = None
    if requested != "auto":
        forced = AutopilotKind(requested)
        if kind is not None and kind is not forced:
            raise IdentifyError(f"--autopilot {requested} given, but the heartbeat says {kind.value}")
        kind = forced
    if kind is None:
        raise IdentifyError(
            f"heartbeat from sysid {hb.sysid} reports autopilot {hb.autopilot}, neither PX4 (12) nor "
            "ArduPilot (3); pass --autopilot px4|ardupilot to fly it anyway"
        )
    if hb.mav_type not in MULTIROTOR_TYPES:
        raise IdentifyError(f"vehicle type {hb.mav_type} is not a multicopter; this runner flies multicopters")
    return PX4 if kind is AutopilotKind.PX4 else ARDUPILOT


@dataclass(frozen=True)
class Autopilot:
    """The per-autopilot facts (see the module docstring). Mode values are custom_mode values."""

    kind: AutopilotKind
    offboard_mode: int
    hold_mode: int
    land_mode: int
    telemetry_source: Source
    hover_thrust_param: str
    engage_order: tuple[str, ...]  # "arm" and "offboard", in the order the autopilot wants them
    # the position baseline (SET_POSITION_TARGET_LOCAL_NED; position_baseline()): a landed start
    # needs the autopilot's own NAV_TAKEOFF after arming (ArduPilot GUIDED keeps a landed vehicle
    # on the ground under position targets), and the offboard mode is one where the autopilot
    # holds position on its own, so a vehicle armed in it is taken over as from a hold
    takeoff_when_landed: bool = False
    offboard_holds_position: bool = False

    @property
    def name(self) -> str:
        return "PX4" if self.kind is AutopilotKind.PX4 else "ArduPilot"

    @property
    def offboard_name(self) -> str:
        return self.mode_name(self.offboard_mode)

    def mode_name(self, custom_mode: int) -> str:
        if self.kind is AutopilotKind.PX4:
            return px4_mode_name(custom_mode)
        return copter_mode_name(custom_mode)

    def is_offboard(self, custom_mode: int) -> bool:
        if self.kind is AutopilotKind.PX4:
            return px4_split_custom_mode(custom_mode)[0] == Px4MainMode.OFFBOARD
        return custom_mode == self.offboard_mode

    def same_mode(self, custom_mode: int, wanted: int) -> bool:
        if self.kind is AutopilotKind.PX4:
            main, sub = px4_split_custom_mode(custom_mode)
            wmain, wsub = px4_split_custom_mode(wanted)
            return main == wmain and (wsub == 0 or sub == wsub)
        return custom_mode == wanted

    def applies_setpoints_in(self, custom_mode: int) -> bool:
        """Whether SET_ATTITUDE_TARGET takes effect in this mode (so pre-streaming would fly)."""
        if self.kind is AutopilotKind.PX4:
            return self.is_offboard(custom_mode)
        return custom_mode in (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS)

    def set_mode_params(self, custom_mode: int) -> tuple[float, ...]:
        """MAV_CMD_DO_SET_MODE params 1..7 for this custom_mode."""
        if self.kind is AutopilotKind.PX4:
            main, sub = px4_split_custom_mode(custom_mode)
            return (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub), 0.0, 0.0, 0.0, 0.0)
        return (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0)

    def telemetry_messages(self) -> tuple[int, ...]:
        if self.telemetry_source is Source.ODOMETRY:
            return (mav.MAVLINK_MSG_ID_ODOMETRY,)
        return (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)

    @property
    def truth_message_id(self) -> int:
        """The simulator's ground truth that the autopilot's SITL offers (a real vehicle refuses)."""
        if self.kind is AutopilotKind.PX4:
            return mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
        return mav.MAVLINK_MSG_ID_SIM_STATE

    def fallback_hold_mode(self) -> int | None:
        """Where to go when the hold mode is refused (ArduPilot GUIDED needs a position)."""
        return self.land_mode if self.kind is AutopilotKind.ARDUPILOT else None

    def position_baseline(self) -> Autopilot:
        """The profile for flying the reference with the autopilot's own position controller: PX4
        in OFFBOARD as for attitude setpoints; ArduPilot in GUIDED (GUIDED_NOGPS takes no position
        target), after NAV_TAKEOFF when landed, and BRAKE to hold: GUIDED itself would keep flying
        the last target, velocity feed-forward included, until its timeout."""
        if self.kind is AutopilotKind.PX4:
            return self
        return replace(
            self,
            offboard_mode=int(CopterMode.GUIDED),
            hold_mode=int(CopterMode.BRAKE),
            takeoff_when_landed=True,
            offboard_holds_position=True,
        )

    # -- parameters -------------------------------------------------------------------------
    def decode_param(self, value: float, param_type: int) -> float:
        """PARAM_VALUE.param_value as a number: PX4 packs integers bytewise into the float."""
        if self.kind is AutopilotKind.PX4 and param_type in INT_PARAM_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        return float(value)

    def encode_param(self, value: float, param_type: int) -> float:
        if self.kind is AutopilotKind.PX4 and param_type in INT_PARAM_TYPES:
            return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]
        return float(value)

    def valid_hover_thrust(self, value: float | None) -> bool:
        return value is not None and math.isfinite(value) and 0.05 <= value <= 0.95


PX4 = Autopilot(
    kind=AutopilotKind.PX4,
    offboard_mode=PX4_OFFBOARD,
    hold_mode=PX4_HOLD,
    land_mode=PX4_LAND,
    telemetry_source=Source.ODOMETRY,
    hover_thrust_param="MPC_THR_HOVER",
    engage_order=("arm", "offboard"),
)

ARDUPILOT = Autopilot(
    kind=AutopilotKind.ARDUPILOT,
    offboard_mode=int(CopterMode.GUIDED_NOGPS),
    hold_mode=int(CopterMode.GUIDED),
    land_mode=int(CopterMode.LAND),
    telemetry_source=Source.POSITION_AND_ATTITUDE,
    hover_thrust_param="MOT_THST_HOVER",
    engage_order=("offboard", "arm"),
)
