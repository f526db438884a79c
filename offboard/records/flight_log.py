"""What every flight leaves in its log directory, and the progress shown while it flies.

    flight.tlog    the MAVLink traffic both ways, pymavlink's tlog format (mavlogdump.py reads it)
    flight.csv     one row per control cycle, the columns of offboard.runner.cycle.CycleRecord: the
                   in-process study's (offboard.records.record; scenario frame ENU, t = 0 at the scenario
                   start, negative during a take-off transfer), then the phase, the clocks, the
                   setpoint sent (q_ned_frd [w, x, y, z], normalized thrust, FRD body rates),
                   telemetry ages and compute time
    summary.json   outcome, Table 2 metrics of the scenario (the keys of `offboard compare --json`,
                   as one run), loop timing, failsafe report, events, and `truth` (RMS vs the
                   estimate, vs the simulator's ground truth, the estimate's own error) when the
                   vehicle sent its truth (x_true, y_true, z_true in flight.csv)
    plots/*.png    the figures of `offboard.records.plots` for the scenario part

U2..U4 and the inner-loop estimates (eta_a, tau_hat) are NaN: an autopilot does not report them.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import IO, Any

from offboard.command.output_paths import os_reason, shown, write_atomic
from offboard.config.types import Config
from offboard.records.record import Record
from offboard.runner.cycle import FLIGHT_COLUMNS, CycleRecord
from offboard.runner.outcome import DIVERGED, FaultReport, FlightResult, Outcome
from offboard.runner.phases import PHASE_CODE, Phase
from offboard.runner.settings import RunnerSettings

TLOG, CSV, SUMMARY, PLOTS = "flight.tlog", "flight.csv", "summary.json", "plots"
FLUSH_S = 1.0  # the live flight.csv is flushed at least this often, in flight time and in wall time


class FlightCsv:
    """flight.csv written as the flight goes (offboard.runner.recording.RecordSink), so that a
    crash of our process loses at most the last FLUSH_S: flushed once a second of flight time (the
    lockstep vehicle flies ~12 s a second) or of wall time. `t` is NaN for rows before the scenario
    starts (its start is not known yet; `t_flight` is there); write_records rewrites the file at the
    end with `t` filled in. `opener(path)` opens the file for text writing (a test's size-limited
    one)."""

    def __init__(self, path: Path | str, opener: Callable[[Path], IO[str]] | None = None):
        self.path = Path(path)
        self.opener = opener or (lambda p: open(p, "w", newline=""))  # noqa: SIM115
        self._fh: IO[str] | None = None
        self._writer: Any = None
        self._flushed_flight_s = -math.inf
        self._flushed_wall_s = -math.inf

    def write(self, record: CycleRecord, scenario_t0_s: float | None) -> bool:
        if self._fh is None:
            self._fh = self.opener(self.path)
            self._writer = csv.writer(self._fh)
            self._writer.writerow(FLIGHT_COLUMNS)
        row = record.csv_row(scenario_t0_s if scenario_t0_s is not None else math.nan)
        self._writer.writerow([f"{v:.9g}" for v in row])
        wall_s = time.monotonic()
        if record.t_flight_s - self._flushed_flight_s >= FLUSH_S or wall_s - self._flushed_wall_s >= FLUSH_S:
            self._fh.flush()
            self._flushed_flight_s, self._flushed_wall_s = record.t_flight_s, wall_s
            return True
        return False

    def restart(self) -> None:
        """The flight clock restarted: start the file again."""
        self.close()
        self._flushed_flight_s = self._flushed_wall_s = -math.inf

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            fh.close()


def default_log_dir(preset: str, root: str | Path = "runs") -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(root) / f"{stamp}-{preset}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    return path


def flight_record(rows: list[CycleRecord], scenario_t0_s: float | None) -> Record:
    """The cycle records of a FlightResult as a Record with FLIGHT_COLUMNS (t from the scenario)."""
    rec = Record(FLIGHT_COLUMNS)
    t0 = scenario_t0_s or 0.0
    for r in rows:
        rec.append(r.csv_row(t0))
    return rec


def scenario_record(rec: Record) -> Record:
    """The rows of the scenario phase."""
    out = Record(rec.columns)
    i = rec.columns.index("phase")
    for r in rec.rows:
        if r[i] == PHASE_CODE[Phase.SCENARIO]:
            out.append(r)
    return out


def _jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "value") and not isinstance(x, (int, float, str)):
        return x.value
    return x


def _diverged(result: FlightResult) -> bool:
    """The controller itself gave up (a bound violation or a non-finite command)."""
    return result.fault is not None and result.fault.fault in DIVERGED


def metrics_of(result: FlightResult, cfg: Config) -> tuple[dict | None, Record, Record]:
    """Table 2 of the scenario part (None when none was flown), the whole record, the scenario's."""
    from offboard.records.metrics import table2

    rec = flight_record(result.rows, result.scenario_t0_flight_s)
    scn = scenario_record(rec)
    if len(scn) == 0:
        return None, rec, scn
    diverged = result.outcome is not Outcome.COMPLETED and _diverged(result)
    m = table2(scn, cfg.bounds, diverged=diverged, corridor=cfg.corridor)
    return m, rec, scn


