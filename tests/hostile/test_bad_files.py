"""Issue 17: files we read that a crash, a full disk or a hostile hand left behind. A flight.csv cut
mid-line (what SIGKILL or ENOSPC leaves) is analysed up to its last complete row, with a warning
saying where it was cut; random bytes or a garbled row are one line and exit 2. A path file whose
waypoints are 1e-300 m apart (or any spacing down to the smallest float) is a named PathError,
never a ZeroDivisionError, an overflow or a LinAlgError."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from runner_support import ROOT

import offboard_cli
from offboard.records.analysis import analyze_inputs
from offboard.reference import path as path_mod
from offboard.reference.path import PathError, PathLimits, Waypoints

pytestmark = pytest.mark.timeout(120)

FIXTURE_CSV = ROOT / "tests" / "data" / "px4-sih" / "runner-figure-eight" / "flight.csv"
WHOLE = FIXTURE_CSV.read_bytes()
HEADER_END = WHOLE.index(b"\n") + 1


def run_cli(capsys, *argv) -> tuple[int, str, list[str]]:
    code = offboard_cli.main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in err, err
    return code, out, err.strip().splitlines()


def _run_dir(root: Path, data: bytes) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "flight.csv").write_bytes(data)
    return root


# ---- flight.csv cut mid-line -------------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(min_value=HEADER_END + 1, max_value=len(WHOLE) - 1))
def test_a_cut_flight_csv_is_read_to_its_last_complete_row(tmp_path_factory, at):
    """Cut anywhere: the figures are those of the complete lines before the cut (the same file
    truncated there by hand), and the cut is reported with the rows read and the byte."""
    root = tmp_path_factory.mktemp("cut")
    cut = _run_dir(root / "cut", WHOLE[:at])
    last_newline = WHOLE.rindex(b"\n", 0, at) + 1
    whole_lines = _run_dir(root / "lines", WHOLE[:last_newline])
    try:
        expected = analyze_inputs(whole_lines)
    except ValueError as exc:  # too short to have rows at t >= 10 s: the cut file says the same
        with pytest.raises(ValueError, match="no scenario rows|no rows at t >= 10 s") as got:
            analyze_inputs(cut)
        assert str(got.value).replace("/cut/", "/lines/").split(" (")[0] == str(exc)
        return
    got = analyze_inputs(cut)
    mid_line = at != last_newline
    if mid_line:
        assert got.pop("record_cut") == {
            "at_byte": last_newline,
            "rows_read": WHOLE[HEADER_END:last_newline].count(b"\n"),
            "why": "cut mid-line",
        }
    assert "record_cut" not in got
    got["record"] = expected["record"]
    assert got == expected


def test_analyze_says_where_the_record_was_cut(capsys, tmp_path):
    at = len(WHOLE) * 2 // 3 + 7  # inside a line
    run = _run_dir(tmp_path / "run", WHOLE[:at])
    code, out, lines = run_cli(capsys, "analyze", str(run))
    assert code == 0
    at_byte = WHOLE.rindex(b"\n", 0, at) + 1
    rows = WHOLE[HEADER_END:at_byte].count(b"\n")
    assert lines == [
        f"offboard analyze: warning: {run / 'flight.csv'}: cut mid-line at byte {at_byte}: "
        f"read the {rows} complete rows before it"
    ]
    assert "vs the estimate" in out


def test_the_zeros_a_crash_leaves_are_a_cut(capsys, tmp_path):
    """A file system can leave a crashed writer's last blocks as NUL bytes past the data."""
    at = WHOLE.rindex(b"\n", 0, len(WHOLE) // 2) + 1
    run = _run_dir(tmp_path / "run", WHOLE[:at] + b"1.2,3" + b"\0" * 4096)
    code, _out, lines = run_cli(capsys, "analyze", str(run))
    assert code == 0 and len(lines) == 1
    assert f"NUL bytes (not text) at byte {at}: read the" in lines[0], lines


@pytest.mark.parametrize(
    "data, words",
    [
        (bytes(range(1, 256)) * 20, "not a flight record (not UTF-8 text at byte 127)"),
        (bytes(range(256)) * 20, "not a flight record (NUL bytes (not text) at byte 0, before the end of its header)"),
        (b"\xff\xfe\x00garbage", "not a flight record (NUL bytes (not text) at byte 0, before the end"),
        (WHOLE[:HEADER_END] + b"1,2,3\r\n", "line 2: 3 fields for 9 columns"),
        (WHOLE[:HEADER_END] + WHOLE[HEADER_END:].replace(b"\r\n", b",x\r\n", 1), "line 2: 10 fields for 9"),
        (b"", "not a flight record (no column"),
        (WHOLE[:20], "not a flight record (cut mid-line at byte 0, before the end of its header)"),
    ],
    ids=["random bytes", "random bytes with NUL", "NUL early", "a short row", "a long row", "empty", "cut header"],
)
def test_a_file_that_is_no_flight_record(capsys, tmp_path, data, words):
    run = _run_dir(tmp_path / "run", data)
    code, _out, lines = run_cli(capsys, "analyze", str(run))
    assert code == 2 and len(lines) == 1 and words in lines[0], lines


def test_a_value_that_is_no_number_names_its_line(capsys, tmp_path):
    rows = WHOLE.split(b"\n")
    header = rows[0].decode().split(",")
    fields = rows[5].decode().split(",")
    fields[header.index("x")] = "1.2.3"
    data = b"\n".join([*rows[:5], ",".join(fields).encode(), *rows[6:]])
    code, _out, lines = run_cli(capsys, "analyze", str(_run_dir(tmp_path / "run", data)))
    assert code == 2 and lines[-1].endswith("flight.csv: line 6: x = '1.2.3' is not a number"), lines


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(min_size=0, max_size=400))
def test_random_bytes_as_the_tlog(capsys, tmp_path_factory, junk):
    root = tmp_path_factory.mktemp("t")
    (root / "flight.csv").write_bytes(WHOLE)
    (root / "x.tlog").write_bytes(junk)
    code, _out, lines = run_cli(capsys, "analyze", str(root / "x.tlog"))
    assert code == 2 and len(lines) == 1 and lines[0].startswith("offboard analyze: "), lines


