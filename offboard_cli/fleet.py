"""`offboard fleet`: fly several vehicles at once, each in its own runner (a thread each), with the
separation barrier between them (offboard.fleet, offboard.control.separation, offboard.runner.fleet).

    offboard fleet --connect URL1 --connect URL2 [...]        one connection string per vehicle
    offboard fleet --vehicles N --base-connect URL             the SITL conventions: PX4 instance i
        on UDP port + i (udpin:0.0.0.0:14540 -> 14540, 14541, ...), ArduPilot instance i on TCP
        port + 10 i (tcp:127.0.0.1:5760 -> 5760, 5770, ...)

One config moved by its [fleet] offsets (configs/fleet.toml), or one --config per vehicle. Every
vehicle's failsafes are the single vehicle's; a fault on any one (a failsafe, a refusal, a lost
link, our own error) makes the others hold (Fault.FLEET). Records: per vehicle in
LOG_DIR/vehicle-<i>/ (flight.tlog, flight.csv, summary.json, plots), and for the fleet
LOG_DIR/fleet.csv, separation.csv, fleet.json and fleet.png. Exit code: 0 when every vehicle
flew its scenario, else the first failing vehicle's (130 / 143 on SIGINT / SIGTERM); 7 when every
vehicle flew but a record could not be written (a full disk: each named on stderr).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from offboard.command.output_paths import Outputs, check_output_dir, check_output_file
from offboard.config.default_path import DEFAULT_CONFIG
from offboard_cli.fly import add_law_option, check_before_flying, law_of, positive, records_outputs, user_endpoint
from offboard_cli.report import add_no_report, page_at_end

if TYPE_CHECKING:
    from offboard.config.types import Config
    from offboard.fleet.formation import FleetBoard
    from offboard.link.endpoint import Endpoint
    from offboard.runner import FlightResult, RunnerSettings

UDP_STEP, TCP_STEP = 1, 10  # PX4 SITL: 14540 + i; ArduPilot SITL: 5760 + 10 i


def register(sub) -> None:
    p = sub.add_parser(
        "fleet",
        help="fly several vehicles at once, keeping a minimum distance between them",
        description="Fly N PX4 / ArduPilot vehicles at once, each its own reference and bounds (a "
        "formation offset each, or one config each), with a separation barrier between them.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="SITL conventions (--base-connect): PX4 instance i on UDP port + i (14540 + i; the "
        "vehicle side 14580 + i), ArduPilot instance i on TCP port + 10 i (5760 + 10 i).",
    )
    p.add_argument("--connect", action="append", metavar="URL", help="one vehicle's connection string (repeat)")
    p.add_argument("--vehicles", type=int, metavar="N", help="with --base-connect: N vehicles by the SITL ports")
    p.add_argument("--base-connect", metavar="URL", help="instance 0's connection string (see below)")
    p.add_argument(
        "--config",
        action="append",
        metavar="FILE",
        help="one config for all (moved by its [fleet] offsets), or one per vehicle (repeat); "
        "default configs/fleet.toml",
    )
    p.add_argument("--preset", metavar="NAME", help="preset of the config(s)")
    p.add_argument("--autopilot", choices=["auto", "px4", "ardupilot"], default="auto")
    p.add_argument("--rate", type=float, metavar="HZ", help="setpoint rate, 50..250 Hz")
    p.add_argument("--duration", type=float, metavar="S", help="scenario length, s (default: the config's)")
    p.add_argument("--lockstep", action="store_true", help="simulated vehicles run with --lockstep")
    add_law_option(p)
    add_record_arguments(p)
    p.set_defaults(func=run_fleet)


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log-dir", metavar="DIR", help="where the records go (default: runs/<time>-fleet/)")
    p.add_argument("--json", metavar="FILE", help="also write the fleet's summary here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--vehicle-plots", action="store_true", help="also each vehicle's own figures (vehicle-<i>/plots/)")
    add_no_report(p)


def sitl_endpoints(base: str, n: int) -> list[Endpoint]:
    """Instance i's endpoint by the SITL conventions from instance 0's (UserError if it has none)."""
    from dataclasses import replace

    from offboard.command.errors import UserError
    from offboard.link.endpoint import Transport

    ep = user_endpoint(base, "--base-connect", check_device=False)  # a serial one is refused below
    if ep.transport is Transport.SERIAL:
        raise UserError("--base-connect: a serial port has no instance numbering; give --connect per vehicle")
    step = UDP_STEP if ep.transport.value.startswith("udp") else TCP_STEP
    if ep.port + step * (n - 1) > 65535:
        raise UserError(f"--base-connect: port {ep.port} + {step} x {n - 1} is beyond 65535")
    scheme = base.split(":", 1)[0]
    return [replace(ep, port=ep.port + step * i, text=f"{scheme}:{ep.host}:{ep.port + step * i}") for i in range(n)]


def endpoints_of(args: argparse.Namespace) -> list[Endpoint]:
    from offboard.command.errors import UserError
    from offboard.fleet.formation import MAX_VEHICLES

    if args.connect and (args.base_connect or args.vehicles):
        raise UserError("give --connect per vehicle, or --vehicles N with --base-connect, not both")
    count = len(args.connect) if args.connect else args.vehicles
    if count is not None and not 2 <= count <= MAX_VEHICLES:  # before a port or a pair is looked at
        raise UserError(f"a fleet has 2 to {MAX_VEHICLES} vehicles, got {count}")
    if args.connect:
        endpoints = [user_endpoint(url, "--connect") for url in args.connect]
    elif args.vehicles is None or args.base_connect is None:
        raise UserError("give --connect URL per vehicle, or --vehicles N and --base-connect URL")
    else:
        endpoints = sitl_endpoints(args.base_connect, args.vehicles)
    refuse_shared_endpoints(endpoints)
    return endpoints


def _wildcard(host: str) -> bool:
    return host in ("", "0.0.0.0")


def _same_place(a: Endpoint, b: Endpoint) -> bool:
    """Whether two vehicles' endpoints are one place: the same serial device; the same socket
    listened on (the same UDP or TCP port on the same address, or on all of them); the same
    peer connected or sent to."""
    from offboard.link.endpoint import Transport

    if Transport.SERIAL in (a.transport, b.transport):
        return a.transport is b.transport and a.device_path == b.device_path
    listening = (Transport.UDP_IN, Transport.TCP_IN)
    if a.transport in listening and b.transport in listening:
        same_kind = (a.transport is Transport.UDP_IN) == (b.transport is Transport.UDP_IN)
        return same_kind and a.port == b.port and (a.host == b.host or _wildcard(a.host) or _wildcard(b.host))
    return a.transport is b.transport and (a.host, a.port) == (b.host, b.port)


def refuse_shared_endpoints(endpoints: list[Endpoint]) -> None:
    """One vehicle per endpoint: two vehicles on one endpoint would share one link (two runners
    on one socket, or a second bind that fails), which showed only as "no heartbeat" after the
    connect timeout. The vehicles' system ids are not known before their heartbeats (each link is
    its own, so equal ids do not collide)."""
    from offboard.command.errors import UserError

    for j, b in enumerate(endpoints):
        for i, a in enumerate(endpoints[:j]):
            if _same_place(a, b):
                raise UserError(
                    f"vehicles {i} and {j} have the same endpoint ({a.text or a} and {b.text or b}): one per vehicle"
                )


def fleet_configs_of(args: argparse.Namespace, n: int) -> list[Config]:
    from offboard.config import loading as config_mod
    from offboard.fleet.formation import fleet_configs

    paths = args.config or [str(DEFAULT_CONFIG.parent / "fleet.toml")]
    return fleet_configs([config_mod.load(p, args.preset) for p in paths], n)


def run_fleet(args: argparse.Namespace) -> int:
    from offboard.command.errors import UserError
    from offboard.runner import Pacing

    endpoints = endpoints_of(args)
    positive(args.duration, "--duration")
    configs = fleet_configs_of(args, len(endpoints))
    pacing = Pacing.LOCKSTEP if args.lockstep else Pacing.REALTIME
    settings = settings_of(configs, pacing, args.rate, args.duration, args.autopilot, law_of(args))
    flown = fly_fleet(
        configs, settings, endpoints, args.log_dir, args.json, "fleet", args.quiet, vehicle_plots=args.vehicle_plots
    )
    report_fleet(flown)
    fleet_page(flown, configs, "fleet", args.report_page)
    if flown.exit_code != 0:
        raise UserError(flown.reason, flown.exit_code)
    flown.outputs.check("flown as planned", "records incomplete")
    return 0


def fleet_page(flown: Flown, configs: list[Config], command: str, enabled: bool = True) -> None:
    """report.html in the fleet's log directory (offboard report), after the printed report;
    flight.csv, summary.json and the fleet's files only (no tlog read); never changes the exit code."""
    if (flown.log_dir / "fleet.json").is_file():
        page_at_end(flown.log_dir, command, configs, enabled)


