"""`offboard vehicle` (and `python -m sim`): serve the simulated vehicle until Ctrl-C or SIGTERM.

Defaults match the real SITL so clients need no new habits: PX4 binds UDP 127.0.0.1:14580 and
sends to 127.0.0.1:14540 (and to whoever last sent to it); ArduPilot is a TCP server on
127.0.0.1:5760 with one client at a time. A second link serves a ground station as the SITLs do
(sim.gcs_link; `--gcs-port`, `--no-gcs`): PX4 UDP 127.0.0.1:18570 -> 127.0.0.1:14550, ArduPilot a
TCP server on 127.0.0.1:5763. One line starting `vehicle ready:` is printed and flushed when the
server sockets are open; then a status line every few seconds.
"""

from __future__ import annotations

import argparse
import signal
import sys

from offboard.command.options import add_ranged

# the ranges of the numeric options (offboard.command.options): what a simulated vehicle can be asked for
MIN_SPEED_UP, MAX_SPEED_UP = 0.01, 100.0  # x real time: 1/100 (a 50 s flight in 83 min) to 100 (lockstep is faster)
MAX_BOOT_S = 600.0  # a cold boot: an EKF converges in seconds to a minute
MIN_RESET_S, MAX_RESET_S = 0.001, 3600.0  # an estimator reset after arming / after the boot, s
MAX_RESET_JUMP_M = 100.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "vehicle",
        help="serve the simulated vehicle (a MAVLink autopilot) until Ctrl-C",
        description="Serve the simulated PX4 or ArduPilot vehicle over MAVLink 2.",
    )
    add_arguments(p)
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--personality", choices=["px4", "ardupilot"], required=True)
    p.add_argument("--config", default=None, help="TOML config (default configs/paper.toml)")
    p.add_argument("--preset", default=None, help="preset of the config (default: the file's default)")
    p.add_argument(
        "--spawn",
        choices=["ground", "hover"],
        default="ground",
        help="ground: landed, disarmed at the local origin; hover: the paper's initial state, armed and holding",
    )
    timing = p.add_mutually_exclusive_group()
    timing.add_argument(
        "--lockstep",
        action="store_true",
        help="advance one control period per setpoint received (real time while the client is quiet)",
    )
    add_ranged(
        timing,
        "--speed-up",
        lo=MIN_SPEED_UP,
        hi=MAX_SPEED_UP,
        default=1.0,
        metavar="K",
        help="real time times K (default 1)",
    )
    add_ranged(
        p,
        "--lockstep-idle",
        lo=0.01,
        hi=60.0,
        unit="s",
        default=0.075,
        metavar="S",
        help="with --lockstep: how long the client may be quiet before the vehicle runs in real time "
        "(default 0.075; longer: a slow client's pauses do not let simulated time run on its own)",
    )
    p.add_argument(
        "--signing-key", default=None, metavar="HEX", help="MAVLink 2 signing key, 32 bytes as 64 hex digits"
    )
    p.add_argument(
        "--signing-state",
        default=None,
        metavar="FILE",
        help="keep the signing timestamp in FILE across restarts (replayed frames stay refused)",
    )
    add_ranged(p, "--sysid", lo=1, hi=255, type=int, default=1, help="MAVLink system id (default 1)")
    _clock_arguments(p)
    p.add_argument(
        "--home",
        nargs=2,
        type=float,
        default=None,
        metavar=("LAT_DEG", "LON_DEG"),
        help="home latitude and longitude, deg, instead of the config's [vehicle] home_lat_deg / "
        "home_lon_deg (PX4_HOME_LAT / PX4_HOME_LON of a SITL instance): where a vehicle of a fleet stands",
    )
    p.add_argument("--udp-bind", default=None, metavar="HOST:PORT", help="PX4 default 127.0.0.1:14580")
    p.add_argument("--udp-target", default=None, metavar="HOST:PORT", help="PX4 default 127.0.0.1:14540")
    p.add_argument("--tcp", default=None, metavar="HOST:PORT", help="TCP server (ArduPilot default 127.0.0.1:5760)")
    add_boot_arguments(p)
    add_ranged(
        p,
        "--status-interval",
        lo=0.1,
        hi=3600.0,
        unit="s",
        off=0.0,
        default=5.0,
        metavar="S",
        help="seconds between status lines (0: none)",
    )
    add_gcs_arguments(p)
    add_airframe_argument(p)


def add_airframe_argument(p: argparse.ArgumentParser) -> None:
    """--airframe: what steps the plant and the inner law (sim.airframe.AIRFRAMES)."""
    p.add_argument(
        "--airframe",
        choices=["compiled", "python"],
        default="compiled",
        help="what steps the plant and the inner law: compiled (default; the numba kernel, loaded "
        "from its on-disk cache before the vehicle answers) or python (the readable reference); "
        "the same numbers bit for bit. Without numba: python, said in one line",
    )