# ---- degenerate path geometry -----------------------------------------------------------------------

LIMITS = PathLimits()


def _waypoints(positions: np.ndarray, yaw_deg: np.ndarray) -> Waypoints:
    labels = tuple(f"row {i + 2}" for i in range(len(positions)))
    return Waypoints("p.csv", labels, positions, yaw_deg)


spacings = st.floats(min_value=-324.0, max_value=1.0).map(lambda e: 10.0**e)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(spacings, st.sampled_from([0, 1, 2]), st.sampled_from([0.0, 1e-300, 1e-7, 5.0])), min_size=1,
             max_size=6),
    st.booleans(),
)  # fmt: skip
def test_any_spacing_builds_or_is_a_path_error(steps, stop):
    """Untimed waypoints each a step (10^-324 .. 10 m, on one axis, with a yaw step) from the last:
    a smooth finite reference, or a PathError; never another exception, and quickly."""
    pos = [np.array([0.0, 0.0, 1.0])]
    yaw = [0.0]
    for step, axis, turn in steps:
        nxt = pos[-1].copy()
        nxt[axis] += step
        pos.append(nxt)
        yaw.append(yaw[-1] + turn)
    w = _waypoints(np.array(pos), np.array(yaw))
    t0 = time.perf_counter()
    try:
        ref = path_mod.build(w, LIMITS, stop=stop)
    except PathError as exc:
        assert str(exc).startswith("p.csv") and "\n" not in str(exc)
    else:
        assert np.all(np.isfinite(ref.coeffs))
        assert all(math.isfinite(v) for v in ref.sample(0.5 * ref.end_s).pos_enu_m)
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize("stop", [False, True])
@pytest.mark.parametrize(
    "rows",
    [
        ["0,0,1", "1e-300,0,1"],
        ["0,0,1", "1e-300,0,1", "2e-300,0,1"],
        ["0,0,1", "5e-324,0,1", "1,0,1"],
        ["0,0,1,0", "0,0,1,1e-300"],
    ],
    ids=["two", "three", "denormal then a metre", "yaw only"],
)
def test_waypoints_1e_300_apart_are_a_repeated_waypoint(capsys, tmp_path, rows, stop):
    header = "x,y,z,yaw" if rows[0].count(",") == 3 else "x,y,z"
    path = tmp_path / "p.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    argv = ["compare", "--methods", "pd", "--path", str(path)]
    argv += ["--set", 'path.at_waypoints="stop"'] if stop else []
    code, _out, lines = run_cli(capsys, *argv)
    assert code == 2 and len(lines) == 1, lines
    assert f"{path} row 3: repeated waypoint: " in lines[0] and "the same point to an untimed path" in lines[0]


def test_waypoints_a_few_micrometres_apart_still_fly(capsys, tmp_path):
    """Above the spacing that is one point (1 um), a tiny segment is timed (at least 1 ms) and flown."""
    path = tmp_path / "p.csv"
    path.write_text("x,y,z\n0,0,1\n2e-6,0,1\n4e-6,0,1\n")
    for extra in ([], ["--set", 'path.at_waypoints="stop"']):
        ref = path_mod.build(
            _waypoints(np.array([[0, 0, 1], [2e-6, 0, 1], [4e-6, 0, 1]], dtype=float), np.zeros(3)),
            LIMITS,
            stop=bool(extra),
        )
        assert min(np.diff(ref.knots_s)) >= path_mod.MIN_TIMED_SEGMENT_S
        code, out, _lines = run_cli(
            capsys, "compare", "--methods", "pd", "--engine", "reference", "--path", str(path),
            "--set", "scenario.duration_s=1.0", *extra,
        )  # fmt: skip
        assert code == 0 and "PD control (Method 3)" in out
