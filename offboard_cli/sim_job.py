"""`offboard sim`: the main job. Starts the simulated vehicle on 127.0.0.1 as its own process,
flies it with the runner over real MAVLink (UDP for the PX4 personality, TCP for ArduPilot),
stops it by its PID (always: also on an error or Ctrl-C), and prints the Table 2 metrics of the
flight next to the in-process study of the same preset, and where the logs and plots are.

With no options: configs/paper.toml, its default preset (best), PX4, lockstep. The vehicle starts
in the paper's initial state (`--spawn hover`: at the initial position, level, at rest, armed and
holding), so the flight is the paper's scenario and comparable to `offboard compare`; `--spawn
ground` starts it landed and disarmed instead (the runner takes off and transfers first).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from offboard.command.options import add_ranged
from offboard_cli.fly import (
    add_common,
    add_gcs_argument,
    baseline_of,
    check_before_flying,
    fly,
    gcs_endpoint,
    law_of,
    path_overrides,
    records_incomplete,
    report,
    report_page,
)
from offboard_cli.sim_fleet import add_fleet_arguments, run_sim_fleet
from sim.cli import add_airframe_argument

if TYPE_CHECKING:
    from offboard.config.types import Config
    from offboard.runner import FlightResult


def register(sub) -> None:
    p = sub.add_parser(
        "sim",
        help="the main job: fly the simulated vehicle over MAVLink and report Table 2",
        description="Start the simulated vehicle (PX4 or ArduPilot personality) on 127.0.0.1, fly the "
        "config's scenario with the offboard runner over MAVLink, stop the vehicle, and print the "
        "flight's Table 2 metrics next to the in-process study's.",
    )
    add_common(p)
    p.add_argument(
        "--personality",
        choices=["px4", "ardupilot"],
        default="px4",
        help="autopilot the vehicle imitates (default px4)",
    )
    timing = p.add_mutually_exclusive_group()
    timing.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=True,
        help="the vehicle advances one period per setpoint (default; a 50 s flight in seconds)",
    )
    timing.add_argument(
        "--realtime",
        dest="lockstep",
        action="store_false",
        help="the vehicle runs on the wall clock; the runner paces itself at the rate",
    )
    p.add_argument(
        "--spawn",
        choices=["hover", "ground"],
        default="hover",
        help="hover (default): at the initial position, armed and holding; ground: landed and disarmed, "
        "as a SITL starts (with --vehicles: each at its formation place, its own home lat / lon)",
    )
    add_fleet_arguments(p)  # --vehicles N (offboard_cli/sim_fleet.py)
    add_gcs_arguments(p)
    add_airframe_argument(p)
    p.set_defaults(func=run_sim)


def add_gcs_arguments(p: argparse.ArgumentParser) -> None:
    """A ground station watching: the runner's forward (--gcs) and the vehicle's own second link."""
    add_gcs_argument(p)
    add_ranged(
        p,
        "--vehicle-gcs-port",
        lo=0,
        hi=65535,
        type=int,
        metavar="PORT",
        help="the vehicle also serves a ground-station link, as the SITLs do: PX4 sends it to UDP "
        "127.0.0.1:PORT (QGroundControl: 14550), ArduPilot serves it on TCP 127.0.0.1:PORT (5763); 0: a free port",
    )


def vehicle_gcs_port(args: argparse.Namespace) -> int | None:
    return args.vehicle_gcs_port  # in 0..65535 (its range, offboard.command.options)


def run_sim(args: argparse.Namespace) -> int:
    from offboard.command.errors import UserError
    from offboard.config import loading as config_mod
    from offboard.link.endpoint import parse_endpoint
    from offboard.records.flight_log import default_log_dir
    from offboard.runner import Outcome, Pacing, RunnerSettings
    from sim.vehicle_process import SimVehicle, VehicleStartError

    if args.vehicles is not None:  # several vehicles: offboard_cli/sim_fleet.py
        return run_sim_fleet(args)
    gcs, gcs_port = gcs_endpoint(args), vehicle_gcs_port(args)
    cfg = config_mod.load(args.config, args.preset, path_overrides(args), barrier_law=not args.baseline)
    if cfg.margin_warning:  # [scenario] barrier_margin = "report": flown to show what happens
        print(f"offboard sim: warning: the barrier's margin does not hold: {cfg.margin_warning}", file=sys.stderr)
    pacing = Pacing.LOCKSTEP if args.lockstep else Pacing.REALTIME
    settings = RunnerSettings.from_config(cfg, pacing=pacing, baseline=baseline_of(args), law=law_of(args))
    if args.log_dir is None:
        args.log_dir = str(default_log_dir(cfg.preset))
    check_before_flying(Path(args.log_dir), args.json)  # before the vehicle starts
    vehicle = SimVehicle(
        args.personality,
        cfg.path,
        args.preset,  # the user's choice (None: the file's default; a file without presets has no "base" preset)
        spawn=args.spawn,
        lockstep=args.lockstep,
        log_path=f"{args.log_dir}/vehicle.log",
        gcs_port=gcs_port,
        airframe=args.airframe,
    )
    try:
        try:
            vehicle.start()
        except VehicleStartError as exc:  # a config the vehicle refuses is the user's (2), else no vehicle (3)
            raise UserError(str(exc), 2 if exc.exit_code == 2 else 3) from None
        say_ready(vehicle, args.quiet)
        endpoint = parse_endpoint(vehicle.connect)
        extra = {
            "vehicle": {
                "personality": args.personality,
                "pid": vehicle.pid,
                "ready": vehicle.ready_line,
                "connect": vehicle.connect,
                "gcs_connect": vehicle.gcs_connect or None,
            }
        }
        reference = {}

        def compare(result):
            if result.outcome is Outcome.INTERRUPTED or args.baseline:
                return {}  # the in-process study flies our controller: no reference for a baseline
            reference.update(in_process(cfg, result))
            return reference

        result, summary, log_dir = fly(
            cfg,
            settings,
            endpoint,
            None,
            args.log_dir,
            args.json,
            "sim",
            quiet=args.quiet,
            extra=extra,
            extra_fn=compare,
            gcs=gcs,
        )
    finally:
        code = vehicle.stop()
        if vehicle.log_error:  # its output was still read (a full disk): the flight went on
            print(f"offboard sim: logging stopped: {vehicle.log_error} (the vehicle's log)", file=sys.stderr)
        if vehicle.ready_line and code not in (0, None, -15):  # (a refusal to start is reported above)
            print(f"offboard sim: the vehicle exited with code {code} (see {vehicle.log_path})", file=sys.stderr)
    report(result, summary, log_dir, settings, reference.get("in_process"))
    report_page(summary, log_dir, cfg, "sim", args.report_page)
    if result.exit_code != 0:
        raise UserError(result.reason, result.exit_code)
    records_incomplete(result, summary)
    return 0


def say_ready(vehicle, quiet: bool) -> None:
    """The vehicle's ready line and its ground-station link (unless quiet), and its note when it
    flies the Python airframe for want of numba (always: the same flight, slower)."""
    if vehicle.airframe_note:
        print(f"offboard sim: {vehicle.airframe_note}", file=sys.stderr)
    if not quiet:
        print(f"offboard sim: {vehicle.ready_line} (pid {vehicle.pid})", file=sys.stderr)
        if vehicle.gcs_connect:
            print(f"offboard sim: the vehicle's ground-station link: {vehicle.gcs_connect}", file=sys.stderr)


def in_process(cfg: Config, result: FlightResult) -> dict:
    """The in-process study of the same preset (Method 1) and the per-axis differences."""
    from offboard.control.outer_loop import Method
    from offboard.records.flight_log import metrics_of
    from offboard.records.metrics import table2
    from sim.closed_loop import run

    res = run(cfg, Method.ADAPTIVE)
    ref = table2(res.record, cfg.bounds, diverged=res.diverged, corridor=cfg.corridor)
    flight, _rec, _scn = metrics_of(result, cfg)
    diff: dict[str, Any] | None = None
    if flight is not None:
        diff = {}
        for key in ("steady_state_error_m", "max_abs_position_m"):
            a, b = flight[key], ref[key]
            diff[key] = [None if (x is None or y is None) else x - y for x, y in zip(a, b)]
        for key in ("rms_position_error_m", "steady_state_yaw_error_rad", "settling_time_s"):
            a, b = flight[key], ref[key]
            diff[key] = None if (a is None or b is None) else a - b
    return {"in_process": ref, "difference": diff}
