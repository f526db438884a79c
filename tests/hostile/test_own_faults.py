"""Faults in our own process (issue 9, item 3): an exception in the law, a broken record writer, a
full disk. Each against the simulated vehicle (its own process, lockstep) through the
fault-injecting proxy of tests/runner_support.py, which records the vehicle's heartbeat modes and
the setpoints that reach it. For each: the vehicle was commanded hold (PX4 AUTO.LOITER, seen in its
own heartbeats), the exit code and the one-line reason, and what was written (a crash at the fault
would have lost at most the last second: the files on disk are read at that instant).

The full disk is made real in the last test: `offboard fly` in a user and mount namespace
(`unshare -rm`, no root needed) writing its logs to a 160 KiB tmpfs; elsewhere it is a file whose
writes raise ENOSPC past a size, at the connection's tlog writer and at the CSV writer."""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from runner_support import FaultProxy, wait_until, write_config

from offboard.config import loading as config
from offboard.control.outer_loop import outer_step
from offboard.link.connection import Connection
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.mav import mavutil
from offboard.link.modes import PX4_HOLD
from offboard.records.flight_log import CSV, TLOG, FlightCsv, write_records
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from offboard.runner.cycle import CycleRecord
from offboard.runner.handover import Handover
from offboard.runner.outcome import EXIT_CODES, Fault
from offboard.runner.phases import Phase
from sim.vehicle_process import SimVehicle, free_port

pytestmark = pytest.mark.timeout(60)

RUNNER = dict(end_action="hold", failsafe_action="hold")
DURATION_S = 6.0
FAULT_AT_CYCLE = 300  # 3 s into the flight at 100 Hz
LOST_AT_MOST_S = 1.0


class LimitedRaw(io.RawIOBase):
    """A file on a disk with `room` bytes left: writes what fits, then ENOSPC (as write(2) does)."""

    def __init__(self, path: Path, room: int):
        self._fh = open(path, "wb", buffering=0)  # noqa: SIM115 (closed by close())
        self.room = room

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(self.room, len(b))
        self._fh.write(bytes(b[:n]))
        self.room -= n
        return n

    def close(self) -> None:
        self._fh.close()
        super().close()


def fly(tmp_path: Path, step_fn=outer_step, sink=None, tlog_room: int | None = None):
    """One lockstep flight of DURATION_S through the proxy, the tlog and flight.csv in tmp_path/log;
    returns (result, runner, proxy, log_dir, end time)."""
    cfg_path = write_config(tmp_path / "flight.toml", runner=RUNNER)
    cfg = config.load(cfg_path, "best")
    log_dir = tmp_path / "log"
    log_dir.mkdir()
    port = free_port()
    with (
        FaultProxy(port) as proxy,
        SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=True, udp_target_port=proxy.vehicle_side_port),
    ):
        link = Link(parse_endpoint(f"udpin:127.0.0.1:{port}"), tlog_path=log_dir / TLOG)
        if tlog_room is not None:
            link.connection._open_tlog = lambda: io.BufferedWriter(LimitedRaw(log_dir / TLOG, tlog_room))
        settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=DURATION_S)
        sink = sink if sink is not None else FlightCsv(log_dir / CSV)
        runner = Runner(cfg, settings, link, step_fn=step_fn, records=sink, handle_signals=False)
        try:
            result = runner.run()
        finally:
            link.close()
        t_end = time.monotonic()
        wait_until(lambda: proxy.modes_after(t_end), 2.5)  # the vehicle's next heartbeat (1 Hz)
    return result, runner, proxy, log_dir, cfg, settings


def csv_rows(path: Path) -> list[dict[str, float]]:
    """The data rows of a flight.csv as far as it is on disk (a torn last line is dropped)."""
    text = path.read_text() if path.exists() else ""
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines.pop()
    reader = csv.DictReader(lines)
    return [{k: float(v) for k, v in row.items()} for row in reader]


