"""`offboard fly`: fly a real or simulated PX4 / ArduPilot vehicle with the adaptive controller.

Connects, checks, arms, takes off, flies the configured reference inside the configured bounds,
then holds or lands (runner.end_action). Writes the flight's records to --log-dir. An unreachable
endpoint, a refusal by the vehicle or a config that cannot be flown ends with one line on stderr
and a non-zero exit code: 2 usage or config, 3 no connection, 4 refused by the vehicle,
5 failsafe, 6 internal error (the safe action commanded first), 7 flown but a record could not be
written, 130 / 143 interrupted by SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from offboard.config.default_path import DEFAULT_CONFIG
from offboard_cli.report import add_no_report

if TYPE_CHECKING:
    from offboard.config.types import Config
    from offboard.link.endpoint import Endpoint
    from offboard.runner import FlightResult, RunnerSettings
    from offboard.runner.runner import ProducerFactory

EPILOG = """connection strings:
  pymavlink: udpin:0.0.0.0:14540 (PX4 SITL), tcp:127.0.0.1:5760 (ArduPilot SITL), udpout:HOST:PORT,
             tcpin:HOST:PORT, serial:/dev/ttyACM0:921600
  MAVSDK:    udp://:14540, udpin://0.0.0.0:14540, tcp://HOST:PORT, serial:///dev/ttyACM0:57600

exit codes: 0 flown, 2 usage/config, 3 no connection, 4 refused by the vehicle, 5 failsafe,
            6 internal error (hold / land commanded first), 7 flown but a record could not be
            written (a full disk; each named on stderr), 130/143 interrupted"""


def register(sub) -> None:
    p = sub.add_parser(
        "fly",
        help="fly a PX4 or ArduPilot vehicle (real, SITL or simulated) over MAVLink",
        description="Connect to an autopilot, arm, take off, fly the config's reference inside its "
        "bounds with the adaptive position-constrained controller, then hold or land.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_common(p)
    p.add_argument("--connect", required=True, metavar="URL", help="connection string (see below)")
    p.add_argument(
        "--autopilot",
        choices=["auto", "px4", "ardupilot"],
        default="auto",
        help="which autopilot to expect (default: from its heartbeat)",
    )
    p.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="setpoint rate, 50..250 Hz (default: the config's rates.outer_hz, 100 Hz)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="scenario length, s (default: the config's)")
    p.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="for a simulated vehicle run with --lockstep: be driven by its telemetry",
    )
    add_gcs_argument(p)
    p.set_defaults(func=run_fly)


def add_gcs_argument(p: argparse.ArgumentParser) -> None:
    """`--gcs URL`: the flight forwarded to a ground station (offboard.link.gcs_forward)."""
    p.add_argument(
        "--gcs",
        metavar="URL",
        help="forward the vehicle's messages to a ground station at URL (e.g. udpout:127.0.0.1:14550); "
        "what it sends back is forwarded except what would fly the vehicle beside us (README)",
    )


def gcs_endpoint(args: argparse.Namespace):
    """The Endpoint of --gcs, or None; a bad one is a UserError."""
    text = getattr(args, "gcs", None)
    return None if text is None else user_endpoint(text, "--gcs")


def user_endpoint(text: str, option: str, check_device: bool = True) -> Endpoint:
    """A connection string the user gave to `option`, parsed (offboard.link.endpoint: its ports
    in range) and, for a serial port, checked to be a device: every endpoint option of every
    command goes through here, so that a bad one is one line (UserError, exit 2) before anything
    connects, not a wait for a heartbeat that cannot come."""
    from offboard.command.errors import UserError
    from offboard.link.endpoint import EndpointError, parse_endpoint, serial_device_problem

    try:
        endpoint = parse_endpoint(text)
    except EndpointError as exc:
        raise UserError(f"{option}: {exc}") from None
    problem = serial_device_problem(endpoint) if check_device else ""
    if problem:
        raise UserError(f"{option}: {problem}")
    return endpoint


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        default=str(DEFAULT_CONFIG),
        metavar="FILE",
        help="TOML file (default: configs/paper.toml)",
    )
    p.add_argument("--preset", metavar="NAME", help="preset of the file (default: its default_preset)")
    add_path_option(p)
    p.add_argument("--log-dir", metavar="DIR", help="where the records go (default: runs/<time>-<preset>/)")
    p.add_argument("--json", metavar="FILE", help="also write the JSON summary here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_no_report(p)
    p.add_argument(
        "--baseline",
        choices=["position"],
        help="fly the same reference with the autopilot's own position controller "
        "(SET_POSITION_TARGET_LOCAL_NED; PX4 OFFBOARD, ArduPilot GUIDED) instead of ours",
    )
    add_law_option(p)


def add_law_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--law",
        choices=["compiled", "python"],
        default="compiled",
        help="compiled (default): the outer law compiled with numba, bit for bit the readable one, compiled or "
        "loaded from its cache before arming (the readable one, with a line, where numba is missing); "
        "python: the readable law of offboard/control itself",
    )


def law_of(args: argparse.Namespace):
    """The --law choice as the runner's Law."""
    from offboard.runner import Law

    return Law(getattr(args, "law", "python"))


