"""The autopilot's parameter table and its MAVLink encoding (PARAM_VALUE / PARAM_SET).

A parameter is a named float or integer with a default; a personality declares the ones its rules
read (PX4: COM_OF_LOSS_T, COM_OBL_RC_ACT, MPC_THR_HOVER, ...; ArduPilot: GUID_OPTIONS,
GUID_TIMEOUT, ...). On the wire every value travels in PARAM_VALUE's float field. PX4 packs an
integer's bytes into that float ("bytewise", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) while
ArduPilot converts the integer to a float ("C cast", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST);
clients (MAVSDK, QGroundControl, MAVProxy) pick the decoding from the autopilot type, so the
vehicle must encode as the real one does.

A PARAM_SET is taken as the real autopilot takes it (`ParamStore.set_from_wire`); neither enforces
its documented ranges. Measured on the pinned SITLs with pymavlink (PARAM_SET, then the PARAM_VALUE
echoed and any STATUSTEXT):
- PX4 (mavlink_parameters.cpp, parameters.cpp): any value of the parameter's own type is stored and
  echoed, no STATUSTEXT: COM_OF_LOSS_T = 1e30 echoes 1.0000000150474662e+30 (float32), 100, -1,
  61 (metadata 0..60), NaN and inf echo as sent; COM_OBL_RC_ACT = 99 and -1 echo 99 and -1;
  COM_RCL_EXCEPT = 99 (metadata 0..31) echoes 99. A PARAM_SET of the other type (COM_OF_LOSS_T as
  INT32, COM_OBL_RC_ACT as REAL32) is dropped: no echo, "param types mismatch" on PX4's console
  only. A float parameter set to a value within FLT_EPSILON of the stored one, or to NaN (|old -
  NaN| > FLT_EPSILON is false), is stored without the change notification, so the modules keep
  the value they had until some other parameter changes (`get` is the value in force, `stored`
  the one reported). A non-finite value is put in force only where the rules model it
  (`ParamSpec.non_finite_in_force`: COM_OF_LOSS_T); elsewhere the last finite one stays. Not
  imitated: after NaN or inf PX4 SITL's next parameter autosave fails its verification (NaN !=
  NaN, inf - inf) and the lockstep SITL stops answering for good (seen twice, restarted each time).
- ArduPilot (GCS_Param.cpp handle_param_set, AP_Param::set_float): NaN and inf are dropped (no
  echo, no STATUSTEXT, the value unchanged); any finite value is stored as the parameter's own type
  whatever PARAM_SET's type says (GUID_TIMEOUT = 7 sent as INT32 echoes 7.0 as REAL32), and echoed:
  a float as float32 (GUID_TIMEOUT = 1e30, -1, 100 and FS_GCS_TIMEOUT = 1e30 echo as sent), an
  integer as value +- 0.01 constrained to its type's range and truncated (FS_GCS_ENABLE, an INT8,
  = 1000 echoes 127, -1000 echoes -128, 2.98 echoes 2, 2.99 echoes 3).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mav

# the integer types that fit PARAM_VALUE's float bytewise (UINT8 .. INT32)
_INT_TYPES = (
    mav.MAV_PARAM_TYPE_UINT8,
    mav.MAV_PARAM_TYPE_INT8,
    mav.MAV_PARAM_TYPE_UINT16,
    mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_UINT32,
    mav.MAV_PARAM_TYPE_INT32,
)


class IntEncoding(str, Enum):
    BYTEWISE = "bytewise"  # PX4
    C_CAST = "c_cast"  # ArduPilot


class SetRules(str, Enum):
    """How a PARAM_SET is taken (module docstring)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"


FLT_EPSILON = 1.1920929e-07
# ArduPilot's integer types and their ranges (AP_Param::set_float constrains to them)
_INT_RANGES = {
    mav.MAV_PARAM_TYPE_INT8: (-(1 << 7), (1 << 7) - 1),
    mav.MAV_PARAM_TYPE_UINT8: (0, (1 << 8) - 1),
    mav.MAV_PARAM_TYPE_INT16: (-(1 << 15), (1 << 15) - 1),
    mav.MAV_PARAM_TYPE_UINT16: (0, (1 << 16) - 1),
    mav.MAV_PARAM_TYPE_INT32: (-(1 << 31), (1 << 31) - 1),
    mav.MAV_PARAM_TYPE_UINT32: (0, (1 << 32) - 1),
}


def float32(value: float) -> float:
    """value rounded to the nearest float32 (inf beyond its range), as the autopilots store it."""
    if math.isfinite(value) and abs(value) > 3.4028235677973366e38:
        return math.copysign(math.inf, value)
    return struct.unpack("<f", struct.pack("<f", value))[0]


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """name: at most 16 characters; param_type: MAV_PARAM_TYPE; doc: meaning and unit."""

    name: str
    default: float | int
    param_type: int = mav.MAV_PARAM_TYPE_REAL32
    doc: str = ""
    # PX4 stores NaN and inf too; only the parameters whose rules model them put them in force,
    # every other keeps acting on its last finite value (the stored one is still reported)
    non_finite_in_force: bool = False

    @property
    def is_int(self) -> bool:
        return self.param_type in _INT_TYPES