def add_boot_arguments(p: argparse.ArgumentParser) -> None:
    """A cold boot and the estimator resets (sim.boot)."""
    add_ranged(
        p,
        "--boot",
        lo=0.0,
        hi=MAX_BOOT_S,
        unit="s",
        default=0.0,
        metavar="S",
        help="a cold boot: the estimate converges from an offset over S s and arming is refused until then (0: off)",
    )
    add_ranged(
        p,
        "--boot-reset-in-flight",
        lo=MIN_RESET_S,
        hi=MAX_RESET_S,
        unit="s",
        default=None,
        metavar="S",
        help="with --boot: an estimator reset S s after arming (the estimate jumps --boot-reset-jump up)",
    )
    add_ranged(
        p,
        "--boot-reset-jump",
        lo=-MAX_RESET_JUMP_M,
        hi=MAX_RESET_JUMP_M,
        unit="m",
        default=1.0,
        metavar="M",
        help="how far up the estimate jumps at --boot-reset-in-flight / --boot-reset-on-ground, m (default 1)",
    )
    p.add_argument(
        "--no-takeoff-reset",
        action="store_true",
        help="PX4: no estimator reset 3 s after lift-off (by default the estimate steps 5 mm and "
        "ODOMETRY.reset_counter counts it, as EKF2 resets after every take-off)",
    )
    add_ranged(
        p,
        "--boot-reset-on-ground",
        lo=MIN_RESET_S,
        hi=MAX_RESET_S,
        unit="s",
        default=None,
        metavar="S",
        help="with --boot: an estimator reset S s after the boot converged (the estimate jumps --boot-reset-jump up)",
    )


def add_gcs_arguments(p: argparse.ArgumentParser) -> None:
    """The second link, for a ground station (sim.gcs_link): on by default, as in the SITLs."""
    g = p.add_argument_group("ground-station link (as the SITLs serve one)")
    add_ranged(
        g,
        "--gcs-port",
        lo=1,
        hi=65535,
        type=int,
        default=None,
        metavar="PORT",
        help="PX4: send the GCS link to UDP 127.0.0.1:PORT (default 14550); ArduPilot: serve it as a "
        "TCP server on 127.0.0.1:PORT (default 5763)",
    )
    g.add_argument(
        "--gcs-bind",
        default=None,
        metavar="HOST:PORT",
        help="PX4: the GCS link's UDP port (default 127.0.0.1:18570)",
    )
    g.add_argument("--no-gcs", action="store_true", help="serve no ground-station link")


def gcs_socket_of(args):
    """The second link's SocketSpec of the arguments, or None (--no-gcs)."""
    from offboard.command.errors import UserError
    from sim.gcs_link import default_spec
    from sim.server_socket import parse_hostport

    port, bind_text = getattr(args, "gcs_port", None), getattr(args, "gcs_bind", None)
    if getattr(args, "no_gcs", False):
        if port is not None or bind_text is not None:
            raise UserError("--no-gcs cannot be given with --gcs-port or --gcs-bind")
        return None
    if bind_text is not None and args.personality != "px4":
        raise UserError("--gcs-bind is for the px4 personality (ArduPilot's GCS link is a TCP server: --gcs-port)")
    try:
        bind = parse_hostport(bind_text) if bind_text is not None else None
    except ValueError as exc:
        raise UserError(f"--gcs-bind: {exc}") from None
    return default_spec(args.personality, port, bind)


def _boot(args):
    from offboard.command.errors import UserError
    from sim.boot import BootParams

    for name, after in (("in-flight", args.boot_reset_in_flight), ("on-ground", args.boot_reset_on_ground)):
        if after is not None and not args.boot > 0:  # its range is checked with the others (offboard.command.options)
            raise UserError(f"--boot-reset-{name} needs --boot")
    if args.boot == 0:
        return None
    # the defaults' shape scaled to S: time constant 3/8 of it, one reset halfway (4 s: 1.5 s, 2 s)
    s = args.boot
    return BootParams(
        converge_s=s,
        tau_s=0.375 * s,
        reset_at_s=(s / 2,),
        reset_after_ready_s=args.boot_reset_on_ground,
        reset_after_arming_s=args.boot_reset_in_flight,
        jump_enu_m=(0.0, 0.0, args.boot_reset_jump),
    )


