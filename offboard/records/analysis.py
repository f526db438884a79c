"""Every tracking metric of a flight recomputed from its recorded files alone (`offboard analyze`).

The inputs are what a flight leaves behind: `flight.csv` (the estimate the controller saw and the
reference, in the scenario's ENU frame relative to the take-off point, with the vehicle's clock
`t_vehicle`) and a tlog carrying the simulator's ground truth (PX4 SITL: HIL_STATE_QUATERNION;
ArduPilot SITL: SIM_STATE), HOME_POSITION and LOCAL_POSITION_NED: the runner's `flight.tlog` when it
requested the truth itself, or a second link recorded beside the flight.

The method (that of the recorded flights' README):

- p_true: the truth's lat / lon / alt put into the local NED frame through HOME_POSITION's pair of
  global and local coordinates (`frames.ned_from_geodetic` about home, plus home's local x, y, z);
- the truth carries no usable timestamp (PX4's HIL_STATE_QUATERNION.time_usec is 0, SIM_STATE has
  none), so it is put on the vehicle's clock by its arrival time: the link's LOCAL_POSITION_NED
  frames give the offset between arrival time and time_boot_ms (a running median: the offset
  drifts, PX4 SIH's clock runs ~1.5 % slow);
- the record's positions are relative to the take-off point; the offset between them and the local
  frame is measured, not assumed: the median of LOCAL_POSITION_NED (interpolated at each row's
  t_vehicle) minus the row's estimate, which also serves the native flights that have no summary;
- over the rows with t >= 10 s: e_est = p_est - p_ref, the estimate's own error p_est - p_true, and
  the true tracking error (p_est - p_ref) - (p_est - p_true) = p_true - p_ref; each reported as the
  RMS of its norm, the last two also per axis.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from offboard.conversions import frames
from offboard.link.truth import TRUTH_TYPES, HomePair, home_pair, local_ned_of, truth_geodetic
from offboard.records.autopilot_log import AutopilotLog, AutopilotLogError, is_autopilot_log, read_autopilot_log
from offboard.records.metrics import RMS_FROM_S

SCENARIO_PHASE = 2  # flight.csv's `phase` code of the scenario (offboard.runner.phases)
CLOCK_WINDOW = 101  # LOCAL_POSITION_NED frames in the clock offset's running median (~2 s at 50 Hz)


class AnalysisError(ValueError):
    """Input that cannot be analysed (missing, not a tlog, no truth): one line for the user."""


@dataclass
class LinkRecording:
    """What one tlog holds for the analysis, as arrays (time in s, positions local NED m)."""

    path: Path
    truth_type: str | None = None
    truth_arrival_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    truth_geodetic: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # deg, deg, m AMSL
    lpn_time_boot_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lpn_arrival_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lpn_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # HOME_POSITION as (arrival s, (lat deg, lon deg, alt m, x, y, z m NED)), in the order received
    homes: list[tuple[float, HomePair]] = field(default_factory=list)
    messages: int = 0

    def home_at(self, arrival_s: float) -> HomePair:
        """The HOME_POSITION in effect at an arrival time: the last received before it (else the
        first). Its pair is quantized (1e-7 deg is 11 mm of latitude), so which one is used moves a
        figure by a few mm: this choice makes a trimmed copy of a tlog give the full file's figures."""
        if not self.homes:
            raise AnalysisError(f"{self.path}: no HOME_POSITION, cannot put the truth into the local frame")
        before = [home for t, home in self.homes if t <= arrival_s]
        return before[-1] if before else self.homes[0][1]

    def truth_ned_m(self, home: HomePair) -> np.ndarray:
        """The truth in the local NED frame through a HOME_POSITION's global / local pair."""
        return np.array([local_ned_of(tuple(g), home) for g in self.truth_geodetic], dtype=float).reshape(-1, 3)

    def vehicle_time_of(self, arrival_s: np.ndarray) -> np.ndarray:
        """The vehicle's clock (s) at the given arrival times, from LOCAL_POSITION_NED's pairs of
        arrival time and time_boot_ms: the offset between the two, smoothed by a running median
        over CLOCK_WINDOW frames (arrival jitter), interpolated. Not one constant: PX4 SIH's clock
        runs about 1.5 % slower than the wall clock (an offset drifting by 1 s over a 70 s flight)."""
        if self.lpn_arrival_s.size == 0:
            raise AnalysisError(f"{self.path}: no LOCAL_POSITION_NED, cannot put the truth on the vehicle's clock")
        order = np.argsort(self.lpn_arrival_s, kind="stable")
        arrival = self.lpn_arrival_s[order]
        offset = running_median(arrival - self.lpn_time_boot_s[order], CLOCK_WINDOW)
        return arrival_s - np.interp(arrival_s, arrival, offset)


