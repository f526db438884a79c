"""`offboard sim --vehicles N`: N simulated vehicles, each its own process on 127.0.0.1, flown
at once by `offboard fleet`'s runners (offboard_cli.fleet.fly_fleet), in lockstep by default.

Ports: the SITL multi-vehicle conventions by default (PX4 instance i binds UDP 14580 + i and
sends to 14540 + i, where its runner listens; ArduPilot instance i is a TCP server on 5760 + 10 i),
so that the commands and ports are those of a real SITL fleet; `--free-ports` picks free ones
(tests, or a machine where those are taken). Every vehicle process is stopped by its PID whatever
happens (an error, a refusal, Ctrl-C). With the default config (configs/paper.toml, which has no
formation) the fleet's configs/fleet.toml is flown instead. `--spawn hover` (default): each in the
air at its formation place (all at the same home); `--spawn ground`: each landed and disarmed at
its formation place, its home lat / lon moved by its offset (`offboard vehicle --home`), as a
real SITL fleet is started.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from offboard.config.default_path import DEFAULT_CONFIG
from sim.vehicle_process import LOOPBACK, SimVehicle

if TYPE_CHECKING:
    from offboard.config.types import Config

PX4_RUNNER_PORT, PX4_VEHICLE_PORT, ARDUPILOT_PORT = 14540, 14580, 5760


def add_fleet_arguments(p: argparse.ArgumentParser) -> None:
    """The fleet's options of `offboard sim` (their own block: other parts add theirs)."""
    g = p.add_argument_group("several vehicles")
    g.add_argument(
        "--vehicles",
        type=int,
        metavar="N",
        help="fly N simulated vehicles at once (offboard fleet; default config configs/fleet.toml)",
    )
    g.add_argument(
        "--free-ports",
        action="store_true",
        help="with --vehicles: free loopback ports instead of the SITL ones (14540 + i / 14580 + i, 5760 + 10 i)",
    )
    g.add_argument("--vehicle-plots", action="store_true", help="with --vehicles: each vehicle's own figures too")


class FleetVehicle(SimVehicle):
    """Simulated vehicle `instance` of a fleet, on the SITL convention's ports (or free ones)."""

    def __init__(self, instance: int, sitl_ports: bool, **kw):
        super().__init__(**kw)
        self.instance = instance
        self.sitl_ports = sitl_ports

    def args(self) -> list[str]:
        a = super().args()  # free ports
        if not self.sitl_ports:
            return a
        i = self.instance
        if self.personality == "px4":
            self.vehicle_port, self.runner_port = PX4_VEHICLE_PORT + i, PX4_RUNNER_PORT + i
            _set(a, "--udp-bind", f"{LOOPBACK}:{self.vehicle_port}")
            _set(a, "--udp-target", f"{LOOPBACK}:{self.runner_port}")
            self.connect = f"udpin:{LOOPBACK}:{self.runner_port}"
        else:
            self.vehicle_port = ARDUPILOT_PORT + 10 * i
            _set(a, "--tcp", f"{LOOPBACK}:{self.vehicle_port}")
            self.connect = f"tcp:{LOOPBACK}:{self.vehicle_port}"
        return a


def home_args(cfg: Config, place_enu_m: tuple[float, float]) -> list[str]:
    """`offboard vehicle --home LAT LON` of a vehicle standing on the ground at its place in the
    fleet frame (x east, y north, m; its formation offset's, offboard.fleet.formation.takeoff_place), from
    the config's [vehicle] home (the fleet frame's origin), so that its HOME_POSITION says where
    it stands."""
    from offboard.conversions.frames import geodetic_from_ned

    v = cfg.tables["vehicle"]
    x, y = place_enu_m
    lat, lon, _alt = geodetic_from_ned((y, x, 0.0), v["home_lat_deg"], v["home_lon_deg"], v["home_alt_m"])
    return ["--home", f"{lat:.9f}", f"{lon:.9f}"]