def _float_bits_of_int(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def _int_of_float_bits(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


class ParamStore:
    """Ordered parameters with values; index order is declaration order (PARAM_VALUE.param_index)."""

    def __init__(self, specs: tuple[ParamSpec, ...], encoding: IntEncoding, rules: SetRules | None = None):
        """rules: how PARAM_SET is taken; None: the autopilot of the encoding (bytewise: PX4)."""
        self._specs = {s.name: s for s in specs}
        self._names = [s.name for s in specs]
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float | int] = {s.name: s.default for s in specs}  # stored, reported
        self._in_force: dict[str, float | int] = dict(self._values)  # what the rules act on
        self.encoding = encoding
        if rules is None:
            rules = SetRules.PX4 if encoding is IntEncoding.BYTEWISE else SetRules.ARDUPILOT
        self.rules = rules

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def names(self) -> list[str]:
        return list(self._names)

    def index_of(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def get(self, name: str) -> float | int:
        """The value in force: what the autopilot acts on."""
        return self._in_force[name]

    def stored(self, name: str) -> float | int:
        """The value stored: what PARAM_VALUE reports (differs from `get` after a PX4 set that
        sent no change notification)."""
        return self._values[name]

    def set(self, name: str, value: float | int) -> float | int:
        """Set a value and put it in force at once (integers are rounded); returns it. For the
        vehicle's own use and tests: a PARAM_SET goes through `set_from_wire`. Raises KeyError
        for an unknown name and ValueError for a non-finite value."""
        spec = self._specs[name]
        if not math.isfinite(float(value)):
            raise ValueError(f"{name}: non-finite value {value!r}")
        self._values[name] = self._in_force[name] = int(round(value)) if spec.is_int else float(value)
        return self._values[name]

    def set_from_wire(self, name: str, param_value: float, param_type: int) -> bool:
        """A PARAM_SET's value and type, taken as this autopilot takes it (module docstring);
        True when it answers with a PARAM_VALUE of the value now stored, False when it drops the
        message unanswered. Raises KeyError for an unknown name."""
        spec = self._specs[name]
        if self.rules is SetRules.PX4:
            return self._set_px4(spec, param_value, param_type)
        return self._set_ardupilot(spec, param_value)

    def _set_px4(self, spec: ParamSpec, param_value: float, param_type: int) -> bool:
        if param_type != (mav.MAV_PARAM_TYPE_INT32 if spec.is_int else mav.MAV_PARAM_TYPE_REAL32):
            return False  # PX4 takes INT32 for an integer, REAL32 for a float, and drops the rest
        old = self._values[spec.name]
        new: float | int
        if spec.is_int:
            new = self.decode_wire(spec.name, param_value, param_type)
            changed = new != old
        else:
            new = float32(float(param_value))
            changed = abs(float(old) - new) > FLT_EPSILON  # False for NaN: no notification
        self._values[spec.name] = new
        if changed:  # param_notify_changes: every module reads all its parameters again
            for n, v in self._values.items():
                if math.isfinite(v) or self._specs[n].non_finite_in_force:
                    self._in_force[n] = v
        return True

    def _set_ardupilot(self, spec: ParamSpec, param_value: float) -> bool:
        value = float(param_value)
        if not math.isfinite(value):
            return False
        if spec.is_int:
            lo, hi = _INT_RANGES[spec.param_type]
            v = float32(value + math.copysign(0.01, value))
            new: float | int = int(min(max(v, lo), hi))  # constrain_float, then C's truncation
        else:
            new = float32(value)
        self._values[spec.name] = self._in_force[spec.name] = new
        return True

    # -- wire encoding -------------------------------------------------------------------------
    def wire_value(self, name: str) -> float:
        """The float that goes into PARAM_VALUE.param_value for `name`."""
        spec, value = self._specs[name], self._values[name]
        if spec.is_int and self.encoding is IntEncoding.BYTEWISE:
            return _float_bits_of_int(int(value))
        return float(value)

    def decode_wire(self, name: str, param_value: float, param_type: int) -> float | int:
        """The value a PARAM_SET carries for `name`, decoded as this autopilot's clients encode it."""
        spec = self._specs[name]
        if spec.is_int:
            if self.encoding is IntEncoding.BYTEWISE and param_type in _INT_TYPES:
                return _int_of_float_bits(param_value)
            return int(round(param_value))
        return float(param_value)


def hover_thrust_norm(mass_kg: float, gravity_m_s2: float, max_thrust_n: float) -> float:
    """The normalized thrust the simulated vehicle really hovers at (thrust linear in the command,
    1.0 = max_thrust_n): its true weight over its full-scale thrust. What a tuned autopilot reports
    as its hover thrust (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER); both learn it in flight."""
    if not (mass_kg > 0 and gravity_m_s2 > 0 and max_thrust_n > 0):
        raise ValueError(
            f"hover thrust needs positive mass, gravity and max thrust, got {mass_kg}, {gravity_m_s2}, {max_thrust_n}"
        )
    return mass_kg * gravity_m_s2 / max_thrust_n