def running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Centred running median over `window` samples (made odd; the ends padded with the edge values)."""
    half = max(0, min(window, x.size) // 2)
    if half == 0:
        return x.copy()
    padded = np.concatenate([np.full(half, x[0]), x, np.full(half, x[-1])])
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1), axis=1)


def read_link(path: str | Path) -> LinkRecording:
    """The truth and the estimator's local position of a tlog, or of the autopilot's own log (a
    PX4 ULog, an ArduPilot DataFlash .bin: `link_of_autopilot_log`), by the file's suffix."""
    if is_autopilot_log(path):
        try:
            return link_of_autopilot_log(read_autopilot_log(path))
        except AutopilotLogError as exc:
            raise AnalysisError(str(exc)) from None
    return read_tlog(path)


def link_of_autopilot_log(log: AutopilotLog) -> LinkRecording:
    """An autopilot log as the analysis reads a tlog. Its times are the vehicle's own clock, so the
    'arrival' times are the vehicle times (the clock offset is 0: no running median is needed);
    the estimator's local position (vehicle_local_position / XKF1) stands for LOCAL_POSITION_NED,
    its origin (ref_lat/lon/alt / ORGN) for HOME_POSITION's global / local pair (the origin is at
    local (0, 0, 0)), and the simulator's truth (vehicle_local_position_groundtruth / SIM) for
    HIL_STATE_QUATERNION / SIM_STATE."""
    rec = LinkRecording(log.path, messages=int(log.t_pos_s.size + log.t_truth_s.size))
    if log.truth_source is not None and log.truth_geodetic.size:
        rec.truth_type = f"{log.truth_source} ({log.format})"
        rec.truth_arrival_s = log.t_truth_s
        rec.truth_geodetic = log.truth_geodetic
    if log.t_pos_s.size:
        order = np.argsort(log.t_pos_s, kind="stable")
        rec.lpn_time_boot_s = log.t_pos_s[order]
        rec.lpn_arrival_s = log.t_pos_s[order]
        rec.lpn_ned_m = log.pos_ned_m[order]
    if log.origin_geodetic is not None:
        first = float(log.t_pos_s[0]) if log.t_pos_s.size else 0.0
        rec.homes.append((first, (*log.origin_geodetic, 0.0, 0.0, 0.0)))
    elif rec.truth_type is not None:
        raise AnalysisError(f"{log.path}: no origin of the estimator's local frame in it, cannot place the truth")
    return rec