def settings_of(configs, pacing, rate_hz=None, duration_s=None, autopilot="auto", law=None) -> list[RunnerSettings]:
    """Each vehicle's runner settings (each one's reference checked against its own bounds; on the
    ground vehicle i stands at its formation offset's place, offboard.fleet.formation.takeoff_place); law:
    the runner's Law (the separation law itself is not compiled: --law compiled compiles a
    vehicle's [compensation] or [latency] aware loop)."""
    from offboard.fleet.formation import takeoff_place
    from offboard.runner import Law, RunnerSettings

    return [
        RunnerSettings.from_config(
            c,
            rate_hz=rate_hz,
            duration_s=duration_s,
            pacing=pacing,
            autopilot=autopilot,
            takeoff_place_enu_m=takeoff_place(c, i),
            law=law or Law.PYTHON,
        )
        for i, c in enumerate(configs)
    ]


@dataclass
class Flown:
    """The fleet's flight: each vehicle's result, the summary, where the records are, the exit
    code and its reason (the first failing vehicle's)."""

    results: list[FlightResult | None]
    summary: dict[str, Any]
    log_dir: Path
    exit_code: int = 0
    reason: str = "every vehicle flew its scenario"
    errors: list[str] = field(default_factory=list)
    outputs: Outputs = field(default_factory=Outputs)  # the records that could not be written


