"""The autopilot's own offboard-loss failsafe, read and judged before arming.

Once this process is gone (killed, its host down, the link cut) nothing of ours can command the
vehicle: what it does then is the autopilot's own failsafe, set by its parameters. A stranger (or a
forgotten experiment) can set those so that the failsafe never comes, and the vehicle flies our
last setpoint on. Set-up reads them and refuses such a vehicle (Outcome.REFUSED, exit 4) with the
reason in one line; what was read goes to summary.json (`info.offboard_loss_failsafe`) and to the
console line `offboard-loss failsafe: ...`.

PX4 (commander: HealthAndArmingChecks/checks/offboardCheck.cpp, failsafe/failsafe.cpp):
- COM_OF_LOSS_T (s): the setpoints count as live while now < last + COM_OF_LOSS_T * 1 s, cast to
  an unsigned 64-bit count of microseconds. Until then PX4 flies our LAST setpoint. Measured on PX4
  SITL: -1, 0, inf and 1e30 make the cast 0 or wrap, the stream is never live and PX4 denies arming
  in OFFBOARD ("Resolve system health failures first"); -1e30 gives 2^63 us and 1e12 11.6 days:
  armed, no failover; 100 is flown for 100 s after we die (armed in OFFBOARD without setpoints, no
  failover, as long as watched). NaN is stored but not taken until another parameter changes
  (param_set sees |old - NaN| > FLT_EPSILON as "unchanged"), then it is 2^63 us: never. Refused:
  not reported, not finite, <= 0, or > LOSS_TIMEOUT_MAX_S.
- COM_OBL_RC_ACT: the action then. Every value acts: 0 Position, 1 Altitude, 2 Stabilized (the
  manual modes fall back to Hold and further when there is no RC), 3 Return, 4 Land, 5 Hold,
  6 Terminate, 7 Disarm; any other value is flown as Position (`default:` of
  fromOffboardLossActParam; measured with 99 and -1 on PX4 SITL). So it is reported, not refused;
  6 and 7 drop the vehicle, which is the owner's choice and said in the line.
- COM_RCL_EXCEPT bit 2 (Offboard): RC loss is ignored in OFFBOARD. It concerns the RC-loss action
  only, not the offboard-loss one (checkStateAndMode vs checkModeFallback), so it is reported.

ArduPilot Copter (ArduCopter/mode_guided.cpp, events.cpp, GCS_Common.cpp):
- GUID_TIMEOUT (s): in GUIDED and GUIDED_NOGPS an attitude target (and a velocity or acceleration
  one) older than max(GUID_TIMEOUT, 0.1) s is replaced by level at the current heading with a
  climb rate of zero (`angle_control_run`: it then holds its altitude, not its position, and stays
  in GUIDED). Until then ArduPilot flies our LAST attitude and thrust (measured on ArduCopter SITL
  with 100: still rolled and climbing, 65 m up, 7 s after the last setpoint; with 1e30 the SITL
  aborts with a floating point exception as GUIDED runs). A value below 0.1 is 0.1 s. NaN and inf
  are never taken (handle_param_set drops them). Refused: not reported, not finite, or
  max(GUID_TIMEOUT, 0.1) > LOSS_TIMEOUT_MAX_S.
- FS_GCS_ENABLE (with FS_GCS_TIMEOUT, s): the GCS failsafe watches heartbeats from MAV_GCS_SYSID
  (255 by default) only, not ours (SOURCE_SYSTEM 245): our death starts it only when the two are
  the same. Reported. FS_OPTIONS has no bit for a GCS failsafe in GUIDED (bit 2 is the RC failsafe
  in GUIDED; bit 4 exempts pilot-controlled modes, which GUIDED is not), so it is not read.

LOSS_TIMEOUT_MAX_S: for that long after we die the vehicle flies our last setpoint, a tilt and a
thrust meant for one control period. A tilt of 10 deg held at hover thrust drifts 0.5 g tan(10 deg)
t^2 = 0.86 t^2 m (drag aside): 8 m after 3 s, 22 m after 5 s, kilometres after 100 s (the paper
config allows 45 deg). 5 s is ArduPilot's own documented upper bound for GUID_TIMEOUT (@Range 0.1
5) and covers both defaults (PX4 1 s, ArduPilot 3 s); PX4 documents up to 60 s, refused above 5.
There is no config key to relax this: a longer timeout only ever lets a dead runner's setpoint fly
longer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

LOSS_TIMEOUT_MAX_S = 5.0
ARDUPILOT_GUID_TIMEOUT_MIN_S = 0.1  # ModeGuided::get_timeout_ms: MAX(GUID_TIMEOUT, 0.1)
PX4_DEFAULT_OF_LOSS_T_S = 1.0
ARDUPILOT_DEFAULT_GUID_TIMEOUT_S = 3.0

# COM_OBL_RC_ACT values (commander_params.c); others are flown as Position (failsafe.cpp)
PX4_OBL_ACTIONS = {
    0: "Position",
    1: "Altitude",
    2: "Stabilized",
    3: "Return",
    4: "Land",
    5: "Hold",
    6: "Terminate: motors off, the vehicle falls",
    7: "Disarm: the vehicle falls",
}
PX4_RCL_EXCEPT_OFFBOARD = 1 << 2  # COM_RCL_EXCEPT bit 2: RC loss ignored in OFFBOARD

# FS_GCS_ENABLE values (ArduCopter/Parameters.cpp); others act as RTL (failsafe_gcs_on_event)
ARDUPILOT_FS_GCS_ACTIONS = {
    0: "off",
    1: "RTL",
    2: "RTL",
    3: "SmartRTL or RTL",
    4: "SmartRTL or Land",
    5: "Land",
    6: "Auto DO_LAND_START or RTL",
    7: "Brake or Land",
}
ARDUPILOT_DEFAULT_GCS_SYSID = 255


@dataclass(frozen=True)
class LossFailsafe:
    """What was read (values: parameter name -> value, None when not reported), the console line,
    and the refusal (None: the failsafe will take over from a dead runner)."""

    values: dict[str, float | int | None]
    line: str
    refusal: str | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """For summary.json's info."""
        return {**self.values, **self.info, "refused": self.refusal}


