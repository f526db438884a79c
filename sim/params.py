"""The autopilot's parameter table and its MAVLink encoding (PARAM_VALUE / PARAM_SET).

A parameter is a named float or integer with a default; a personality declares the ones its rules
read (PX4: COM_OF_LOSS_T, COM_OBL_RC_ACT, MPC_THR_HOVER, ...; ArduPilot: GUID_OPTIONS,
GUID_TIMEOUT, ...). On the wire every value travels in PARAM_VALUE's float field. PX4 packs an
integer's bytes into that float ("bytewise", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) while
ArduPilot converts the integer to a float ("C cast", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST);
clients (MAVSDK, QGroundControl, MAVProxy) pick the decoding from the autopilot type, so the
vehicle must encode as the real one does.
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


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """name: at most 16 characters; param_type: MAV_PARAM_TYPE; doc: meaning and unit."""

    name: str
    default: float | int
    param_type: int = mav.MAV_PARAM_TYPE_REAL32
    doc: str = ""

    @property
    def is_int(self) -> bool:
        return self.param_type in _INT_TYPES


def _float_bits_of_int(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def _int_of_float_bits(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


class ParamStore:
    """Ordered parameters with values; index order is declaration order (PARAM_VALUE.param_index)."""

    def __init__(self, specs: tuple[ParamSpec, ...], encoding: IntEncoding):
        self._specs = {s.name: s for s in specs}
        self._names = [s.name for s in specs]
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float | int] = {s.name: s.default for s in specs}
        self.encoding = encoding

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
        return self._values[name]

    def set(self, name: str, value: float | int) -> float | int:
        """Set a value (integers are rounded); returns the stored value. Raises KeyError for an
        unknown name and ValueError for a non-finite value."""
        spec = self._specs[name]
        if not math.isfinite(float(value)):
            raise ValueError(f"{name}: non-finite value {value!r}")
        self._values[name] = int(round(value)) if spec.is_int else float(value)
        return self._values[name]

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