def read_tlog(path: str | Path) -> LinkRecording:
    """The truth, every HOME_POSITION and LOCAL_POSITION_NED of one tlog, with arrival times."""
    path = Path(path)
    if not path.is_file():
        raise AnalysisError(f"{path}: no such file")
    rec = LinkRecording(path)
    truth_t, truth_g, lpn = [], [], []
    try:
        log = mavutil.mavlink_connection(str(path), robust_parsing=True)
        while (msg := log.recv_match()) is not None:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            rec.messages += 1
            if kind in TRUTH_TYPES and (rec.truth_type in (None, kind)):
                rec.truth_type = kind
                truth_t.append(msg._timestamp)
                truth_g.append(truth_geodetic(msg))
            elif kind == "LOCAL_POSITION_NED":
                lpn.append((msg.time_boot_ms * 1e-3, msg._timestamp, msg.x, msg.y, msg.z))
            elif kind == "HOME_POSITION":
                rec.homes.append((msg._timestamp, home_pair(msg)))
    except Exception as exc:  # pymavlink raises many kinds on a file that is not a tlog
        raise AnalysisError(f"{path}: not a readable tlog ({type(exc).__name__}: {exc})") from None
    if rec.messages == 0:
        raise AnalysisError(f"{path}: not a tlog (no MAVLink message in it)")
    rec.truth_arrival_s = np.array(truth_t, dtype=float)
    rec.truth_geodetic = np.array(truth_g, dtype=float).reshape(-1, 3)
    if lpn:
        arr = np.array(lpn, dtype=float)
        order = np.argsort(arr[:, 0], kind="stable")
        arr = arr[order]
        rec.lpn_time_boot_s, rec.lpn_arrival_s, rec.lpn_ned_m = arr[:, 0], arr[:, 1], arr[:, 2:5]
    return rec


@dataclass
class FlightTable:
    """The columns of flight.csv the analysis needs (scenario ENU m, s)."""

    path: Path
    t_s: np.ndarray
    t_vehicle_s: np.ndarray
    pos_enu_m: np.ndarray
    ref_enu_m: np.ndarray
    truth_enu_m: np.ndarray | None = None  # the runner's own truth columns, when it recorded them
    cut: RecordCut | None = None  # the file ended mid-line (a killed process, a full disk)


@dataclass(frozen=True)
class RecordCut:
    """Where a flight.csv was cut: what a SIGKILL or a full disk leaves (a last line without its
    end, or the zeros a crash leaves past the data). Only the complete rows before it are read."""

    at_byte: int  # the offset of the first byte not read
    rows_read: int  # the complete data rows before it (every phase)
    why: str

    def text(self) -> str:
        return f"{self.why} at byte {self.at_byte}: read the {self.rows_read} complete rows before it"


NEEDED = ("t", "t_vehicle", "x", "y", "z", "x_d", "y_d", "z_d")
TRUTH_COLUMNS = ("x_true", "y_true", "z_true")


def _complete_part(raw: bytes) -> tuple[bytes, str]:
    """(the bytes up to the end of the last complete line, why the rest was not read or "")."""
    why = ""
    nul = raw.find(b"\0")
    if nul >= 0:  # a crash can leave the file's last blocks as zeros
        raw, why = raw[:nul], "NUL bytes (not text)"
    if raw and not raw.endswith(b"\n"):
        raw, why = raw[: raw.rfind(b"\n") + 1], why or "cut mid-line"
    return raw, why


