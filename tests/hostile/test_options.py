"""Issue 17: options that were silently wrong, not honoured or unbounded. Each is refused before
anything flies with one line on stderr and exit 2, or (a flight that did not complete) reported in
its row and by its exit code. In-process where it can be (run_cli), in a process where the process
is the point."""

from __future__ import annotations

import errno
import json

import pytest
from runner_support import run_cli

import offboard_cli

pytestmark = pytest.mark.timeout(60)
SHORT = ("--engine", "reference", "--set", "scenario.duration_s=0.5")


# ---- offboard compare: a row that does not hide how the flight ended; --link in its ranges -----


def test_a_failsafe_ends_the_row_and_the_exit_code(capsys, tmp_path):
    out = tmp_path / "m.json"
    code, line = run_cli(
        capsys, "compare", *SHORT, "--methods", "pd", "--link", "telemetry_latency_s=10", "--json", str(out)
    )
    # the table, the JSON and then the exit code of a failsafe (as offboard fly / sim: 5)
    assert code == 5 and line.startswith("offboard compare: pd: failsafe at 0.00 s: telemetry 10000 ms old"), line
    run = json.loads(out.read_text())["runs"]["pd"]
    assert run["outcome"] == "failsafe" and run["failsafe"] and not run["diverged"], run
    assert run["ended"].startswith("failsafe at 0.00 s") and run["steady_state_error_m"] == [None] * 3, run


def test_a_completed_run_says_so(capsys):
    assert offboard_cli.main(["compare", *SHORT, "--methods", "pd"]) == 0
    row = next(r for r in capsys.readouterr().out.splitlines() if r.startswith("| PD control"))
    assert row.split("|")[2].strip() == "completed", row


@pytest.mark.parametrize(
    "link, words",
    [
        ("telemetry_latency_s=1e9", "--link telemetry_latency_s: must be >= 0 and <= 10 s, got 1000000000.0"),
        ("setpoint_jitter_s=inf", "setpoint_jitter_s: must be >= 0 and <= 10 s"),
        ("telemetry_loss=nan", "telemetry_loss: a probability, must be >= 0 and <= 1"),
        ("stale_telemetry_s=0", "stale_telemetry_s: must be > 0 and <= 10 s"),
        ("seed=-1", "seed: must be an integer from 0 to 2**63 - 1"),
        ("seed=" + "9" * 30, "seed: must be an integer from 0 to 2**63 - 1"),
    ],
)
def test_link_values_outside_their_range(capsys, link, words):
    code, line = run_cli(capsys, "compare", *SHORT, "--link", link)
    assert code == 2 and words in line, line


# ---- endpoints: one parser, ports in range, a serial port that is a device ---------------------


@pytest.mark.parametrize(
    "argv, words",
    [
        (
            ["fly", "--connect", "udpin:127.0.0.1:99999"],
            "--connect: 'udpin:127.0.0.1:99999': port 99999 is not in 1..65535",
        ),
        (["fly", "--connect", "udpin:127.0.0.1:9", "--gcs", "udpout:127.0.0.1:99999"], "--gcs: "),
        (["sim", "--gcs", "udpout:127.0.0.1:0"], "--gcs: 'udpout:127.0.0.1:0': port 0 is not in 1..65535"),
        (["identify", "--connect", "tcp:127.0.0.1:65536"], "--connect: 'tcp:127.0.0.1:65536': port 65536"),
        (["fleet", "--connect", "udpin:127.0.0.1:99999", "--connect", "udpin:127.0.0.1:14541"], "port 99999"),
        (["vehicle", "--personality", "px4", "--udp-target", "127.0.0.1:0"], "--udp-target: '127.0.0.1:0': port 0"),
        (["vehicle", "--personality", "px4", "--udp-target", "127.0.0.1:99999"], "--udp-target: "),
        (["vehicle", "--personality", "px4", "--udp-bind", "127.0.0.1:123456"], "port 123456 is not in 0..65535"),
        (["vehicle", "--personality", "ardupilot", "--tcp", "127.0.0.1:70000"], "--tcp: "),
        (["vehicle", "--personality", "px4", "--gcs-bind", "127.0.0.1:70000"], "--gcs-bind: "),
    ],
)
def test_a_port_out_of_range_is_refused_up_front(capsys, tmp_path, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)  # nothing may be flown or written
    code, line = run_cli(capsys, *argv)
    assert code == 2 and words in line, line
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("command", [["sim"], ["fly", "--connect", "udpin:127.0.0.1:9"]])
def test_gcs_serial_pointing_at_a_regular_file(capsys, tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    file = tmp_path / "not-a-tty"
    file.write_text("")
    code, line = run_cli(capsys, *command, "--gcs", f"serial:{file}:57600")
    assert code == 2 and line.endswith(
        f"--gcs: {file} is a regular file, not a serial device (a character device such as /dev/ttyACM0)"
    ), line
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "urls",
    [
        ["udpin:127.0.0.1:14540", "udpin:127.0.0.1:14541", "udpin:127.0.0.1:14540"],
        ["udpin:0.0.0.0:14540", "udp://:14540"],  # the same port listened on, two spellings
        ["udpin:0.0.0.0:14540", "udpin:127.0.0.1:14540"],  # all addresses and one of them
        ["tcp:127.0.0.1:5760", "tcp://127.0.0.1:5760"],
    ],
)
def test_a_fleet_with_one_endpoint_twice(capsys, tmp_path, urls):
    code, line = run_cli(
        capsys, "fleet", *(a for u in urls for a in ("--connect", u)), "--log-dir", str(tmp_path / "l")
    )
    assert code == 2 and "have the same endpoint" in line and "one per vehicle" in line, line
    assert not (tmp_path / "l").exists()


