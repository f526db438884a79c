"""Validation of a config's merged tables against the schema (`offboard.config.schema`).

`validate_tables`: every section and key known, every required key there, every value of its
kind (float, vec3, int, str, bool, lists of them), finite, inside its check and range; absent
optional keys take their defaults. Then the checks between keys of a table that the schema cannot
state (`check_limits_and_rates`, `check_estimate_velocity`). Every failure is a ConfigError naming
the key's dotted path; the checks of the reference against the bounds are
`offboard.config.feasibility`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from offboard.command.errors import ConfigError
from offboard.config.schema import SCHEMA, Key


def check_estimate_velocity(v: dict, where: str) -> None:
    """The coupled velocity error needs the second order's state (its derivative is defined)."""
    if v["estimate_velocity_error"] == "coupled" and v["estimate_error_filter"] != "second-order":
        raise ConfigError(
            f"{where}vehicle.estimate_velocity_error: coupled needs estimate_error_filter = second-order, "
            f"got {v['estimate_error_filter']}"
        )


def _coerce(path: str, key: Key, value: Any) -> Any:
    if key.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        v = _as_float(path, value)
        if not math.isfinite(v):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        _range(path, key, (v,))
        return v
    if key.kind == "vec3":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * 3
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in value)
        ):
            raise ConfigError(f"{path}: expected a number or a list of 3 numbers, got {value!r}")
        v3 = tuple(_as_float(path, x) for x in value)
        if not all(math.isfinite(x) for x in v3):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        _range(path, key, v3)
        return v3
    if key.kind in ("vec3_list", "float_list"):
        return _coerce_list(path, key, value)
    if key.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        _range(path, key, (value,))
        return value
    if key.kind == "str":
        if not isinstance(value, str) or (key.choices and value not in key.choices):
            raise ConfigError(f"{path}: expected one of {list(key.choices)}, got {value!r}")
        return value
    if key.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    raise AssertionError(key.kind)


MAX_LIST_ENTRIES = 64  # one entry per vehicle of a fleet


def _coerce_list(path: str, key: Key, value: Any) -> tuple:
    """A list of 3-vectors (vec3_list) or of numbers (float_list), each entry as its kind."""
    if not isinstance(value, list) or len(value) > MAX_LIST_ENTRIES:
        raise ConfigError(f"{path}: expected a list of at most {MAX_LIST_ENTRIES} entries, got {value!r:.60}")
    inner = replace(key, kind="vec3" if key.kind == "vec3_list" else "float")
    out = []
    for i, entry in enumerate(value):
        if key.kind == "vec3_list" and not isinstance(entry, list):
            raise ConfigError(f"{path}[{i}]: expected a list of 3 numbers, got {entry!r}")
        out.append(_coerce(f"{path}[{i}]", inner, entry))
    return tuple(out)


def _as_float(path: str, value: int | float) -> float:
    """float(value); an integer too large for a float (TOML allows 64-bit) is out of range."""
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(f"{path}: too large, got an integer of {len(str(abs(value)))} digits") from None


def _range(path: str, key: Key, values) -> None:
    if key.check == "positive" and not all(x > 0 for x in values):
        raise ConfigError(f"{path}: must be > 0, got {values if len(values) > 1 else values[0]}")
    if key.check == "nonnegative" and not all(x >= 0 for x in values):
        raise ConfigError(f"{path}: must be >= 0, got {values if len(values) > 1 else values[0]}")
    if key.check == "unit" and not all(0 < x < 1 for x in values):
        raise ConfigError(f"{path}: must be in (0, 1), got {values[0]}")
    if not all(x >= key.minimum for x in values):
        raise ConfigError(f"{path}: must be >= {key.minimum:g}, got {values if len(values) > 1 else values[0]}")
    if not all(x <= key.maximum for x in values):
        raise ConfigError(f"{path}: must be <= {key.maximum:g}, got {values if len(values) > 1 else values[0]}")


def validate_tables(raw: dict, where: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for section, value in raw.items():
        if section not in SCHEMA:
            raise ConfigError(f"{where}{section}: unknown section (known: {', '.join(SCHEMA)})")
        if not isinstance(value, dict):
            raise ConfigError(f"{where}{section}: expected a table")
        keys = SCHEMA[section]
        for k in value:
            if k not in keys:
                raise ConfigError(f"{where}{section}.{k}: unknown key (known: {', '.join(keys)})")
    for section, keys in SCHEMA.items():
        table = raw.get(section, {})
        parsed = {}
        for k, key in keys.items():
            path = f"{where}{section}.{k}"
            if k in table:
                parsed[k] = _coerce(path, key, table[k])
            elif key.required:
                raise ConfigError(f"{path}: missing")
            else:
                parsed[k] = key.default
        out[section] = parsed
    return out


def check_limits_and_rates(lim: dict, r: dict, where: str) -> None:
    if not lim["max_tilt_deg"] < 90.0:
        raise ConfigError(f"{where}limits.max_tilt_deg: must be below 90, got {lim['max_tilt_deg']}")
    if not lim["thrust_min_n"] < lim["thrust_max_n"]:
        raise ConfigError(f"{where}limits: thrust_min_n must be below thrust_max_n")
    ratio = r["plant_hz"] / r["inner_hz"]
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f"{where}rates.plant_hz: must be an integer multiple of inner_hz")
    if r["inner_hz"] < r["outer_hz"]:
        raise ConfigError(f"{where}rates.inner_hz: must be >= outer_hz")