def tlog_last_odometry_s(path: Path) -> float:
    """The vehicle's time of the newest ODOMETRY on disk in a tlog (-inf without one)."""
    newest = -math.inf
    m = mavutil().mavlink_connection(str(path))
    while True:
        msg = m.recv_match(type="ODOMETRY")
        if msg is None:
            break
        newest = max(newest, msg.time_usec * 1e-6)
    m.close()
    return newest


def assert_hold_commanded(result, proxy):
    """The failsafe's action: AUTO.LOITER sent and confirmed, seen in the vehicle's heartbeats,
    no setpoint after it (one on the wire allowed)."""
    f = result.fault
    assert "AUTO.LOITER" in f.action and f.confirmed, f
    t_action = result.t0_monotonic_s + f.action_s
    assert PX4_HOLD in proxy.modes_after(t_action)
    assert proxy.setpoints_after(t_action + 0.005) <= 1


def assert_one_line(reason: str, *words: str):
    assert "\n" not in reason and "Traceback" not in reason
    for w in words:
        assert w in reason, reason


def test_exception_in_the_law_commands_hold_and_loses_at_most_a_second(tmp_path):
    calls = {"n": 0}
    at_fault: dict[str, float] = {}
    log_dir = tmp_path / "log"

    def failing_step(state, ref, params, adaptive, dt):
        calls["n"] += 1
        if calls["n"] == FAULT_AT_CYCLE:
            # what a crash at this instant would leave: the files as the OS has them now
            last = runner_rows[-1]
            at_fault.update(
                t_flight_s=last.t_flight_s,
                t_vehicle_s=last.t_vehicle_s,
                csv_t_flight_s=csv_rows(log_dir / CSV)[-1]["t_flight"],
                tlog_vehicle_s=tlog_last_odometry_s(log_dir / TLOG),
            )
            raise RuntimeError("injected fault in the law\nsecond line")
        return outer_step(state, ref, params, adaptive, dt)

    runner_rows: list = []

    class Sink(FlightCsv):  # to see the runner's rows from inside the law
        def write(self, record, scenario_t0_s):
            runner_rows.append(record)
            return super().write(record, scenario_t0_s)

    result, _runner, proxy, _dir, _cfg, _s = fly(tmp_path, step_fn=failing_step, sink=Sink(log_dir / CSV))
    assert result.outcome is Outcome.INTERNAL_ERROR and result.exit_code == EXIT_CODES[Outcome.INTERNAL_ERROR] == 6
    assert result.fault.fault is Fault.INTERNAL_ERROR and result.fault.phase == "scenario"
    assert_one_line(result.reason, "internal error", "RuntimeError: injected fault in the law", "AUTO.LOITER")
    assert "second line" not in result.reason
    assert_hold_commanded(result, proxy)
    # at the fault, the files on disk missed at most the last second of the flight
    assert at_fault["t_flight_s"] - at_fault["csv_t_flight_s"] <= LOST_AT_MOST_S
    assert at_fault["t_vehicle_s"] - at_fault["tlog_vehicle_s"] <= LOST_AT_MOST_S
    # after the run: every cycle flown is in the live flight.csv
    on_disk = csv_rows(log_dir / CSV)
    assert len(on_disk) == len(result.rows) == FAULT_AT_CYCLE - 1


class BrokenSink(FlightCsv):
    """A record writer with a bug: the Nth record raises TypeError."""

    def __init__(self, path: Path, fail_at: int):
        super().__init__(path)
        self.n, self.fail_at = 0, fail_at

    def write(self, record, scenario_t0_s):
        self.n += 1
        if self.n == self.fail_at:
            raise TypeError("injected bug in the record writer")
        return super().write(record, scenario_t0_s)