def test_distinct_fleet_endpoints_are_not_duplicates():
    from offboard.link.endpoint import parse_endpoint
    from offboard_cli.fleet import refuse_shared_endpoints

    refuse_shared_endpoints(
        [
            parse_endpoint(u)
            for u in ("udpin:127.0.0.1:14540", "udpin:127.0.0.2:14540", "tcpin:0.0.0.0:14540", "tcp:127.0.0.1:14540")
        ]
    )


# ---- offboard campaign: a blank scheduler is no address; workers bounded -------------------------


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--scheduler", ""], "--scheduler '': expected an address like tcp://HOST:PORT"),
        (["--scheduler", "  "], "--scheduler '  ': expected an address"),
        (["--scheduler", "tcp://"], "--scheduler 'tcp://': expected an address"),
        (["--workers", "100000"], "--workers must be 1.."),
        (["--workers", "0"], "--workers must be 1.."),
        (["--chunk", "0"], "--chunk must be 1..300000, got 0"),
        (["--sweep-n", "0"], "--sweep-n must be 1..10000, got 0"),  # (without --sweep it was ignored: it flew)
        (["--link", "telemetry_latency_s=1e9"], "link.telemetry_latency_s: must be >= 0 and <= 10 s"),
    ],
)
def test_campaign_options_out_of_range(capsys, tmp_path, extra, words):
    out = tmp_path / "c"
    code, line = run_cli(capsys, "campaign", "configs/paper.toml", "-n", "2", "--out", str(out), *extra)
    assert code == 2 and words in line, line
    assert not out.exists()  # refused before anything flew


def test_the_workers_bound_is_per_core():
    from offboard_cli.campaign import WORKERS_PER_CORE, max_workers
    from sim.campaign.limits import default_workers

    assert max_workers() == WORKERS_PER_CORE * default_workers() >= default_workers()  # the default is allowed


def test_a_pool_never_starts_more_processes_than_tasks(monkeypatch):
    """--workers 8 for 2 chunks starts 2 processes, not 8."""
    from sim.campaign import executor

    started = []

    class FakePool:
        def __init__(self, processes, **pool_options):  # initializer: the parent-death watch
            started.append(processes)

        def imap_unordered(self, fn, tasks, chunksize):
            return iter(())

        def close(self):
            pass

        def join(self):
            pass

    class FakeContext:
        Pool = FakePool

    monkeypatch.setattr(executor.multiprocessing, "get_context", lambda kind: FakeContext())
    assert executor.run_local(["a", "b"], 8, lambda r: None) == "2 local processes"
    assert started == [2]


# ---- presets: a chain of `extends` bounded and resolved in linear time ------------------------


def _chained(n: int) -> dict:
    """n presets, p0 extends nothing, p{i} extends p{i-1}."""
    presets: dict = {"p0": {"scenario": {"duration_s": 3.0}}}
    for i in range(1, n):
        presets[f"p{i}"] = {"extends": f"p{i - 1}"}
    return presets


