"""pymavlink, imported for MAVLink 2 with the ArduPilot dialect (a superset of common.xml).

pymavlink picks the wire version from the MAVLINK20 environment variable when a dialect is loaded,
so it is set here before the import; `mavutil()` returns the module with MAVLink 2 in force.
"""

from __future__ import annotations

import os

DIALECT = "ardupilotmega"

_mavutil = None


def mavutil():
    global _mavutil
    if _mavutil is None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil as mu

        if mu.mavlink.WIRE_PROTOCOL_VERSION != "2.0" or mu.current_dialect != DIALECT:
            mu.set_dialect(DIALECT)
        _mavutil = mu
    return _mavutil


def mavlink():
    """The dialect module (message classes, enums)."""
    return mavutil().mavlink


def parse_signing_key(text: str) -> bytes:
    """A 32-byte MAVLink 2 signing key from 64 hex digits (ValueError otherwise)."""
    s = text.strip().lower()
    if s.startswith("0x"):
        s = s[2:]
    try:
        key = bytes.fromhex(s)
    except ValueError:
        raise ValueError("signing key must be 64 hexadecimal digits (32 bytes)") from None
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes (64 hex digits), got {len(key)} bytes")
    return key