def test_exception_in_the_record_writer_commands_hold(tmp_path):
    log_dir = tmp_path / "log"
    result, _runner, proxy, _dir, cfg, settings = fly(tmp_path, sink=BrokenSink(log_dir / CSV, FAULT_AT_CYCLE))
    assert result.outcome is Outcome.INTERNAL_ERROR and result.exit_code == 6
    assert_one_line(result.reason, "TypeError: injected bug in the record writer", "AUTO.LOITER")
    assert_hold_commanded(result, proxy)
    # the live file has what the writer wrote before its bug; the summary and the whole record follow
    assert len(csv_rows(log_dir / CSV)) == FAULT_AT_CYCLE - 1
    summary = write_records(result, cfg, settings, log_dir, "fly", plots=False)
    assert summary["exit_code"] == 6 and summary["failsafe"]["fault"] == "internal_error"
    assert len(csv_rows(log_dir / CSV)) == len(result.rows) == FAULT_AT_CYCLE
    assert json.loads((log_dir / "summary.json").read_text())["outcome"] == "internal_error"


def test_exception_at_the_hand_over_still_commands_hold(tmp_path, monkeypatch):
    """A bug after streaming stopped but before the end of the flight's mode was sent: the vehicle
    would be left in OFFBOARD without setpoints; the safe action is commanded instead."""

    def broken_end_of_flight(self):
        raise KeyError("injected bug at the hand-over")

    monkeypatch.setattr(Handover, "end_of_flight", broken_end_of_flight)
    result, _runner, proxy, log_dir, _cfg, _s = fly(tmp_path)
    assert result.outcome is Outcome.INTERNAL_ERROR and result.exit_code == 6
    assert_one_line(result.reason, "internal error: KeyError: 'injected bug at the hand-over'")
    assert result.fault.fault is Fault.INTERNAL_ERROR and result.fault.phase == "handover"
    assert_hold_commanded(result, proxy)
    assert len(csv_rows(log_dir / CSV)) == len(result.rows) >= DURATION_S * 100 - 1


def test_full_disk_degrades_logging_not_flight(tmp_path):
    log_dir = tmp_path / "log"
    csv_room, tlog_room = 300_000, 250_000  # both run out during the flight
    sink = FlightCsv(
        log_dir / CSV, opener=lambda p: io.TextIOWrapper(io.BufferedWriter(LimitedRaw(p, csv_room)), newline="")
    )
    result, _runner, proxy, _dir, cfg, settings = fly(tmp_path, sink=sink, tlog_room=tlog_room)
    # the flight went on: the whole scenario, then the planned hold, confirmed by the vehicle
    assert result.outcome is Outcome.COMPLETED and result.exit_code == 0 and result.fault is None
    scenario = [r for r in result.rows if r.phase.value == "scenario"]
    assert scenario[-1].t_flight_s - scenario[0].t_flight_s >= DURATION_S - 0.02
    assert any(e.kind == "handover" and "vehicle in AUTO.LOITER" in e.text for e in result.events)
    assert PX4_HOLD in proxy.modes_after(result.t0_monotonic_s + result.events[-1].t_s)
    # one line per file that stopped, with its time
    stopped = [e for e in result.events if e.kind == "logging"]
    assert len(stopped) == 2, stopped
    assert {e.text.split(":")[1].strip() for e in stopped} == {TLOG, CSV}
    assert all("no space left on device" in e.text and "the flight goes on" in e.text for e in stopped)
    flight_start = next(e.t_s for e in result.events if e.kind == "fly")
    lost = result.info["logging_lost"]
    assert all(flight_start < x["t_s"] < result.wall_time_s for x in lost), (flight_start, lost)
    # the files hold what fitted: flight.csv is not rewritten at the end (that would lose it too)
    assert os.path.getsize(log_dir / CSV) == csv_room and os.path.getsize(log_dir / TLOG) == tlog_room
    summary = write_records(result, cfg, settings, log_dir, "fly", plots=False)
    assert os.path.getsize(log_dir / CSV) == csv_room
    assert [x["file"] for x in summary["logging_lost"]] == [x["file"] for x in lost]
    written = csv_rows(log_dir / CSV)
    assert 0 < len(written) < len(result.rows)
    assert summary["metrics"] is not None  # computed from the rows kept in memory


UNSHARE = shutil.which("unshare")


def _namespaces_work() -> bool:
    if UNSHARE is None:
        return False
    probe = subprocess.run([UNSHARE, "-rm", "true"], capture_output=True, timeout=10)
    return probe.returncode == 0