def add_path_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--path",
        metavar="FILE",
        help='fly the waypoints of this path file (.csv or .toml; docs/howto/paths.md, "Your own paths") instead '
        'of the config\'s reference: scenario.trajectory = "path", path.file = FILE',
    )


def path_overrides(args: argparse.Namespace) -> dict:
    """The config overrides of --path FILE ({} without it); FILE made absolute here (relative to
    where the command runs, not to the config's directory as path.file is)."""
    if not getattr(args, "path", None):
        return {}
    return {"scenario": {"trajectory": "path"}, "path": {"file": str(Path(args.path).expanduser().resolve())}}


def path_record(cfg: Config) -> dict:
    """For the summary: the path file a flight flew (--path replaces the config's), {} otherwise."""
    from offboard.reference.path import PathReference

    ref = cfg.reference
    if not isinstance(ref, PathReference):
        return {}
    p = cfg.tables["path"]
    return {
        "path": {
            "file": p["file"],
            "waypoints": len(ref.knots_s),
            "timed": ref.timed,
            "at_waypoints": p["at_waypoints"],
            "end_s": ref.end_s,
        }
    }


def baseline_of(args: argparse.Namespace):
    """The --baseline choice as the runner's Baseline."""
    from offboard.runner import Baseline

    return Baseline(args.baseline) if args.baseline else Baseline.NONE


def positive(value, name):
    from offboard.command.errors import UserError

    if value is not None and not value > 0:
        raise UserError(f"{name} must be positive, got {value:g}")
    return value


def link_arguments(args: argparse.Namespace):
    """(the Endpoint of --connect, the --signing-key bytes or None); a bad one is a UserError."""
    from offboard.command.errors import UserError
    from offboard.link.mav import parse_signing_key

    endpoint = user_endpoint(args.connect, "--connect")
    key = None
    if args.signing_key is not None:
        try:
            key = parse_signing_key(args.signing_key)
        except ValueError as exc:
            raise UserError(f"--signing-key: {exc}") from None
    return endpoint, key


def run_fly(args: argparse.Namespace) -> int:
    from offboard.command.errors import UserError
    from offboard.config import loading as config_mod
    from offboard.config.feasibility import check_reference
    from offboard.config.schema import SCHEMA
    from offboard.runner import Pacing, RunnerSettings

    endpoint, key = link_arguments(args)
    gcs = gcs_endpoint(args)
    positive(args.duration, "--duration")
    longest_s = SCHEMA["scenario"]["duration_s"].maximum
    if args.duration is not None and not args.duration <= longest_s:  # as the config's key (NaN too)
        raise UserError(f"--duration must be at most {longest_s:g} s, got {args.duration:g}")
    cfg = config_mod.load(args.config, args.preset, path_overrides(args), barrier_law=not args.baseline)
    pacing = Pacing.LOCKSTEP if args.lockstep else Pacing.REALTIME
    settings = RunnerSettings.from_config(
        cfg,
        rate_hz=args.rate,
        duration_s=args.duration,
        pacing=pacing,
        autopilot=args.autopilot,
        baseline=baseline_of(args),
        law=law_of(args),
    )
    # a real vehicle: the barrier's margin is enforced whatever the config's [scenario] barrier_margin says
    check_reference(cfg, settings.duration_s, settings.rate_hz, barrier_law=not args.baseline, enforce=True)
    result, summary, log_dir = fly(
        cfg, settings, endpoint, key, args.log_dir, args.json, "fly", quiet=args.quiet, gcs=gcs
    )
    report(result, summary, log_dir, settings)
    report_page(summary, log_dir, cfg, "fly", args.report_page)
    if result.exit_code != 0:
        raise UserError(result.reason, result.exit_code)
    records_incomplete(result, summary)
    return 0