def fly_fleet(
    configs: list[Config],
    settings: list[RunnerSettings],
    endpoints: list[Endpoint],
    log_dir_arg: str | None,
    json_path: str | None,
    command: str,
    quiet: bool = False,
    extra: dict | None = None,
    vehicle_plots: bool = False,
) -> Flown:
    """Fly every vehicle in its own thread and write the records (per vehicle and combined; each
    vehicle's own figures too with vehicle_plots, about 4 s a vehicle)."""
    from offboard.fleet.formation import FleetBoard, separation_params
    from offboard.records.flight_log import default_log_dir
    from offboard.runner import Pacing

    log_dir = Path(log_dir_arg) if log_dir_arg else default_log_dir("fleet")
    check_output_file(json_path, "--json")
    check_output_dir(log_dir, "--log-dir")  # named as given (then each vehicle's, made)
    for i, ep in enumerate(endpoints):
        check_before_flying(log_dir / f"vehicle-{i}", json_path if i == 0 else None, ep)
    board = FleetBoard(len(configs), lockstep=settings[0].pacing is Pacing.LOCKSTEP)
    sep = separation_params(configs[0], settings[0].telemetry_max_age_s)
    results: list[FlightResult | None] = [None] * len(configs)
    errors: list[str] = []
    threads = [
        threading.Thread(
            target=_fly_one,
            args=(i, configs[i], settings[i], endpoints[i], log_dir, board, sep, results, errors, quiet),
            name=f"vehicle-{i}",
            daemon=True,
        )
        for i in range(len(configs))
    ]
    signal_name = _run_threads(threads, board)
    flown = _records(configs, settings, results, board, sep.min_separation_m, log_dir, command, extra, vehicle_plots)
    flown.errors = errors
    _outcome(flown, signal_name)
    flown.summary.update(exit_code=flown.exit_code, reason=flown.reason, errors=errors)
    _write_json(flown, log_dir / "fleet.json", json_path)
    return flown