def _set(args: list[str], flag: str, value: str) -> None:
    args[args.index(flag) + 1] = value


def _start_all(vehicles: list[FleetVehicle], quiet: bool) -> None:
    """Start the vehicle processes at once, from this (the main) thread: a child started from a
    worker thread would die with that thread (sim.parent_death); then wait for each one's `vehicle
    ready:` (they come up together). The first failure as a UserError (2: a config it refused,
    else 3). The caller stops them all by PID."""
    from offboard.command.errors import UserError
    from sim.vehicle_process import VehicleStartError

    for v in vehicles:
        v.launch()
    for v in vehicles:
        try:
            v.wait_ready()
        except VehicleStartError as exc:
            raise UserError(f"vehicle {v.instance}: {exc}", 2 if exc.exit_code == 2 else 3) from None
        if not quiet:
            print(f"offboard sim: vehicle {v.instance}: {v.ready_line} (pid {v.pid})", file=sys.stderr)


def run_sim_fleet(args: argparse.Namespace) -> int:
    from offboard.command.errors import UserError
    from offboard.command.output_paths import check_output_dir, check_output_file
    from offboard.fleet.formation import takeoff_place
    from offboard.link.endpoint import parse_endpoint
    from offboard.records.flight_log import default_log_dir
    from offboard.runner import Pacing
    from offboard_cli.fleet import fleet_configs_of, fleet_page, fly_fleet, report_fleet, settings_of
    from offboard_cli.fly import check_before_flying, law_of

    if args.baseline:
        raise UserError("--vehicles flies our controller with the separation barrier: no --baseline")
    if args.config == str(DEFAULT_CONFIG):
        args.config = str(DEFAULT_CONFIG.parent / "fleet.toml")
    cfg_path, args.config = args.config, [args.config]
    configs = fleet_configs_of(args, args.vehicles)
    settings = settings_of(configs, Pacing.LOCKSTEP if args.lockstep else Pacing.REALTIME, law=law_of(args))
    log_dir = Path(args.log_dir) if args.log_dir else default_log_dir("fleet")
    check_output_file(args.json, "--json")
    check_output_dir(log_dir, "--log-dir")
    for i in range(len(configs)):  # before any vehicle starts (fly_fleet checks again, as it does for fleet)
        check_before_flying(log_dir / f"vehicle-{i}", args.json if i == 0 else None)
    spawn = getattr(args, "spawn", "hover")
    vehicles = [
        FleetVehicle(
            i,
            not args.free_ports,
            personality=args.personality,
            config=cfg_path,
            preset=args.preset,
            spawn=spawn,
            lockstep=args.lockstep,
            log_path=log_dir / f"vehicle-{i}" / "vehicle.log",
            airframe=getattr(args, "airframe", None),
            extra_args=home_args(c, takeoff_place(c, i)) if spawn == "ground" else None,
        )
        for i, c in enumerate(configs)
    ]
    try:
        _start_all(vehicles, args.quiet)
        endpoints = [parse_endpoint(v.connect) for v in vehicles]
        extra = {"sim_vehicles": [{"pid": v.pid, "connect": v.connect, "ready": v.ready_line} for v in vehicles]}
        flown = fly_fleet(
            configs, settings, endpoints, str(log_dir), args.json, "sim", args.quiet, extra, args.vehicle_plots
        )
    finally:
        for v in vehicles:  # every process by its PID, also on failure
            code = v.stop()
            if v.log_error:  # its output was still read (a full disk)
                print(f"offboard sim: vehicle {v.instance}: logging stopped: {v.log_error}", file=sys.stderr)
            if v.ready_line and code not in (0, None, -15):
                print(f"offboard sim: vehicle {v.instance} exited with code {code} (see {v.log_path})", file=sys.stderr)
    report_fleet(flown)
    fleet_page(flown, configs, "sim", args.report_page)
    if flown.exit_code != 0:
        raise UserError(flown.reason, flown.exit_code)
    flown.outputs.check("flown as planned", "records incomplete")
    return 0