def fly(  # noqa: PLR0913 (the one flight of fly, sim and identify: each passes its own options)
    cfg: Config,
    settings: RunnerSettings,
    endpoint: Endpoint,
    key: bytes | None,
    log_dir_arg: str | None,
    json_path: str | None,
    command: str,
    quiet: bool = False,
    extra: dict | None = None,
    extra_fn: Callable[[FlightResult], dict] | None = None,
    producer_factory: ProducerFactory | None = None,
    gcs: Endpoint | None = None,
) -> tuple[FlightResult, dict | None, Path | None]:
    """Fly once and write the records; returns (result, summary, log_dir). extra_fn(result) -> dict
    adds keys to the summary (offboard sim adds the in-process comparison); producer_factory: the
    runner's (offboard identify --connect flies its excitation with it); gcs: forward the flight
    to this ground station (`--gcs`)."""
    from offboard.command.output_paths import os_reason, shown
    from offboard.link.link import Link
    from offboard.records.flight_log import (
        CSV,
        TLOG,
        FlightCsv,
        FlightDisplay,
        default_log_dir,
        write_json,
        write_records,
    )
    from offboard.runner import Outcome, Runner

    created = log_dir_arg is None
    log_dir = Path(log_dir_arg) if log_dir_arg else default_log_dir(cfg.preset)
    root_existed = log_dir.parent.exists()
    check_before_flying(log_dir, json_path, endpoint)
    link = Link(endpoint, signing_key=key, tlog_path=log_dir / TLOG)
    forward = start_gcs_forward(link, gcs)
    display = FlightDisplay(quiet=quiet)
    try:
        runner = Runner(
            cfg, settings, link, display=display, producer_factory=producer_factory, records=FlightCsv(log_dir / CSV)
        )
        result = runner.run()
    finally:
        display.close()
        link.close()
        if forward is not None:
            forward.close()
    if result.outcome is Outcome.NO_CONNECTION and link.connection.counters.received == 0 and created:
        shutil.rmtree(log_dir, ignore_errors=True)  # nothing to keep from a wrong address
        if not root_existed:
            try:
                log_dir.parent.rmdir()
            except OSError:
                pass
        return result, None, None
    more = {**path_record(cfg), **(extra or {})}
    if forward is not None:
        more["gcs"] = gcs_summary(forward)
    if extra_fn is not None:
        more.update(extra_fn(result))
    summary = write_records(result, cfg, settings, log_dir, command, more)
    if json_path:
        try:
            write_json(summary, json_path)
        except OSError as exc:  # a full disk: stderr says so, the exit code too (records_incomplete)
            reason = os_reason(exc)
            print(f"offboard {command}: --json {shown(json_path)} not written: {reason}", file=sys.stderr)
            summary["not_written"].append({"file": str(json_path), "reason": reason})
    return result, summary, log_dir


def records_incomplete(result: FlightResult, summary: dict | None, command: str = "fly") -> None:
    """After a flight that went as planned (exit 0) and was reported: a UserError with exit
    WRITE_FAILED (7) when a record was lost (a full disk: a log stopped, summary.json, the plots or
    --json not written), naming each; a flight that failed keeps its own code."""
    if result.exit_code == 0:
        records_outputs(summary).check("flown as planned", "records incomplete")