def _fly_one(i, cfg, settings, endpoint, log_dir, board: FleetBoard, sep, results, errors, quiet) -> None:
    """Vehicle i's flight in its thread; any failure halts the fleet; the vehicle stops on the board."""
    from offboard.link.link import Link
    from offboard.records.flight_log import CSV, TLOG, FlightCsv
    from offboard.runner import Outcome, Runner
    from offboard.runner.fleet import FleetDisplay, fleet_producer

    vdir = log_dir / f"vehicle-{i}"
    try:
        link = Link(endpoint, tlog_path=vdir / TLOG)
        try:
            runner = Runner(
                cfg,
                settings,
                link,
                display=FleetDisplay(board, i, quiet),
                handle_signals=False,
                producer_factory=fleet_producer(
                    cfg,
                    board,
                    i,
                    sep,
                    1.0 / settings.rate_hz,
                    lambda: link.poll(0.02),
                    settings.takeoff_place_enu_m,
                    lambda: link.telemetry.truth.home,
                    settings.law,
                ),
                records=FlightCsv(vdir / CSV),
                peer_fault=lambda: board.halted,
            )
            result = results[i] = runner.run()
        finally:
            link.close()
        if result.outcome is not Outcome.COMPLETED:
            board.halt(f"vehicle {i}: {result.reason}")
    except Exception as exc:  # the link could not even be made, or a bug: the others hold
        errors.append(f"vehicle {i}: {type(exc).__name__}: {exc}")
        board.halt(f"vehicle {i}: {type(exc).__name__}: {exc}")
    finally:
        board.stop(i)


def _run_threads(threads: list[threading.Thread], board: FleetBoard) -> str | None:
    """Start and join the vehicles' threads; SIGINT / SIGTERM (main thread) halt the fleet, so that
    every vehicle holds. Returns the signal's name, or None."""
    got: list[str] = []

    def on_signal(signum, _frame) -> None:
        name = signal.Signals(signum).name
        got.append(name)
        board.halt(f"{name} received")

    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return got[0] if got else None


def _records(configs, settings, results, board: FleetBoard, d_min_m, log_dir: Path, command, extra, vehicle_plots):
    """Each vehicle's records (as `offboard fly` writes them) and the fleet's combined ones."""
    from offboard.records.fleet_record import (
        FLEET_CSV,
        FLEET_PNG,
        SEPARATION_CSV,
        aligned_min_distance,
        fleet_figure,
        separation_summary,
        write_fleet_csv,
        write_separation_csv,
    )
    from offboard.records.flight_log import metrics_of, write_records

    vehicles, scenario_records = [], []
    outputs = Outputs()  # a full disk: each file not written named, the others still written
    for i, (cfg, s, res) in enumerate(zip(configs, settings, results)):
        if res is None:
            vehicles.append({"vehicle": i, "outcome": None})
            continue
        summary = write_records(res, cfg, s, log_dir / f"vehicle-{i}", command, plots=vehicle_plots)
        outputs.failed += [f"vehicle {i}: {x}" for x in records_outputs(summary).failed]
        _m, _rec, scn = metrics_of(res, cfg)
        scenario_records.append(scn)
        vehicles.append(_vehicle_summary(i, res, summary, scn, cfg, log_dir / f"vehicle-{i}"))
    sep = separation_summary(board.samples, d_min_m)
    sep["aligned_min_m"] = aligned_min_distance(scenario_records)  # the records at equal scenario times
    sep["aligned_min_true_m"] = aligned_min_distance(scenario_records, "_true")  # a simulator's truth
    sep_csv = outputs.attempt(
        "--log-dir", log_dir / SEPARATION_CSV, lambda: write_separation_csv(board.samples, log_dir / SEPARATION_CSV)
    )
    files = {"separation_csv": sep_csv and str(sep_csv)}
    if scenario_records:
        done = [c for c, r in zip(configs, results) if r is not None]
        title = f"{len(configs)} vehicles [{configs[0].preset}] {settings[0].pacing.value}"
        fleet_csv = outputs.attempt(
            "--log-dir", log_dir / FLEET_CSV, lambda: write_fleet_csv(scenario_records, log_dir / FLEET_CSV)
        )
        figure = outputs.attempt(
            "--log-dir",
            log_dir / FLEET_PNG,
            lambda: fleet_figure(
                scenario_records, [c.bounds for c in done], board.samples, d_min_m, log_dir / FLEET_PNG, title
            ),
        )
        files.update(fleet_csv=fleet_csv and str(fleet_csv), figure=figure and str(figure))
    summary = {
        "command": command,
        "vehicles": vehicles,
        "separation": sep,
        "scenario_start_spread_s": _start_spread_s(results),
        "lockstep_waits_timed_out": board.waits,
        "halted": board.halted,
        "ground_check": {"refusal": board.ground_refusal_text, "notes": board.ground_notes},
        "files": files,
        **(extra or {}),
    }
    return Flown(results, summary, log_dir, outputs=outputs)


