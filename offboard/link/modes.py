"""Flight-mode numbers of PX4 and ArduPilot Copter, as they appear in HEARTBEAT.custom_mode and in
MAV_CMD_DO_SET_MODE / SET_MODE. One place, shared by the runner and the simulated vehicle; the
values and names are pymavlink's (mavutil's PX4_CUSTOM_*_MODE_*, the dialect's COPTER_MODE).

PX4 packs `custom_mode = main_mode << 16 | sub_mode << 24` (px4_custom_mode.h).
ArduPilot Copter's custom_mode is the mode number itself.
"""

from __future__ import annotations

from enum import IntEnum

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.mav import mavutil

_mu = mavutil()


class Px4MainMode(IntEnum):
    MANUAL = _mu.PX4_CUSTOM_MAIN_MODE_MANUAL
    ALTCTL = _mu.PX4_CUSTOM_MAIN_MODE_ALTCTL
    POSCTL = _mu.PX4_CUSTOM_MAIN_MODE_POSCTL
    AUTO = _mu.PX4_CUSTOM_MAIN_MODE_AUTO
    ACRO = _mu.PX4_CUSTOM_MAIN_MODE_ACRO
    OFFBOARD = _mu.PX4_CUSTOM_MAIN_MODE_OFFBOARD
    STABILIZED = _mu.PX4_CUSTOM_MAIN_MODE_STABILIZED


class Px4AutoSubMode(IntEnum):
    READY = _mu.PX4_CUSTOM_SUB_MODE_AUTO_READY
    TAKEOFF = _mu.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF
    LOITER = _mu.PX4_CUSTOM_SUB_MODE_AUTO_LOITER
    MISSION = _mu.PX4_CUSTOM_SUB_MODE_AUTO_MISSION
    RTL = _mu.PX4_CUSTOM_SUB_MODE_AUTO_RTL
    LAND = _mu.PX4_CUSTOM_SUB_MODE_AUTO_LAND


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


def px4_split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_OFFBOARD = px4_custom_mode(Px4MainMode.OFFBOARD)
PX4_POSCTL = px4_custom_mode(Px4MainMode.POSCTL)
PX4_HOLD = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
PX4_LAND = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
PX4_TAKEOFF = px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)


class CopterMode(IntEnum):
    """The ArduPilot Copter flight modes (custom_mode) that the runner and the simulator use."""

    STABILIZE = mav.COPTER_MODE_STABILIZE
    ACRO = mav.COPTER_MODE_ACRO
    ALT_HOLD = mav.COPTER_MODE_ALT_HOLD
    AUTO = mav.COPTER_MODE_AUTO
    GUIDED = mav.COPTER_MODE_GUIDED
    LOITER = mav.COPTER_MODE_LOITER
    RTL = mav.COPTER_MODE_RTL
    CIRCLE = mav.COPTER_MODE_CIRCLE
    LAND = mav.COPTER_MODE_LAND
    POSHOLD = mav.COPTER_MODE_POSHOLD
    BRAKE = mav.COPTER_MODE_BRAKE
    GUIDED_NOGPS = mav.COPTER_MODE_GUIDED_NOGPS


def px4_mode_name(custom_mode: int) -> str:
    main, sub = px4_split_custom_mode(custom_mode)
    try:
        name = Px4MainMode(main).name
    except ValueError:
        return f"PX4({main},{sub})"
    if main == Px4MainMode.AUTO:
        try:
            return f"AUTO.{Px4AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO({sub})"
    return name


def copter_mode_name(custom_mode: int) -> str:
    """The mode's name in the dialect's COPTER_MODE enum (every Copter mode, not only ours)."""
    entry = mav.enums["COPTER_MODE"].get(custom_mode)
    if entry is None or entry.name == "COPTER_MODE_ENUM_END":
        return f"MODE({custom_mode})"
    return entry.name.removeprefix("COPTER_MODE_")