def options_from_args(args):
    from offboard.command.errors import UserError
    from sim.server_socket import SocketSpec, Transport, parse_hostport
    from sim.vehicle import VehicleOptions

    def hp(text, what, destination=False):
        try:
            return parse_hostport(text, destination)
        except ValueError as exc:
            raise UserError(f"{what}: {exc}") from None

    key = None
    if args.signing_key is not None:
        try:
            key = bytes.fromhex(args.signing_key)
        except ValueError:
            raise UserError("--signing-key must be hexadecimal") from None
        if len(key) != 32:
            raise UserError(f"--signing-key must be 32 bytes (64 hex digits), got {len(key)} bytes")
    signing_state = _signing_state(args.signing_state, key)
    udp = args.udp_bind is not None or args.udp_target is not None
    if args.tcp is not None and udp:
        raise UserError("give either --tcp or --udp-bind/--udp-target, not both")
    if args.tcp is not None or (args.personality == "ardupilot" and not udp):
        spec = SocketSpec(Transport.TCP, hp(args.tcp or "127.0.0.1:5760", "--tcp"))
    else:
        spec = SocketSpec(
            Transport.UDP,
            hp(args.udp_bind or "127.0.0.1:14580", "--udp-bind"),
            hp(args.udp_target or "127.0.0.1:14540", "--udp-target", destination=True),
        )
    return VehicleOptions(
        boot=_boot(args),
        personality=args.personality,
        spawn=args.spawn,
        lockstep=bool(args.lockstep),
        speed_up=1.0 if args.lockstep else float(args.speed_up),
        sysid=args.sysid,
        server_socket=spec,
        signing_key=key,
        signing_state=signing_state,
        status_interval_s=args.status_interval if args.status_interval > 0 else 1e18,
        status_stream=sys.stdout if args.status_interval > 0 else None,
        gcs_socket=gcs_socket_of(args),
        takeoff_reset=not args.no_takeoff_reset,
        clock_offset_s=float(args.clock_offset),
        clock_drift_ppm=float(args.clock_drift),
        airframe=args.airframe,
        lockstep_idle_s=float(args.lockstep_idle),
    )


def _clock_arguments(p) -> None:
    add_ranged(
        p,
        "--clock-offset",
        lo=0.0,
        hi=1e6,
        unit="s",
        default=0.0,
        metavar="S",
        help="the vehicle's clock (timestamps, TIMESYNC) starts at S s instead of 0",
    )
    add_ranged(
        p,
        "--clock-drift",
        lo=-1e5,
        hi=1e5,
        unit="ppm",
        default=0.0,
        metavar="PPM",
        help="and runs PPM parts per million fast (negative: slow)",
    )


def _signing_state(text: str | None, key: bytes | None):
    """The --signing-state path, checked now so that a bad file is one line, not a traceback."""
    from offboard.command.errors import UserError
    from offboard.command.output_paths import check_output_file, shown
    from sim.signing_state import load_timestamp

    if text is None:
        return None
    if key is None:
        raise UserError("--signing-state needs --signing-key")
    path = check_output_file(text, "--signing-state")  # it is rewritten while serving (offboard.command.output_paths)
    assert path is not None
    try:
        load_timestamp(path)
    except ValueError as exc:
        raise UserError(f"--signing-state {shown(path)}: {exc}") from None
    return path


def run(args) -> int:
    from offboard.command.errors import UserError
    from offboard.config import loading as config
    from offboard.config.default_path import DEFAULT_CONFIG
    from sim.vehicle import Vehicle, cannot_fly

    options = options_from_args(args)
    # the vehicle does not fly our barrier law: its margin is the runner's to check
    path = args.config if args.config else DEFAULT_CONFIG
    home = getattr(args, "home", None)
    overrides = {"vehicle": {"home_lat_deg": home[0], "home_lon_deg": home[1]}} if home else None
    cfg = config.load(path, args.preset, overrides, barrier_law=False)
    refusal = cannot_fly(cfg)
    if refusal:
        raise UserError(f"refusing to start: {refusal}")
    vehicle = Vehicle(cfg, options)
    try:
        vehicle.start()
    except OSError as exc:
        raise UserError(f"cannot open {options.server_socket.describe()}: {exc.strerror or exc}") from None
    if vehicle.gcs is not None:  # on stderr, as the notes: stdout's first line stays the ready line
        gcs = vehicle.gcs
        note = f"vehicle: {gcs.describe()}" if gcs.served else f"vehicle: no gcs link: {gcs.error}"
        print(note, file=sys.stderr, flush=True)

    def on_signal(signum, frame):
        vehicle.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for note in (vehicle.rates_note, vehicle.airframe_note):
            if note:
                print(f"vehicle: {note}", file=sys.stderr, flush=True)
        print(vehicle.ready_line(), flush=True)
        vehicle.serve()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        vehicle.close()
    print(f"vehicle: stopped at t={vehicle.sim_time_s:.2f}s", flush=True)
    return 0