@pytest.mark.skipif(not _namespaces_work(), reason="no user namespaces here (unshare -rm)")
def test_full_disk_for_real_on_a_tiny_tmpfs(tmp_path):
    """`offboard fly` with its log directory on a 160 KiB tmpfs: the disk fills during the flight
    (tlog, CSV, then the summary itself); the flight completes and holds, stderr says what was lost
    (a line as each goes, then one naming them all), the exit code is 7 (flown, records
    incomplete), and --json (on another disk) keeps the summary."""
    cfg = write_config(tmp_path / "c.toml", runner=RUNNER)
    mnt, keep = tmp_path / "mnt", tmp_path / "kept"
    mnt.mkdir()
    with SimVehicle("px4", cfg, "best", spawn="hover", lockstep=True) as v:
        fly_cmd = [sys.executable, "-m", "offboard_cli", "fly", "--connect", v.connect, "--config", str(cfg)]
        fly_cmd += ["--lockstep", "--duration", str(DURATION_S), "--log-dir", str(mnt / "run")]
        fly_cmd += ["--json", str(tmp_path / "summary.json")]
        script = (
            f'mount -t tmpfs -o size=160k tmpfs "{mnt}" || exit 99; "$@"; rc=$?; cp -r "{mnt}/run" "{keep}"; exit $rc'
        )
        proc = subprocess.run(
            [UNSHARE, "-rm", "sh", "-c", script, "sh", *fly_cmd],
            capture_output=True,
            text=True,
            timeout=50,
            cwd=tmp_path,
        )
    assert proc.returncode == 7, (proc.returncode, proc.stderr[-2000:])  # flown, records incomplete
    err = proc.stderr
    assert "Traceback" not in err
    assert err.count("logging stopped: flight.tlog: no space left on device") == 1, err
    assert f"{mnt / 'run' / 'summary.json'} not written: no space left on device" in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("offboard fly: flown as planned; but records incomplete: "), last
    assert "flight.tlog: no space left on device" in last, last  # (and flight.csv, the plots: whichever filled)
    assert f"{mnt / 'run' / 'summary.json'}: no space left on device" in last, last
    assert "flight: completed" in proc.stdout  # the report is printed all the same
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert doc["outcome"] == "completed" and doc["exit_code"] == 0
    assert any("vehicle in AUTO.LOITER" in e["text"] for e in doc["events"])
    assert "tlog" in {x["file"].split(".")[-1] for x in doc["logging_lost"]}
    assert doc["files"]["summary"] is None
    assert doc["metrics"] is not None and doc["scenario_cycles"] >= DURATION_S * 100 - 1
    assert (keep / TLOG).stat().st_size > 0  # what fitted is kept


# ---- the flush policy and the tlog writer alone (no vehicle) ---------------------------------------


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _connection_with_tlog(path: Path, clock: FakeClock) -> Connection:
    c = Connection(parse_endpoint("udpin:127.0.0.1:9"), tlog_path=path, clock=clock)
    c.tlog.open(c._open_tlog)  # as open() does, without a socket
    return c


def test_the_tlog_is_flushed_once_a_second_of_wall_time(tmp_path):
    """A quiet link (a readiness wait: heartbeats only) still leaves its tlog on disk within 1 s."""
    clock = FakeClock()
    c = _connection_with_tlog(tmp_path / TLOG, clock)
    c._log(b"\xfd" + bytes(40))  # the first write flushes
    size_first = os.path.getsize(tmp_path / TLOG)
    assert size_first == 8 + 41
    clock.t = 0.5
    c._log(b"\xfd" + bytes(40))
    assert os.path.getsize(tmp_path / TLOG) == size_first  # buffered
    clock.t = 1.0
    c._log(b"\xfd" + bytes(40))
    assert os.path.getsize(tmp_path / TLOG) == 3 * size_first  # flushed a second after the last
    c.close()