def test_a_long_chain_of_presets_is_refused_at_once(tmp_path):
    import time
    from pathlib import Path

    from offboard.command.errors import ConfigError
    from offboard.config.presets import MAX_PRESET_CHAIN, preset_chain

    presets = _chained(25_000)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"\[presets.p24999\] extends a chain of more than 64 presets"):
        preset_chain(Path("c.toml"), presets, "p24999")
    assert time.perf_counter() - t0 < 0.5  # (was 6 to 19 s: quadratic in the chain)
    assert len(preset_chain(Path("c.toml"), presets, "p63")) == MAX_PRESET_CHAIN  # 64 is fine


def test_a_chained_preset_file_loads_or_is_refused_in_one_line(capsys, tmp_path):
    from pathlib import Path

    text = Path("configs/paper.toml").read_text() + '\n[presets.p0]\nextends = "best"\n'
    text += "".join(f'[presets.p{i}]\nextends = "p{i - 1}"\n' for i in range(1, 2000))
    path = tmp_path / "chain.toml"
    path.write_text(text)
    code, line = run_cli(capsys, "compare", "--config", str(path), "--preset", "p1999", *SHORT)
    assert code == 2 and "[presets.p1999] extends a chain of more than 64 presets" in line, line
    assert offboard_cli.main(["compare", "--config", str(path), "--preset", "p62", *SHORT, "--methods", "pd"]) == 0
    capsys.readouterr()


# ---- offboard identify: an excitation that excites nothing, or not what it says ----------------


def _identify_config(tmp_path, **identify) -> str:
    from pathlib import Path

    text = Path("configs/px4-sih.toml").read_text()
    lines = "".join(f"{k} = {v!r}\n" for k, v in identify.items())
    path = tmp_path / "id.toml"
    path.write_text(text.replace("[identify]", "[identify]\n" + lines, 1))
    return str(path)


@pytest.mark.parametrize(
    "identify, words",
    [
        ({"chirp_start_hz": 2.0, "chirp_end_hz": 0.5}, "identify.chirp_end_hz (0.5) must be above chirp_start_hz (2)"),
        ({"chirp_start_hz": 1.0, "chirp_end_hz": 1.0}, "identify.chirp_end_hz (1) must be above chirp_start_hz (1)"),
        (
            {"chirp_start_hz": 0.05, "chirp_end_hz": 0.5, "chirp_s": 2.0},
            "identify.chirp_s (2 s) is too short for one period: the sweep from 0.05 to 0.5 Hz completes 0.39 cycles",
        ),
        ({"chirp_amplitude_deg": 0.0}, "identify.chirp_amplitude_deg: must be >= 0.5"),
        ({"thrust_step_fraction": 0.0}, "identify.thrust_step_fraction: must be >= 0.01"),
    ],
)
def test_a_degenerate_excitation_is_refused_before_connecting(capsys, tmp_path, identify, words):
    cfg = _identify_config(tmp_path, **identify)
    log_dir = tmp_path / "log"
    code, line = run_cli(
        capsys, "identify", "--connect", "udpin:127.0.0.1:9", "--config", cfg, "--log-dir", str(log_dir)
    )
    assert code == 2 and words in line, line
    assert not log_dir.exists()  # before the link was opened
    code, line = run_cli(capsys, "compare", "--config", cfg, *SHORT)  # the file is refused as a whole
    assert code == 2 and words in line, line


def test_the_excitation_check_guards_the_pure_settings_too():
    from offboard.reference.excitation import ExcitationSettings

    table = dict.fromkeys(
        ("rest_s", "attitude_step_s", "yaw_step_s", "chirp_s", "thrust_step_s", "stop_radius_m"), 10.0
    )
    table |= {"attitude_step_deg": 5.0, "yaw_step_deg": 30.0, "chirp_amplitude_deg": 3.0, "thrust_step_fraction": 0.05}
    ExcitationSettings.from_table({**table, "chirp_start_hz": 0.2, "chirp_end_hz": 3.0})
    for bad, words in (
        ({"chirp_amplitude_deg": 0.0}, "chirp_amplitude_deg must be positive"),
        ({"chirp_start_hz": 0.0}, "positive"),
    ):
        with pytest.raises(ValueError, match=words):
            ExcitationSettings.from_table({**table, "chirp_start_hz": 0.2, "chirp_end_hz": 3.0, **bad})