def _int(value: float | None) -> int | None:
    """An integer parameter as an int (PARAM_VALUE carries every value as a float)."""
    return None if value is None else int(value)


def _s(value: float) -> str:
    return f"{value:g}"


def _timeout_refusal(
    name: str, value: float | None, autopilot: str, default_s: float, effective_s: float
) -> str | None:
    """Why a loss timeout (s; effective_s: what the autopilot uses) leaves a dead runner's
    setpoint flying, or None."""
    fix = f"set {name} to at most {_s(LOSS_TIMEOUT_MAX_S)} s ({autopilot}'s default {_s(default_s)})"
    if value is None:
        return (
            f"{autopilot} did not report {name}: cannot tell whether its offboard-loss failsafe "
            "would catch a dead runner"
        )
    if not math.isfinite(value):
        return f"{name} = {value}: {autopilot}'s offboard-loss timeout is not a duration; {fix}"
    if effective_s <= 0.0:
        return (
            f"{name} = {_s(value)} s: {autopilot} then never takes our setpoints as live (arming in OFFBOARD is "
            f"denied); {fix}"
        )
    if effective_s > LOSS_TIMEOUT_MAX_S:
        return (
            f"{name} = {_s(value)} s: if this runner dies, {autopilot} flies its last setpoint for {_s(effective_s)} s "
            f"before its failsafe (more than {_s(LOSS_TIMEOUT_MAX_S)} s); {fix}"
        )
    return None