def _failsafe_summary(fault: FaultReport) -> dict:
    return {
        "fault": fault.fault.value,
        "detail": fault.detail,
        "phase": fault.phase,
        "last_good_s": fault.last_good_s,
        "detected_s": fault.detected_s,
        "action": fault.action,
        "action_s": fault.action_s,
        "latency_s": fault.latency_s,
        "confirmed": fault.confirmed,
    }


def write_records(
    result: FlightResult,
    cfg: Config,
    settings: RunnerSettings,
    out_dir: Path,
    command: str,
    extra: dict | None = None,
    plots: bool = True,
) -> dict:
    """Write CSV, JSON summary and plots (the tlog is written by the link); returns the summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics, rec, scn = metrics_of(result, cfg)
    lost = list(result.info.get("logging_lost", []))
    if not any(x["file"] == CSV for x in lost):
        lost += _rewrite_csv(rec, out_dir / CSV, result.wall_time_s, command)
    files: dict[str, str | list[str] | None] = {
        "tlog": str(out_dir / TLOG),
        "csv": str(out_dir / CSV),
        "summary": str(out_dir / SUMMARY),
    }
    not_written: list[dict] = []  # what could not be written at the end (a full disk): file, reason
    files["plots"] = _plots(result, cfg, settings, scn, out_dir, command, not_written) if plots else []
    fault = result.fault
    diverged = _diverged(result)
    summary = {
        "command": command,
        "config": cfg.path,
        "preset": cfg.preset,
        "autopilot": result.autopilot,
        "pacing": settings.pacing.value,
        # who flew the reference: null for our controller, "position" for the autopilot's own
        "baseline": None if settings.baseline.value == "none" else settings.baseline.value,
        "rate_hz": settings.rate_hz,
        "duration_s": settings.duration_s,
        "outcome": result.outcome.value,
        "reason": result.reason,
        "exit_code": result.exit_code,
        "metrics": metrics,
        "runs": {}
        if metrics is None
        else {
            "flight": {
                "diverged": diverged,
                "diverged_at_s": fault.detected_s if fault is not None and diverged else None,
                "divergence_reason": fault.detail if fault is not None and diverged else None,
                **metrics,
                "wall_time_s": result.wall_time_s,
                "record": files["csv"],
            }
        },
        "scenario_cycles": len(scn),
        "truth": truth_summary(scn),
        "timing": result.timing,
        "failsafe": None if fault is None else _failsafe_summary(fault),
        "info": result.info,
        "events": [{"t_s": round(e.t_s, 4), "kind": e.kind, "text": e.text} for e in result.events],
        "wall_time_s": result.wall_time_s,
        "files": files,
        # the files whose logging stopped (a full disk): which, when (t_s since the runner's start), why
        "logging_lost": lost or None,
        # the files that could not be written at the end (plots, this summary itself): file, reason
        "not_written": not_written,
    }
    if extra:
        summary.update(extra)
    _write_summary(summary, out_dir / SUMMARY, files, command)
    return summary


def _plots(result, cfg: Config, settings: RunnerSettings, scn: Record, out_dir: Path, command: str, not_written):
    """The scenario's figures under out_dir/plots (their paths); a failure (a full disk, a plotting
    bug) is said on stderr and kept in not_written: it must not lose the flight's records."""
    if len(scn) <= 1:
        return []
    try:
        from offboard.records.plots import write_plots

        who = "" if settings.baseline.value == "none" else f" {settings.baseline.value} baseline"
        title = f"[{cfg.preset}] {result.autopilot or ''}{who} {settings.pacing.value}".strip()
        paths = write_plots(scn, cfg.bounds, out_dir / PLOTS, title=title, corridor=cfg.corridor)
        return [str(p) for p in paths]
    except ImportError:  # plots are optional (matplotlib missing)
        return []
    except Exception as exc:
        reason = _os_reason(exc) if isinstance(exc, OSError) else f"{type(exc).__name__}: {exc}"
        print(f"offboard {command}: plots not written: {reason}", file=sys.stderr)
        not_written.append({"file": str(out_dir / PLOTS), "reason": reason})
        return []


