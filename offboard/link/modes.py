"""Flight-mode numbers of PX4 and ArduPilot Copter, as they appear in HEARTBEAT.custom_mode and in
MAV_CMD_DO_SET_MODE / SET_MODE. One place, shared by the runner and the simulated vehicle.

PX4 packs `custom_mode = main_mode << 16 | sub_mode << 24` (px4_custom_mode.h).
ArduPilot Copter's custom_mode is the mode number itself.
"""

from __future__ import annotations

from enum import IntEnum


class Px4MainMode(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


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
    """ArduPilot Copter flight modes (custom_mode)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    POSHOLD = 16
    BRAKE = 17
    GUIDED_NOGPS = 20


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
    try:
        return CopterMode(custom_mode).name
    except ValueError:
        return f"MODE({custom_mode})"
