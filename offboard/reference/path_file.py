"""Path files: waypoints from CSV or TOML, into `offboard.reference.path.Waypoints` (the smoothing is there).

CSV: a header naming the columns, in any order: `t,x,y,z,yaw` (timed: s, ENU m, deg) or
`x,y,z,yaw` (untimed: timed by the [path] limits); `yaw` may be left out (0 deg, east). Lines
starting with `#` and blank lines are skipped; a waypoint's label is its line number ("row 7").

TOML: `columns = ["t", "x", "y", "z", "yaw"]` (the same names) and `waypoints = [[0.0, 0.0, 0.0,
0.0, 0.0], ...]`, one array per waypoint ("waypoints[3]", counted from 1 like rows).

Every failure is a named `offboard.reference.path.PathError` naming the file and the row.
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from pathlib import Path

import numpy as np

from offboard.reference.path import MAX_WAYPOINTS, NonFiniteValue, PathFileError, TooFewWaypoints, Waypoints

MAX_PATH_FILE_BYTES = 4 << 20  # ~60 bytes a waypoint: far more than MAX_WAYPOINTS
REQUIRED = ("x", "y", "z")
OPTIONAL = ("t", "yaw")


def read_waypoints(path: str | Path) -> Waypoints:
    """The waypoints of a .csv or .toml path file."""
    path = Path(path)
    text = _read_text(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        header, rows = _csv_rows(path, text)
    elif suffix == ".toml":
        header, rows = _toml_rows(path, text)
    else:
        raise PathFileError(str(path), "", f"expected a .csv or .toml file, got {suffix or 'no extension'!r}")
    return _waypoints(path, header, rows)


def _read_text(path: Path) -> str:
    try:
        if not path.exists():
            raise PathFileError(str(path), "", "no such file")
        if not path.is_file():
            raise PathFileError(str(path), "", "not a regular file")
        if path.stat().st_size > MAX_PATH_FILE_BYTES:
            raise PathFileError(str(path), "", f"larger than {MAX_PATH_FILE_BYTES} bytes: not a path file")
        with open(path, "rb") as fh:
            return fh.read(MAX_PATH_FILE_BYTES + 1).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise PathFileError(str(path), "", f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise PathFileError(str(path), "", f"cannot read: {exc.strerror or exc}") from None


def _columns(path: Path, where: str, names: list[str]) -> list[str]:
    """The header's column names, checked: x, y, z required, t and yaw optional, no others."""
    cols = [str(n).strip().lower() for n in names]
    for c in cols:
        if c not in REQUIRED + OPTIONAL:
            raise PathFileError(
                str(path), where, f"unknown column {c!r} (columns: t, x, y, z, yaw; t and yaw optional)"
            )
    for c in set(cols):
        if cols.count(c) > 1:
            raise PathFileError(str(path), where, f"column {c!r} given twice")
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise PathFileError(str(path), where, f"no column {', '.join(missing)} (a header such as t,x,y,z,yaw first)")
    return cols


def _csv_rows(path: Path, text: str) -> tuple[list[str], list[tuple[str, list[str]]]]:
    try:
        return _csv_table(path, text)
    except csv.Error as exc:  # a field beyond csv's size limit, a stray quote in strict mode
        raise PathFileError(str(path), "", f"not a CSV table: {exc}") from None


def _csv_table(path: Path, text: str) -> tuple[list[str], list[tuple[str, list[str]]]]:
    header: list[str] | None = None
    rows: list[tuple[str, list[str]]] = []
    for lineno, fields in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not fields or all(not f.strip() for f in fields) or fields[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = _columns(path, f"row {lineno}", fields)
            continue
        if len(fields) != len(header):
            raise PathFileError(str(path), f"row {lineno}", f"{len(fields)} values for {len(header)} columns")
        rows.append((f"row {lineno}", fields))
        if len(rows) > MAX_WAYPOINTS:
            raise PathFileError(str(path), f"row {lineno}", f"more than {MAX_WAYPOINTS} waypoints")
    if header is None:
        raise TooFewWaypoints(str(path), "", "the file is empty (no header, no waypoints)")
    return header, rows


def _toml_rows(path: Path, text: str) -> tuple[list[str], list[tuple[str, list]]]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PathFileError(str(path), "", f"not valid TOML: {exc}") from None
    except RecursionError:
        raise PathFileError(str(path), "", "not valid TOML: nested too deeply") from None
    unknown = sorted(set(doc) - {"columns", "waypoints"})
    if unknown:
        raise PathFileError(str(path), "", f"unknown key {unknown[0]!r} (a path file has columns and waypoints)")
    names, table = doc.get("columns"), doc.get("waypoints")
    if not isinstance(names, list):
        raise PathFileError(str(path), "columns", 'expected a list of column names, e.g. ["t", "x", "y", "z", "yaw"]')
    header = _columns(path, "columns", names)
    if not isinstance(table, list):
        raise PathFileError(str(path), "waypoints", "expected an array of arrays, one per waypoint")
    if len(table) > MAX_WAYPOINTS:
        raise PathFileError(str(path), "waypoints", f"more than {MAX_WAYPOINTS} waypoints")
    rows = []
    for i, row in enumerate(table, start=1):
        where = f"waypoints[{i}]"
        if not isinstance(row, list) or len(row) != len(header):
            raise PathFileError(str(path), where, f"expected an array of {len(header)} numbers ({', '.join(header)})")
        rows.append((where, row))
    return header, rows


def _number(path: Path, where: str, column: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise PathFileError(str(path), where, f"{column}: expected a number, got {value!r:.40}")
    try:
        x = float(value)
    except (ValueError, OverflowError):
        raise PathFileError(str(path), where, f"{column}: expected a number, got {value!r:.40}") from None
    if not math.isfinite(x):
        raise NonFiniteValue(str(path), where, f"{column} = {value!r:.40}")
    return x


def _waypoints(path: Path, header: list[str], rows: list[tuple[str, list]]) -> Waypoints:
    values = np.zeros((len(rows), len(header)))
    for i, (where, row) in enumerate(rows):
        for j, (column, value) in enumerate(zip(header, row)):
            values[i, j] = _number(path, where, column, value)
    col = {name: values[:, j] for j, name in enumerate(header)}
    return Waypoints(
        str(path),
        tuple(where for where, _ in rows),
        np.column_stack([col["x"], col["y"], col["z"]]) if rows else np.zeros((0, 3)),
        col.get("yaw", np.zeros(len(rows))),
        col.get("t"),
    )