# ---- every numeric option of offboard vehicle in a range, refused in one line ----------------


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--speed-up", "1e-9"], "--speed-up must be 0.01..100, got 1e-09"),
        (["--speed-up", "1e9"], "--speed-up must be 0.01..100"),
        (["--speed-up", "nan"], "--speed-up must be 0.01..100, got nan"),
        (["--boot", "1e12"], "--boot must be 0..600 s, got 1000000000000.0"),
        (["--boot", "-1"], "--boot must be 0..600 s"),
        (["--boot", "2", "--boot-reset-in-flight", "1e9"], "--boot-reset-in-flight must be 0.001..3600 s"),
        (["--boot", "2", "--boot-reset-on-ground", "0"], "--boot-reset-on-ground must be 0.001..3600 s"),
        (["--boot-reset-in-flight", "2"], "--boot-reset-in-flight needs --boot"),
        (["--boot-reset-jump", "inf"], "--boot-reset-jump must be -100..100 m"),
        (["--status-interval", "1e-9"], "--status-interval must be 0 (none) or 0.1..3600 s"),
        (["--status-interval", "-1"], "--status-interval must be 0 (none) or 0.1..3600 s"),
        (["--sysid", "0"], "--sysid must be 1..255, got 0"),
        (["--sysid", "256"], "--sysid must be 1..255, got 256"),
        (["--gcs-port", "70000"], "--gcs-port must be 1..65535, got 70000"),
        (["--udp-target", "127.0.0.1:0"], "--udp-target: '127.0.0.1:0': port 0 is not in 1..65535"),
        (["--home", "91", "0"], "vehicle.home_lat_deg: must be <= 90"),
    ],
)
def test_vehicle_numbers_out_of_range(capsys, extra, words):
    code, line = run_cli(capsys, "vehicle", "--personality", "px4", *extra)
    assert code == 2 and words in line, line


def test_python_m_sim_has_the_same_ranges(capsys):
    from sim.__main__ import main

    assert main(["--personality", "px4", "--speed-up", "0"]) == 2
    assert capsys.readouterr().err.strip() == "python -m sim: --speed-up must be 0.01..100, got 0.0"


