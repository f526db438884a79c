"""The autopilots' own logs as inputs (offboard/records/autopilot_log.py): the same figures from a flight's
PX4 ULog / ArduPilot DataFlash as from its tlog, and a damaged log refused in one line.

Fixtures, flown once each on the pinned SITLs (PX4 SIH instance 8, ArduCopter instance 9) and
trimmed by tests/data/trim_flight.py, trim_tlog.py and trim_autopilot_log.py:
- tests/data/px4-sih/runner-hover-ulog: `offboard fly --preset hover --duration 20`; flight.csv,
  flight.tlog (HIL_STATE_QUATERNION) and PX4's flight.ulg (vehicle_local_position_groundtruth).
- tests/data/ardupilot-sitl/runner-hover-dataflash: the same on ArduCopter; flight.tlog (SIM_STATE)
  and 00000001.BIN (SIM, XKF1, ORGN).
- tests/data/ardupilot-sitl/identify-hover-dataflash: `offboard identify --connect --preset hover`
  (the excitation flight); its flight.tlog and 00000001.BIN (GUIA, ATT, XKF1).
- tests/data/px4-sih/identify-hover-ulog: the same on PX4; its flight.tlog and flight.ulg
  (vehicle_attitude_setpoint, vehicle_attitude, vehicle_local_position, vehicle_status).
"""

from __future__ import annotations

from pathlib import Path

import pytest

import offboard_cli
from offboard.identification.series import read_autopilot_series, read_tlog
from offboard.records.analysis import analyze_inputs
from offboard_cli.identify_common import fit_series

DATA = Path(__file__).resolve().parents[1] / "data"
PX4_HOVER = DATA / "px4-sih" / "runner-hover-ulog"
AP_HOVER = DATA / "ardupilot-sitl" / "runner-hover-dataflash"
AP_IDENT = DATA / "ardupilot-sitl" / "identify-hover-dataflash"
PX4_IDENT = DATA / "px4-sih" / "identify-hover-ulog"
FIGURES = ("rms_vs_estimate_m", "rms_vs_truth_m", "estimate_error_rms_m")
AXES = ("rms_vs_truth_axes_m", "estimate_error_rms_axes_m")

pytestmark = pytest.mark.timeout(120)


def _figures(res: dict) -> list[float]:
    return [res[k] for k in FIGURES] + [v for k in AXES for v in res[k]]


# PX4: the tlog's truth (HIL_STATE_QUATERNION, 50 Hz) goes on the vehicle's clock by its arrival
# time (a running median of the link's offset: a few ms of jitter at up to ~0.5 m/s) and into the
# local frame through HOME_POSITION, whose 1e-7 deg is 11 mm of latitude; the ULog's truth is SIH's
# own 50 Hz local position on the vehicle's clock about the estimator's exact origin. Measured:
# 2.6 mm at most (an axis of a ~1 m error). ArduPilot: SIM (10 Hz) and SIM_STATE hold the same
# truth on one clock; measured 0.1 mm.
@pytest.mark.parametrize(
    ("flight", "log", "tolerance_m"),
    [(PX4_HOVER, "flight.ulg", 0.005), (AP_HOVER, "00000001.BIN", 0.001)],
    ids=["px4-ulog", "ardupilot-dataflash"],
)
def test_analyze_same_figures_from_the_autopilot_log(flight, log, tolerance_m):
    from_tlog = analyze_inputs(flight / "flight.tlog")
    from_log = analyze_inputs(flight / log)
    assert from_log["truth_source"].endswith(log) and from_tlog["truth_source"].endswith("flight.tlog")
    assert from_log["truth_rows"] == from_tlog["truth_rows"] == from_tlog["rows"]
    assert from_log["vehicle_clock_drift_s"] == 0.0  # the log's own clock: no arrival-time mapping
    for a, b in zip(_figures(from_log), _figures(from_tlog)):
        assert abs(a - b) <= tolerance_m, (_figures(from_log), _figures(from_tlog))


def _lag_s(m) -> float:
    """The lag's part of the equivalent delay (tau, or 2 zeta / wn)."""
    return m.equivalent_delay_s - m.delay_s


# The attitude lags fitted from the autopilot's logged setpoint and attitude against those from
# the tlog's SET_ATTITUDE_TARGET and attitude messages: the lag within 3 ms and the gain within
# 0.01; the delay shorter by what the tlog's arrival times add and the log's on-board times do not:
# the link, and the attitude telemetry's own queueing (measured: ArduPilot 4-5 ms; PX4 22-40 ms,
# whose setpoint is logged at 20 Hz only, a 50 ms step). Bound: 0 < tlog - log <= `link_s`.
@pytest.mark.parametrize(
    ("flight", "log", "link_s"),
    [
        (AP_IDENT, "00000001.BIN", 0.010),
        # 36 s of fits on 2 cores: in the slow tier (pytest -m slow); the default run fits the
        # DataFlash pair and reads the ULog through analyze and the damaged-log cases
        pytest.param(PX4_IDENT, "flight.ulg", 0.050, marks=pytest.mark.slow),
    ],
    ids=["ardupilot-dataflash", "px4-ulog"],
)
def test_identify_same_lags_from_the_autopilot_log(flight, log, link_s):
    log_fit = fit_series(read_autopilot_series(flight / log))
    tlog_fit = fit_series(read_tlog(flight / "flight.tlog"))
    for axis in ("roll", "pitch", "yaw"):
        a, b = log_fit.axes[axis].model, tlog_fit.axes[axis].model
        assert a.order is b.order, axis
        assert abs(_lag_s(a) - _lag_s(b)) <= 0.003, (axis, a, b)
        assert abs(a.gain - b.gain) <= 0.01, (axis, a, b)
        assert 0.0 < b.delay_s - a.delay_s <= link_s, (axis, a.delay_s, b.delay_s)
        assert log_fit.axes[axis].vaf > 0.99


def test_identify_cli_reads_the_log(capsys):
    assert offboard_cli.main(["identify", "--from-log", str(AP_IDENT / "00000001.BIN")]) == 0
    out = capsys.readouterr().out
    assert "GUIA" in out and "ATT" in out and "XKF1" in out


def _damaged(tmp_path: Path, src: Path, name: str, keep_bytes: int | None) -> Path:
    out = tmp_path / name
    out.write_bytes(src.read_bytes()[:keep_bytes] if keep_bytes is not None else b"\x00garbage\xff" * 400)
    return out


@pytest.mark.parametrize(
    ("src", "name", "keep"),
    [
        (PX4_HOVER / "flight.ulg", "cut.ulg", 600),  # inside the header's definitions
        (PX4_HOVER / "flight.ulg", "garbage.ulg", None),
        (AP_HOVER / "00000001.BIN", "cut.BIN", 700),  # only FMT messages left
        (AP_HOVER / "00000001.BIN", "garbage.bin", None),
    ],
    ids=["ulog-cut", "ulog-garbage", "dataflash-cut", "dataflash-garbage"],
)
@pytest.mark.parametrize("command", ["analyze", "identify"])
def test_damaged_log_is_one_line_exit_2(tmp_path, capsys, src, name, keep, command):
    bad = _damaged(tmp_path, src, name, keep)
    (tmp_path / "flight.csv").write_bytes((src.parent / "flight.csv").read_bytes())
    args = [command, str(bad)] if command == "analyze" else [command, "--from-log", str(bad)]
    try:
        code = offboard_cli.main(args)
    except SystemExit as exc:
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0], err