def judge_px4(of_loss_t: float | None, obl_rc_act: float | None, rcl_except: float | None) -> LossFailsafe:
    """PX4's offboard-loss failsafe from COM_OF_LOSS_T (s), COM_OBL_RC_ACT and COM_RCL_EXCEPT."""
    values = {"COM_OF_LOSS_T": of_loss_t, "COM_OBL_RC_ACT": _int(obl_rc_act), "COM_RCL_EXCEPT": _int(rcl_except)}
    effective = of_loss_t if of_loss_t is not None and math.isfinite(of_loss_t) else math.nan
    refusal = _timeout_refusal("COM_OF_LOSS_T", of_loss_t, "PX4", PX4_DEFAULT_OF_LOSS_T_S, effective)
    timeout = "not reported" if of_loss_t is None else f"{_s(of_loss_t)} s"
    if obl_rc_act is None:
        action = "COM_OBL_RC_ACT not reported"
    else:
        act = int(obl_rc_act)
        name = PX4_OBL_ACTIONS.get(act, "not a documented value: flown as Position")
        action = f"COM_OBL_RC_ACT {act} ({name})"
    line = f"offboard-loss failsafe: COM_OF_LOSS_T {timeout} then {action}"
    rc_ignored = rcl_except is not None and bool(int(rcl_except) & PX4_RCL_EXCEPT_OFFBOARD)
    if rc_ignored:
        line += f"; COM_RCL_EXCEPT {int(rcl_except or 0)}: RC loss ignored in OFFBOARD"
    return LossFailsafe(values, line, refusal, {"rc_loss_ignored_in_offboard": rc_ignored})


def judge_ardupilot(
    guid_timeout: float | None,
    fs_gcs_enable: float | None,
    fs_gcs_timeout: float | None,
    gcs_sysid: float | None,
    our_sysid: int,
) -> LossFailsafe:
    """ArduPilot Copter's: GUID_TIMEOUT (s), and the GCS failsafe (FS_GCS_ENABLE, FS_GCS_TIMEOUT s,
    MAV_GCS_SYSID: whose heartbeats it watches; our_sysid: ours)."""
    values = {
        "GUID_TIMEOUT": guid_timeout,
        "FS_GCS_ENABLE": _int(fs_gcs_enable),
        "FS_GCS_TIMEOUT": fs_gcs_timeout,
        "MAV_GCS_SYSID": _int(gcs_sysid),
    }
    finite = guid_timeout is not None and math.isfinite(guid_timeout)
    effective = max(guid_timeout, ARDUPILOT_GUID_TIMEOUT_MIN_S) if finite and guid_timeout is not None else math.nan
    refusal = _timeout_refusal("GUID_TIMEOUT", guid_timeout, "ArduPilot", ARDUPILOT_DEFAULT_GUID_TIMEOUT_S, effective)
    if guid_timeout is None:
        timeout = "GUID_TIMEOUT not reported"
    else:
        timeout = f"GUID_TIMEOUT {_s(guid_timeout)} s"
        if finite and effective != guid_timeout:
            timeout += f" (ArduPilot uses {_s(effective)} s)"
    line = f"offboard-loss failsafe: {timeout} then level, climb rate zero, in GUIDED (altitude held, not position)"
    watches_us = None
    if fs_gcs_enable is None:
        line += "; FS_GCS_ENABLE not reported"
    elif int(fs_gcs_enable) == 0:
        line += "; GCS failsafe off (FS_GCS_ENABLE 0)"
    else:
        act = int(fs_gcs_enable)
        sysid = int(gcs_sysid) if gcs_sysid is not None else ARDUPILOT_DEFAULT_GCS_SYSID
        watches_us = sysid == our_sysid
        after = f" after FS_GCS_TIMEOUT {_s(fs_gcs_timeout)} s" if fs_gcs_timeout is not None else ""
        whose = "ours" if watches_us else f"not ours ({our_sysid})"
        name = ARDUPILOT_FS_GCS_ACTIONS.get(act, "RTL")
        line += f"; GCS failsafe FS_GCS_ENABLE {act} ({name}){after} without heartbeats from sysid {sysid}, {whose}"
    return LossFailsafe(values, line, refusal, {"gcs_failsafe_watches_us": watches_us})