def _write_summary(summary: dict, path: Path, files: dict, command: str) -> None:
    """summary.json; when it cannot be written (a full disk), stderr says so and the summary is
    still returned (--json may be on another disk)."""
    try:
        write_atomic(path, json.dumps(_jsonable(summary), indent=2))
    except OSError as exc:
        reason = _os_reason(exc)
        print(f"offboard {command}: {shown(path)} not written: {reason}", file=sys.stderr)
        files["summary"] = None
        summary["not_written"].append({"file": str(path), "reason": reason})  # for --json, on another disk


def _rewrite_csv(rec: Record, path: Path, t_s: float, command: str) -> list[dict]:
    """flight.csv again, complete (`t` filled in), through a temporary file: a full disk leaves the
    live one as it was. The loss, as a logging_lost entry, when it cannot be written."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        rec.write_csv(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        reason = _os_reason(exc)
        print(f"offboard {command}: {path} not rewritten at the end ({reason}); kept as flown", file=sys.stderr)
        return [{"file": CSV, "t_s": t_s, "reason": reason}]
    return []


def _os_reason(exc: OSError) -> str:
    return os_reason(exc)


def truth_summary(scn: Record) -> dict | None:
    """The scenario's RMS vs the estimate, vs the ground truth and the estimate's own error, when
    the vehicle sent a truth (a simulator); None otherwise."""
    from offboard.records.metrics import truth_metrics

    return truth_metrics(scn)


def format_truth(t: dict | None) -> str:
    """The truth figures as one line (mm), or nothing to print."""
    if not t:
        return ""
    mm = [1e3 * t[k] for k in ("rms_vs_estimate_m", "rms_vs_truth_m", "estimate_error_rms_m")]
    return (
        f"ground truth ({t['truth_rows']} of {t['rows']} rows at t >= 10 s): RMS vs estimate {mm[0]:.3f} mm, "
        f"vs truth {mm[1]:.3f} mm, the estimate's own error {mm[2]:.3f} mm"
    )


def write_json(summary: dict, path: str | Path) -> None:
    """The summary as JSON into `path` (atomically: a failed write leaves no half file; an OSError
    names `path`)."""
    write_atomic(path, json.dumps(_jsonable(summary), indent=2))


def records_lost(summary: dict | None) -> list[tuple[str, str]]:
    """What a flight's records lack, (file, reason) a file: the logs that stopped and the files
    not written at the end; [] when every one is whole."""
    if summary is None:
        return []
    entries = [*(summary.get("logging_lost") or ()), *(summary.get("not_written") or ())]
    return [(str(x["file"]), str(x["reason"])) for x in entries]


def format_metrics(m: dict | None, reference: dict | None = None) -> str:
    """Table 2 metrics as text; with `reference` (the in-process study) side by side."""
    if m is None:
        return "no scenario flown: no metrics"

    def mm(v):
        return "-" if v is None else f"{1e3 * v:+9.3f}"

    def vec(key):
        return [m[key][i] if m[key] else None for i in range(3)]

    lines = []
    head = f"{'Table 2 metric':34s} {'flight':>28s}"
    if reference is not None:
        head += f" {'in-process':>28s} {'difference':>28s}"
    lines.append(head)

    def row(name, a, b=None, fmt=mm, diff_fmt=mm):
        text = f"{name:34s} " + " ".join(fmt(x) for x in a).rjust(28)
        if reference is not None and b is not None:
            text += " " + " ".join(fmt(x) for x in b).rjust(28)
            diff = [None if (x is None or y is None) else x - y for x, y in zip(a, b)]
            text += " " + " ".join(diff_fmt(x) for x in diff).rjust(28)
        return text

    def mm_unsigned(v):
        return "-" if v is None else f"{1e3 * v:9.3f}"

    r = reference or {}
    lines.append(row("max steady-state error x,y,z [mm]", vec("steady_state_error_m"), r.get("steady_state_error_m")))
    lines.append(row("max |x|, |y|, |z| [mm]", vec("max_abs_position_m"), r.get("max_abs_position_m"), fmt=mm_unsigned))
    lines.append(
        row(
            "RMS position error t>=10 s [mm]",
            [m["rms_position_error_m"]],
            [r.get("rms_position_error_m")] if reference else None,
            fmt=mm_unsigned,
        )
    )
    lines.append(
        row(
            "steady-state yaw error [mrad]",
            [m["steady_state_yaw_error_rad"]],
            [r.get("steady_state_yaw_error_rad")] if reference else None,
        )
    )
    lines.append(
        row(
            "settling time [s]",
            [m["settling_time_s"]],
            [r.get("settling_time_s")] if reference else None,
            fmt=lambda v: "-" if v is None else f"{v:9.3f}",
            diff_fmt=lambda v: "-" if v is None else f"{v:+9.3f}",
        )
    )
    viol = "yes" if m["bound_violation"] else "no"
    text = f"{'bound violation':34s} {viol:>28s}"
    if reference is not None:
        text += f" {('yes' if r.get('bound_violation') else 'no'):>28s}"
    lines.append(text)
    return "\n".join(lines)


def format_timing(t: dict | None, pacing: str) -> str:
    if not t or not t.get("cycles"):
        return "loop timing: no cycles"
    c = t["compute_s"]
    a = t["telemetry_age_s"]
    out = (
        f"loop timing ({pacing}, {t['cycles']} cycles): period mean {1e3 * (t['period_mean_s'] or 0):.3f} ms "
        f"(nominal {1e3 * t['period_nominal_s']:.3f} ms), p99 jitter {1e3 * (t['period_jitter_p99_s'] or 0):.3f} ms, "
        f"compute mean {1e6 * c['mean']:.0f} us / p99 {1e6 * c['p99']:.0f} us, "
        f"telemetry age mean {1e3 * a['mean']:.2f} ms / p99 {1e3 * a['p99']:.2f} ms"
    )
    g = t.get("sample_age_s")
    sources = t.get("sample_age_source") or {}
    if g and sources.get("timesync"):
        out += (
            f", sample age by the vehicle's clock (TIMESYNC) p50 {1e3 * g['p50']:.2f} ms / p99 {1e3 * g['p99']:.2f}"
            f" ms / max {1e3 * g['max']:.2f} ms"
        )
        if len(sources) > 1:
            out += (
                " (" + ", ".join(f"{n} {k}" for k, n in sorted(sources.items()) if k != "timesync") + " cycles without)"
            )
    if pacing == "lockstep":
        out += " (lockstep: periods are not paced to the wall clock)"
    return out


class FlightDisplay:
    """Events as log lines and a live status line on stderr (a line every 5 s when not a terminal)."""

    def __init__(self, stream=None, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.quiet = quiet
        self._last = 0.0
        self._status_shown = False

    def event(self, ev) -> None:
        if self.quiet:
            return
        if self._status_shown:
            self.stream.write("\r" + " " * 100 + "\r")
            self._status_shown = False
        self.stream.write(f"[{ev.t_s:8.3f} s] {ev.kind:9s} {ev.text}\n")
        self.stream.flush()

    def status(self, st: dict) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        every = 0.2 if self.tty else 5.0
        if now - self._last < every:
            return
        self._last = now
        ts = st["scenario_s"]
        where = f"{ts:6.2f}/{st['duration_s']:g} s" if ts is not None else f"{st['flight_s']:6.2f} s"
        text = (
            f"{st['phase']:9s} {where}  |e| {1e3 * st['error_m']:8.2f} mm  thrust {st['thrust_norm']:.3f}  "
            f"telemetry age {1e3 * st['age_s']:.1f} ms"
        )
        if self.tty:
            self.stream.write("\r" + text.ljust(100))
            self._status_shown = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self._status_shown:
            self.stream.write("\n")
            self._status_shown = False