@pytest.mark.parametrize(
    "argv, words",
    [
        (["sim", "--vehicle-gcs-port", "70000"], "--vehicle-gcs-port must be 0..65535, got 70000"),
        (
            ["fleet", "--vehicles", "3000", "--base-connect", "udpin:0.0.0.0:1000"],
            "a fleet has 2 to 16 vehicles, got 3000",
        ),
        (["fly", "--connect", "udpin:127.0.0.1:9", "--rate", "nan"], "50..250 Hz"),
        (["fleet", "--vehicles", "2", "--base-connect", "udpin:0.0.0.0:14540", "--duration", "1e9"], "3600"),
    ],
)
def test_other_numbers_out_of_range(capsys, tmp_path, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    code, line = run_cli(capsys, *argv)
    assert code == 2 and words in line, line
    assert not (tmp_path / "runs").exists()


def test_every_numeric_option_has_a_range_or_a_check():
    """The sweep of every subcommand's options: a number is ranged where it is declared
    (offboard.command.options), or named here with the place that bounds it."""
    import argparse

    from offboard.command.options import RANGES_DEST

    bounded_elsewhere = {
        ("fly", "--rate"): "RunnerSettings.from_config: 50..250 Hz",
        ("fly", "--duration"): "run_fly and RunnerSettings.from_config: up to 3600 s",
        ("fleet", "--rate"): "RunnerSettings.from_config",
        ("fleet", "--duration"): "RunnerSettings.from_config",
        ("fleet", "--vehicles"): "endpoints_of / offboard.fleet: 2..16",
        ("sim", "--vehicles"): "offboard.fleet.formation.fleet_configs: 2..16",
        ("campaign", "--flights"): "sim.campaign.plan: 1..MAX_FLIGHTS",
        ("campaign", "--seed"): "sim.campaign (issue 17, outputs)",
        ("campaign", "--worst"): "spec_from_args: 0..MAX_WORST",
        ("vehicle", "--home"): "offboard.config.schema.RANGES: vehicle.home_lat_deg / home_lon_deg",
    }
    parser = offboard_cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    unbounded = []
    for name, p in sub.choices.items():
        ranged = {r.dest for r in p.get_default(RANGES_DEST) or ()}
        for action in p._actions:
            if action.type in (int, float) and action.dest not in ranged:
                option = max(action.option_strings, key=len)
                if (name, option) not in bounded_elsewhere:
                    unbounded.append(f"{name} {option}")
    assert not unbounded, unbounded


# ---- the vehicle child: its output reaches the parent whatever the disk ------------------------


class _FullDisk:
    """A log file whose every write fails with ENOSPC (as a full disk's)."""

    def __init__(self, *args, **kwargs):
        pass

    def write(self, text):
        raise OSError(errno.ENOSPC, "No space left on device")

    def flush(self):
        pass

    def close(self):
        pass


def test_a_vehicle_log_that_cannot_be_written_stops_the_log_only(monkeypatch, tmp_path):
    """Every write of the log fails (ENOSPC). The vehicle still comes up (its ready line went
    through the pipe, not the file), serves, and the failure is named."""
    from sim import vehicle_process
    from sim.vehicle_process import SimVehicle

    monkeypatch.setattr(vehicle_process, "open", _FullDisk, raising=False)  # the log's open, in this process
    log = tmp_path / "vehicle.log"
    with SimVehicle("px4", log_path=log) as v:
        assert v.ready_line.startswith("vehicle ready:")
        assert v.log_error == f"{log}: No space left on device"
        assert "vehicle ready:" in v.output()


def test_a_vehicles_refusal_is_reported_with_its_reason_when_its_log_cannot_be_written(monkeypatch, tmp_path):
    """The child's own reason ("refusing to start ...") reaches the parent when its log cannot be
    written (it said "exited with code 1: no output")."""
    from runner_support import write_config

    from sim import vehicle_process
    from sim.vehicle_process import SimVehicle, VehicleStartError

    monkeypatch.setattr(vehicle_process, "open", _FullDisk, raising=False)
    weak = write_config(tmp_path / "weak.toml", presets={"best": {"vehicle": {"max_thrust_n": 10.0}}})
    with pytest.raises(VehicleStartError) as info:
        SimVehicle("px4", weak, "best", log_path=tmp_path / "vehicle.log").start()
    assert info.value.exit_code == 2 and "cannot lift the plant's weight" in str(info.value), info.value


UNSHARE = __import__("shutil").which("unshare")


def _namespaces_work() -> bool:
    import subprocess

    return (
        UNSHARE is not None
        and subprocess.run([UNSHARE, "-rm", "true"], capture_output=True, timeout=10).returncode == 0
    )


@pytest.mark.skipif(not _namespaces_work(), reason="no user namespaces here (unshare -rm)")
def test_offboard_sim_with_its_log_dir_on_a_full_disk(tmp_path):
    """--log-dir on a tmpfs filled to the last block: the vehicle starts and the flight is flown
    (it said "simulated vehicle exited with code 1: no output", exit 3); each log that could not
    be written says so in one line."""
    import subprocess
    import sys

    from runner_support import ROOT, write_config

    cfg = write_config(tmp_path / "short.toml", scenario={"duration_s": 1.0})
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    sim_cmd = [
        sys.executable,
        "-m",
        "offboard_cli",
        "sim",
        "--config",
        str(cfg),
        "--quiet",
        "--log-dir",
        str(mnt / "run"),
    ]
    sim_cmd += ["--json", str(tmp_path / "summary.json")]
    fill = f'dd if=/dev/zero of="{mnt}/fill" bs=4k 2>/dev/null'
    script = f'mount -t tmpfs -o size=64k tmpfs "{mnt}" || exit 99; mkdir "{mnt}/run"; {fill}; exec "$@"'
    proc = subprocess.run(
        [UNSHARE, "-rm", "sh", "-c", script, "sh", *sim_cmd], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 7, proc.stderr  # flown as planned; the records that did not fit are named
    assert "Traceback" not in proc.stderr
    assert "flown as planned; but records incomplete: flight.csv: no space left on device" in proc.stderr
    assert f"logging stopped: {mnt}/run/vehicle.log: No space left on device (the vehicle's log)" in proc.stderr
    assert "flight: completed" in proc.stdout
    assert json.loads((tmp_path / "summary.json").read_text())["outcome"] == "completed"
