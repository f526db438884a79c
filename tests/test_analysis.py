"""`offboard analyze` on trimmed copies of the recorded real flights (tests/data, made by
tests/data/trim_flight.py): the recordings' figures reproduced within 5 %, and bad input refused
with one line and exit 2."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from offboard.records import analysis
from offboard_cli import main

DATA = Path(__file__).parent / "data"

# the recordings' README: RMS vs estimate, vs truth, the estimate's own error (mm), over t >= 10 s
RECORDED_MM = {
    "px4-sih/runner-figure-eight": (347.0, 815.0, 533.0),
    "px4-sih/native-figure-eight": (408.0, 701.0, 335.0),
    "ardupilot-sitl/runner-figure-eight": (19.4, 37.4, 21.8),
    "ardupilot-sitl/native-figure-eight": (38.1, 47.4, 21.4),
    # the compensated controller on the real SITLs (2026-12-22; PX4 with the in-flight reset rule off)
    "px4-sih/runner-compensated-reset-rule-off": (38.6, 373.0, 369.0),
    "ardupilot-sitl/runner-compensated": (2.9, 22.4, 21.2),
}
# the README's per-axis estimate error where it gives one (mm; rounded there to the mm)
RECORDED_AXES_MM = {
    "px4-sih/runner-figure-eight": (237.0, 141.0, 456.0),
    "ardupilot-sitl/runner-figure-eight": (15.0, 15.0, 6.0),
}


@pytest.mark.parametrize("flight", sorted(RECORDED_MM))
def test_analyze_reproduces_the_recorded_figures_within_5_percent(flight):
    res = analysis.analyze_inputs(DATA / flight)
    measured = (res["rms_vs_estimate_m"], res["rms_vs_truth_m"], res["estimate_error_rms_m"])
    for got, want in zip(measured, RECORDED_MM[flight], strict=True):
        assert got * 1000 == pytest.approx(want, rel=0.05)
    assert res["truth_rows"] == res["rows"]


@pytest.mark.parametrize("flight", sorted(RECORDED_AXES_MM))
def test_analyze_reproduces_the_per_axis_estimate_error(flight):
    res = analysis.analyze_inputs(DATA / flight)
    for got, want in zip(res["estimate_error_rms_axes_m"], RECORDED_AXES_MM[flight], strict=True):
        assert got * 1000 == pytest.approx(want, rel=0.05, abs=0.6)  # the README rounds to the mm


def test_px4_sih_vehicle_clock_drifts_so_a_constant_offset_would_be_wrong():
    """PX4 SIH's boot clock runs slower than the wall clock: over the flight the offset between a
    frame's arrival and its time_boot_ms moves by far more than the link's jitter."""
    link = analysis.read_tlog(DATA / "px4-sih/runner-figure-eight/second-link.tlog")
    offset = link.lpn_arrival_s - link.lpn_time_boot_s
    assert np.ptp(analysis.running_median(offset, analysis.CLOCK_WINDOW)) > 0.3


def test_the_true_error_is_the_estimate_error_removed_from_the_tracking_error():
    res = analysis.analyze_inputs(DATA / "ardupilot-sitl/runner-figure-eight")
    # |e_true| <= |e_est| + |p_est - p_true| (triangle inequality of the RMS norms)
    assert res["rms_vs_truth_m"] <= res["rms_vs_estimate_m"] + res["estimate_error_rms_m"] + 1e-12
    assert res["rms_vs_truth_m"] > res["rms_vs_estimate_m"]  # ArduPilot's estimate lags the truth


def test_cli_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "a.json"
    assert main(["analyze", str(DATA / "px4-sih/native-figure-eight"), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "vs the ground truth" in text and "HIL_STATE_QUATERNION" in text
    figures = json.loads(out.read_text())
    assert figures["rms_vs_estimate_m"] == pytest.approx(0.408, rel=0.05)
    assert len(figures["rms_vs_truth_axes_m"]) == 3


def test_cli_takes_a_tlog_with_the_record_beside_it_and_an_explicit_second_link(capsys):
    flight = DATA / "ardupilot-sitl/runner-figure-eight"
    assert main(["analyze", str(flight / "second-link.tlog")]) == 0
    assert main(["analyze", str(flight), "--second-link", str(flight / "second-link.tlog")]) == 0
    assert capsys.readouterr().out.count("SIM_STATE in second-link.tlog") == 2


def test_a_directory_without_truth_is_analysed_against_the_estimate_only(tmp_path, capsys):
    (tmp_path / "flight.csv").write_bytes((DATA / "px4-sih/runner-figure-eight/flight.csv").read_bytes())
    assert main(["analyze", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "truth:  none recorded" in text and "vs the ground truth" not in text


def _tlog_without_truth(src: Path, dst: Path) -> None:
    """A copy of a tlog keeping everything but the truth frames."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(src))
    frames = []
    while (msg := log.recv_match()) is not None:
        if msg.get_type() not in analysis.TRUTH_TYPES:
            frames.append(struct.pack(">Q", round(msg._timestamp * 1e6)) + bytes(msg.get_msgbuf()))
    dst.write_bytes(b"".join(frames))


@pytest.mark.parametrize(
    "case, message",
    [
        ("missing", "no such file or directory"),
        ("not-a-tlog", "not a tlog"),
        ("no-truth", "no ground truth in it"),
        ("no-scenario", "no scenario rows"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(case, message, tmp_path, capsys):
    flight = DATA / "px4-sih/runner-figure-eight"
    if case == "missing":
        argv = ["analyze", str(tmp_path / "nothing-here")]
    elif case == "not-a-tlog":
        (tmp_path / "x.tlog").write_text("t,x,y,z\n0,1,2,3\n")
        argv = ["analyze", str(flight), "--second-link", str(tmp_path / "x.tlog")]
    elif case == "no-truth":
        _tlog_without_truth(flight / "second-link.tlog", tmp_path / "bare.tlog")
        argv = ["analyze", str(flight), "--second-link", str(tmp_path / "bare.tlog")]
    else:  # the cold-boot flight ended in a failsafe before its scenario began
        argv = ["analyze", str(DATA / "px4-sih/runner-at-boot")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