def read_flight_csv(path: str | Path) -> FlightTable:
    """The scenario rows of a flight.csv (the runner's, or a native flight's shorter one). A file
    cut mid-line is read up to its last complete line (`FlightTable.cut` says where); anything
    else that is not a flight record is an AnalysisError naming the row."""
    path = Path(path)
    if not path.is_file():
        raise AnalysisError(f"{path}: no such file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise AnalysisError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    part, why = _complete_part(raw)
    if why and b"\n" not in part:
        raise AnalysisError(f"{path}: not a flight record ({why} at byte {len(part)}, before the end of its header)")
    try:
        text = part.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise AnalysisError(f"{path}: not a flight record (not UTF-8 text at byte {exc.start})") from None
    try:
        header, rows, read = _scenario_rows(path, text)
    except csv.Error as exc:
        raise AnalysisError(f"{path}: not a flight record (not a CSV table: {exc})") from None
    if not rows:
        raise AnalysisError(f"{path}: no scenario rows" + (f" ({why} at byte {len(part)})" if why else ""))
    col = {name: i for i, name in enumerate(header)}

    def cols(names) -> np.ndarray:
        return np.array([[values[col[c]] for c in names] for values in rows], dtype=float).reshape(-1, len(names))

    return FlightTable(
        path,
        t_s=cols(("t",))[:, 0],
        t_vehicle_s=cols(("t_vehicle",))[:, 0],
        pos_enu_m=cols(("x", "y", "z")),
        ref_enu_m=cols(("x_d", "y_d", "z_d")),
        truth_enu_m=cols(TRUTH_COLUMNS) if all(c in col for c in TRUTH_COLUMNS) else None,
        cut=RecordCut(len(part), read, why) if why else None,
    )


def _scenario_rows(path: Path, text: str) -> tuple[list[str], list[list[float]], int]:
    """(header, the scenario rows' values as floats (the needed columns; others NaN), data rows read)."""
    reader = csv.reader(io.StringIO(text))
    header = next(reader, [])
    missing = [c for c in NEEDED if c not in header]
    if missing:
        raise AnalysisError(f"{path}: not a flight record (no column {', '.join(missing)})")
    wanted = [header.index(c) for c in (*NEEDED, *TRUTH_COLUMNS) if c in header]
    phase = header.index("phase") if "phase" in header else None
    rows, read = [], 0
    for line, fields in enumerate(reader, start=2):
        if not fields:  # a blank line
            continue
        if len(fields) != len(header):
            raise AnalysisError(f"{path}: line {line}: {len(fields)} fields for {len(header)} columns")
        read += 1
        values = [math.nan] * len(header)
        for i in wanted if phase is None else [phase, *wanted]:
            try:
                values[i] = float(fields[i])
            except ValueError:
                raise AnalysisError(f"{path}: line {line}: {header[i]} = {fields[i]!r:.30} is not a number") from None
        if phase is None or values[phase] == SCENARIO_PHASE:
            rows.append(values)
    return header, rows, read


def _interp3(t_query: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_query, t, v[:, i], left=np.nan, right=np.nan) for i in range(3)], axis=1)


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def _rms_axes(e: np.ndarray) -> list[float]:
    return [float(np.sqrt(np.mean(e[:, i] ** 2))) for i in range(3)]


@dataclass
class TruthAlignment:
    """The truth on the record's rows (scenario ENU m) and how it was put there."""

    truth_enu_m: np.ndarray
    truth_type: str
    clock_drift_s: float
    frame_offset_enu_m: list[float]
    truth_samples: int


def align_truth(table: FlightTable, link: LinkRecording, t_from_s: float) -> TruthAlignment:
    """The link's truth at each row's t_vehicle, in the record's frame (see the module's docstring);
    HOME_POSITION is the one in effect at the first row at t >= t_from_s."""
    if link.truth_type is None:
        raise AnalysisError(f"{link.path}: no ground truth in it (no {' or '.join(TRUTH_TYPES)})")
    t_truth = link.vehicle_time_of(link.truth_arrival_s)
    order = np.argsort(t_truth, kind="stable")
    first = table.t_vehicle_s[np.argmax(table.t_s >= t_from_s)]
    first_arrival = float(np.interp(first, t_truth[order], link.truth_arrival_s[order]))
    truth_ned = link.truth_ned_m(link.home_at(first_arrival))[order]
    truth_enu_local = np.array([frames.enu_from_ned(tuple(p)) for p in truth_ned]).reshape(-1, 3)
    lpn_enu = np.array([frames.enu_from_ned(tuple(p)) for p in link.lpn_ned_m]).reshape(-1, 3)
    est_local = _interp3(table.t_vehicle_s, link.lpn_time_boot_s, lpn_enu)
    frame_offset = np.nanmedian(est_local - table.pos_enu_m, axis=0)
    if not np.all(np.isfinite(frame_offset)):
        raise AnalysisError(f"{link.path}: its LOCAL_POSITION_NED does not overlap the record's t_vehicle")
    truth = _interp3(table.t_vehicle_s, t_truth[order], truth_enu_local) - frame_offset
    drift = float(np.ptp(link.truth_arrival_s - t_truth))
    return TruthAlignment(truth, link.truth_type, drift, [float(v) for v in frame_offset], int(t_truth.size))