def records_outputs(summary: dict | None):
    """An offboard.command.output_paths.Outputs holding the flight's lost records (see records_incomplete)."""
    from offboard.command.output_paths import Outputs
    from offboard.records.flight_log import records_lost

    outputs = Outputs()
    for file, reason in records_lost(summary):
        outputs.lost("", file, reason)
    return outputs


def start_gcs_forward(link, gcs: Endpoint | None):
    """The forward to `gcs` started and attached to the link (None without one)."""
    if gcs is None:
        return None
    from offboard.link.gcs_forward import GcsForward

    forward = GcsForward(gcs).start()
    link.forward_to(forward)
    return forward


def gcs_summary(forward) -> dict:
    """summary.json's `gcs`: where it went, how many messages each way, what was refused."""
    c = forward.counters
    return {
        "url": forward.endpoint.text,
        "to_gcs": c["to_gcs"],
        "dropped": c["dropped_queue_full"] + c["dropped_slow_gcs"],
        "dropped_from_gcs": c["dropped_from_gcs"],
        "from_gcs": c["from_gcs"],
        "to_vehicle": c["to_vehicle"],
        "refused": {k.removeprefix("refused:"): v for k, v in sorted(c.items()) if k.startswith("refused:")},
        "open_failed": c["open_failed"],
        "errors": c["gcs_error"],
    }


def check_before_flying(log_dir: Path, json_path: str | None, endpoint: Endpoint | None = None) -> None:
    """Refuse (UserError, exit 2) before connecting, let alone arming, what would fail after the
    flight or lose its records: a serial endpoint that is no device, a --json that is a directory
    or cannot be written, a log directory that is a file, cannot be made or is not writable (a
    read-only file system; offboard.command.output_paths). Creates the log directory (as the flight would)."""
    from offboard.command.errors import UserError
    from offboard.command.output_paths import check_output_dir, check_output_file
    from offboard.link.endpoint import serial_device_problem

    problem = serial_device_problem(endpoint) if endpoint is not None else ""
    if problem:
        raise UserError(f"--connect: {problem}")
    check_output_file(json_path, "--json")
    check_output_dir(log_dir, "--log-dir", create=True)


def report_page(summary: dict | None, log_dir: Path | None, cfg: Config, command: str, enabled: bool = True) -> None:
    """report.html in the log directory (`offboard report`), its path on stdout. It never changes
    the flight's outcome: a page that cannot be made (a full disk, bokeh missing) is one line on
    stderr, and the flight's exit code stays."""
    if not enabled or summary is None or log_dir is None or not (log_dir / "flight.csv").is_file():
        return
    from offboard_cli.report import page_at_end

    page_at_end(log_dir, command, cfg)  # cheap: flight.csv and summary.json only


def report(
    result: FlightResult,
    summary: dict | None,
    log_dir: Path | None,
    settings: RunnerSettings,
    reference: dict | None = None,
) -> None:
    """The flight's metrics and where its records are, on stdout."""
    from offboard.records.flight_log import format_metrics, format_timing, format_truth

    if summary is None:
        return
    out = sys.stdout
    print(
        f"flight: {result.outcome.value} ({result.reason}), {result.autopilot or 'no autopilot'}, "
        + (f"the autopilot's own controller (--baseline {summary['baseline']}), " if summary.get("baseline") else "")
        + f"{settings.pacing.value}, {result.wall_time_s:.1f} s wall",
        file=out,
    )
    print(format_metrics(summary["metrics"], reference), file=out)
    if summary.get("truth"):
        print(format_truth(summary["truth"]), file=out)
    print(format_timing(summary["timing"], settings.pacing.value), file=out)
    if summary.get("failsafe"):
        f = summary["failsafe"]
        print(
            f"failsafe: {f['fault']} during {f['phase']}: {f['detail']} -> {f['action']} "
            f"({1e3 * f['latency_s']:.1f} ms after detection)",
            file=out,
        )
    files = summary["files"]
    print(f"logs:  {log_dir}/ (flight.tlog, flight.csv, summary.json)", file=out)
    if files.get("plots"):
        print(f"plots: {Path(files['plots'][0]).parent}/ ({len(files['plots'])} figures)", file=out)