def test_a_tlog_writer_that_raises_stops_the_tlog_not_the_link(tmp_path):
    class Broken(io.RawIOBase):
        def writable(self):
            return True

        def write(self, b):
            raise TypeError("injected bug in the tlog writer")

    clock = FakeClock()
    c = Connection(parse_endpoint("udpin:127.0.0.1:9"), tlog_path=tmp_path / TLOG, clock=clock)
    c.tlog.file = Broken()
    clock.t = 2.5
    c._log(b"\xfd" + bytes(40))  # does not raise
    assert c.tlog_failure is not None and c.tlog_failure.t_mono_s == 2.5
    assert c.tlog_failure.reason == "TypeError: injected bug in the tlog writer"
    c._log(b"\xfd" + bytes(40))  # stopped: nothing more is tried
    assert c.tlog.file is None


def test_flight_csv_is_flushed_once_a_second_of_flight_time(tmp_path):
    """Lockstep flies ~12 s of flight a wall second: the flush follows flight time as well."""
    base = _record()
    sink = FlightCsv(tmp_path / CSV)
    assert sink.write(replace(base, t_flight_s=0.0), None) is True  # the first row flushes (t is NaN)
    assert sink.write(replace(base, t_flight_s=0.5), 0.0) is False
    assert len(csv_rows(tmp_path / CSV)) == 1
    assert sink.write(replace(base, t_flight_s=1.0), 0.0) is True
    rows = csv_rows(tmp_path / CSV)
    assert [r["t_flight"] for r in rows] == [0.0, 0.5, 1.0]
    assert math.isnan(rows[0]["t"]) and rows[2]["t"] == 1.0
    sink.restart()  # the flight clock restarted: the file starts again
    sink.write(replace(base, t_flight_s=0.0), 0.0)
    assert [r["t_flight"] for r in csv_rows(tmp_path / CSV)] == [0.0]
    sink.close()


def _record() -> CycleRecord:
    zero3 = (0.0, 0.0, 0.0)
    return CycleRecord(
        pos_enu_m=zero3,
        vel_enu_m_s=zero3,
        pos_ref_enu_m=zero3,
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_enu_rad=0.0,
        yaw_ref_enu_rad=0.0,
        eta_hat_m_s2=zero3,
        disturbance_hat_m_s2=zero3,
        phase=Phase.SCENARIO,
        t_flight_s=0.0,
        t_vehicle_s=0.0,
        age_position_s=0.0,
        age_attitude_s=0.0,
    )


def tlog_last_wall_s(path: Path) -> float:
    """The tlog timestamp (wall clock) of the newest complete message on disk."""
    newest = -math.inf
    m = mavutil().mavlink_connection(str(path))
    while True:
        msg = m.recv_msg()
        if msg is None:
            break
        newest = max(newest, getattr(msg, "_timestamp", -math.inf))
    m.close()
    return newest


def test_a_killed_runner_leaves_all_but_the_last_second(tmp_path):
    """The crash nothing can catch (SIGKILL, the OOM killer), in real time: the files on disk lack at
    most the last second of the flight."""
    cfg = write_config(tmp_path / "c.toml", runner=RUNNER)
    log_dir = tmp_path / "log"
    with SimVehicle("px4", cfg, "best", spawn="hover", lockstep=False) as v:
        proc = subprocess.Popen(
            [sys.executable, "-m", "offboard_cli", "fly", "--connect", v.connect, "--config", str(cfg)]
            + ["--log-dir", str(log_dir)],
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            started = None
            for line in iter(proc.stderr.readline, ""):
                if "flight started" in line:
                    started = time.monotonic()
                    break
            assert started is not None
            time.sleep(2.5)
            flown_s, killed_wall_s = time.monotonic() - started, time.time()
            proc.kill()
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.stderr.close()
    rows = csv_rows(log_dir / CSV)
    assert rows and flown_s - rows[-1]["t_flight"] <= LOST_AT_MOST_S, (flown_s, rows[-1]["t_flight"])
    assert killed_wall_s - tlog_last_wall_s(log_dir / TLOG) <= LOST_AT_MOST_S