def _start_spread_s(results: list[FlightResult | None]) -> float | None:
    """How far apart (monotonic clock) the vehicles' flight clocks started: what the formation's
    time offsets are off by (in lockstep the vehicles' own clocks are kept together besides)."""
    starts = []
    for r in results:
        t = [e.t_s for e in r.events if e.kind == "fly" and e.text.startswith("flight started")] if r else []
        if r is not None and t:
            starts.append(r.t0_monotonic_s + t[-1])
    return max(starts) - min(starts) if len(starts) > 1 else None


def _vehicle_summary(i: int, res: FlightResult, summary: dict, scn, cfg: Config, vdir: Path) -> dict:
    """One vehicle's line in fleet.json: outcome, failsafe, its bound violations (true, in the
    scenario rows), its tracking RMS."""
    outside = 0
    if len(scn):
        outside = sum(
            1 for p in zip(scn.column("x"), scn.column("y"), scn.column("z")) if not cfg.bounds.contains(tuple(p))
        )
    return {
        "vehicle": i,
        "outcome": res.outcome.value,
        "reason": res.reason,
        "exit_code": res.exit_code,
        "failsafe": summary.get("failsafe"),
        "bound_violations": outside,
        "scenario_rows": len(scn),
        "rms_position_error_m": (summary.get("metrics") or {}).get("rms_position_error_m"),
        "log_dir": str(vdir),  # (its summary.json may be missing: a full disk)
    }


def _outcome(flown: Flown, signal_name: str | None) -> None:
    """The fleet's exit code and reason: the first failing vehicle's (the one that halted it)."""
    from offboard.runner import Fault, Outcome

    if signal_name is not None:
        flown.exit_code = 143 if signal_name == "SIGTERM" else 130
        flown.reason = f"interrupted ({signal_name}): every vehicle told to hold"
        return
    failed = [r for r in flown.results if r is None or r.outcome is not Outcome.COMPLETED]
    if not failed:
        return
    refusal = flown.summary["ground_check"]["refusal"]
    if refusal is not None:  # every vehicle refused it before arming
        flown.exit_code, flown.reason = 4, f"{refusal}; no vehicle armed"
        return
    first = next((r for r in failed if r is not None and (r.fault is None or r.fault.fault is not Fault.FLEET)), None)
    if first is None:
        flown.exit_code, flown.reason = 6, "; ".join(flown.errors) or "a vehicle did not fly"
        return
    flown.exit_code = first.exit_code
    flown.reason = f"{flown.summary.get('halted') or first.reason}; the other vehicles held"


def _write_json(flown: Flown, path: Path, json_path: str | None) -> None:
    """fleet.json and --json; one that cannot be written is kept in flown.outputs (exit 7)."""
    from offboard.records.flight_log import write_json

    flown.outputs.attempt("--log-dir", path, lambda: write_json(flown.summary, path))
    if json_path:
        flown.outputs.attempt("--json", json_path, lambda: write_json(flown.summary, json_path))


def report_fleet(flown: Flown) -> None:
    out = sys.stdout
    for v in flown.summary["vehicles"]:
        if v.get("outcome") is None:
            print(f"vehicle {v['vehicle']}: did not fly", file=out)
            continue
        rms = v["rms_position_error_m"]
        print(
            f"vehicle {v['vehicle']}: {v['outcome']} ({v['reason']}), bound violations {v['bound_violations']}, "
            f"RMS {1e3 * rms:.1f} mm"
            if rms is not None
            else f"vehicle {v['vehicle']}: {v['outcome']} ({v['reason']})",
            file=out,
        )
    sep = flown.summary["separation"]
    if sep["min_separation_m"] is not None:
        truth = sep.get("aligned_min_true_m")
        print(
            f"separation: min {sep['min_separation_m']:.3f} m (d_min {sep['d_min_m']:g} m), "
            f"{sep['separation_violations']} violations in {sep['samples']} cycles"
            + (f"; true (simulator), at equal scenario times: {truth:.3f} m" if truth is not None else ""),
            file=out,
        )
    print(f"logs:  {flown.log_dir}/ (fleet.csv, separation.csv, fleet.json, fleet.png, vehicle-<i>/)", file=out)