def analyze(table: FlightTable, link: LinkRecording | None) -> dict:
    """The figures of one flight over t >= 10 s (m): vs the estimate always; vs the truth and the
    estimate's own error when `link` carries the truth."""
    late = table.t_s >= RMS_FROM_S
    if not late.any():
        raise AnalysisError(f"{table.path}: no rows at t >= {RMS_FROM_S:g} s")
    e_est = table.pos_enu_m[late] - table.ref_enu_m[late]
    out: dict = {
        "record": str(table.path),
        "rows": int(late.sum()),
        "t_from_s": RMS_FROM_S,
        "rms_vs_estimate_m": _rms(e_est),
        "rms_vs_estimate_axes_m": _rms_axes(e_est),
    }
    if link is None:
        return out
    aligned = align_truth(table, link, RMS_FROM_S)
    truth = aligned.truth_enu_m[late]
    valid = np.all(np.isfinite(truth), axis=1)
    if valid.sum() < 0.9 * late.sum():
        raise AnalysisError(f"{link.path}: its truth covers {valid.sum()} of the {late.sum()} rows at t >= 10 s")
    est_err = table.pos_enu_m[late][valid] - truth[valid]
    true_err = e_est[valid] - est_err  # (p_est - p_ref) - (p_est - p_true)
    out.update(
        truth_source=f"{aligned.truth_type} in {link.path.name}",
        truth_rows=int(valid.sum()),
        truth_samples=aligned.truth_samples,
        vehicle_clock_drift_s=aligned.clock_drift_s,
        frame_offset_enu_m=aligned.frame_offset_enu_m,
        rms_vs_truth_m=_rms(true_err),
        rms_vs_truth_axes_m=_rms_axes(true_err),
        estimate_error_rms_m=_rms(est_err),
        estimate_error_rms_axes_m=_rms_axes(est_err),
    )
    return out


def nan_to_none(value):
    """JSON-safe copy of `analyze`'s figures (NaN -> None)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list):
        return [nan_to_none(v) for v in value]
    if isinstance(value, dict):
        return {k: nan_to_none(v) for k, v in value.items()}
    return value


def find_inputs(target: str | Path, second_link: str | Path | None) -> tuple[Path, list[Path], bool]:
    """(flight.csv, the tlogs to look for the truth in, in order, whether a truth is required).

    A directory: its flight.csv; the truth from --second-link, else second-link.tlog, else
    flight.tlog (a flight with no truth anywhere is analysed against its estimate only). A tlog:
    the flight.csv beside it, the truth from --second-link or the tlog itself (then required)."""
    target = Path(target)
    if not target.exists():
        raise AnalysisError(f"{target}: no such file or directory")
    explicit = [Path(second_link)] if second_link else []
    if target.is_dir():
        found = [target / "second-link.tlog", target / "flight.tlog"]
        return target / "flight.csv", explicit or found, bool(explicit)
    return target.parent / "flight.csv", explicit or [target], True


def analyze_inputs(target: str | Path, second_link: str | Path | None = None) -> dict:
    """`offboard analyze`'s figures for a run directory or a tlog (see `find_inputs`)."""
    csv_path, candidates, required = find_inputs(target, second_link)
    links = [read_link(candidates[0])] if required else []  # a named tlog is checked first
    if links and links[0].truth_type is None:
        raise AnalysisError(f"{candidates[0]}: no ground truth in it (no {' or '.join(TRUTH_TYPES)})")
    if not csv_path.is_file():
        raise AnalysisError(f"{csv_path}: no such file (the reference and the estimate are in the flight record)")
    table = read_flight_csv(csv_path)
    for path in [] if required else [p for p in candidates if p.exists()]:
        link = read_link(path)
        if link.truth_type is not None:
            links.append(link)
            break
    out = analyze(table, links[0] if links else None)
    if table.cut is not None:
        out["record_cut"] = {"at_byte": table.cut.at_byte, "rows_read": table.cut.rows_read, "why": table.cut.why}
    return out
