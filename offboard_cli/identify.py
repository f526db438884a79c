"""`offboard identify --from-tlog TLOG | --connect URL`: fit the autopilot's inner loop (attitude
per axis, thrust channel; offboard.identification.fit) to a recorded flight, or to an excitation flight flown
now (offboard.reference.excitation, offboard.runner.excitation: the runner's whole sequence with the scenario
replaced by excitations near hover), print the models, write them as an `[inner_loop]` config
table and plot each fit against the data (the same code for both)."""

from __future__ import annotations

import argparse
from pathlib import Path

from offboard.command.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="fit the autopilot's attitude loop and thrust curve to a recorded flight",
        description="Fit, per axis, a delay plus a first- or second-order lag from the "
        "SET_ATTITUDE_TARGET we sent to the attitude the autopilot reported, and the vertical "
        "acceleration per unit thrust with the hover thrust, from a flight's tlog (the runner's "
        "flight.tlog), or fly an excitation flight first (--connect: take off, hold the config's "
        "initial position with roll, pitch and yaw steps, roll and pitch chirps and thrust steps "
        "on top, land; the config's [identify] table). Prints the models; writes them as an "
        "[inner_loop] TOML table and PNGs.",
        epilog="exit codes (--connect): 0 flown and fitted, 2 usage/config/fit, 3 no connection, "
        "4 refused by the vehicle, 5 failsafe, 6 internal error, 7 fitted but an output or a record could "
        "not be written (a full disk: each named on stderr), 130/143 interrupted",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--from-tlog",
        "--from-log",
        dest="from_tlog",
        metavar="LOG",
        help="a recorded flight: its flight.tlog, the log directory, or the autopilot's own log "
        "(PX4 .ulg, ArduPilot .bin: fitted from its attitude setpoint and attitude)",
    )
    src.add_argument("--connect", metavar="URL", help="fly the excitation on this vehicle (offboard fly's strings)")
    p.add_argument("--out", metavar="FILE.toml", help="write the [inner_loop] table here")
    p.add_argument("--plot", metavar="DIR", help="write one PNG per channel (fit against data)")
    live = p.add_argument_group("the excitation flight (--connect)")
    live.add_argument("--config", metavar="FILE", help="TOML file (default: configs/paper.toml)")
    live.add_argument("--preset", metavar="NAME", help="preset of the file (default: its default_preset)")
    live.add_argument("--log-dir", metavar="DIR", help="where the records go (default: runs/<time>-identify/)")
    live.add_argument(
        "--autopilot", choices=["auto", "px4", "ardupilot"], default="auto", help="which autopilot to expect"
    )
    live.add_argument("--lockstep", action="store_true", help="for a simulated vehicle run with --lockstep")
    live.add_argument("--signing-key", metavar="HEX", help="MAVLink 2 signing key, 64 hex digits")
    live.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run_identify)


def run_identify(args: argparse.Namespace) -> int:
    from offboard.identification.series import LogError, read_autopilot_series, read_tlog
    from offboard.records.autopilot_log import is_autopilot_log  # numpy, pymavlink, pyulog: on demand
    from offboard_cli.identify_common import check_outputs, fit_series, format_fit, write_outputs

    if args.connect is not None:
        from offboard_cli.identify_live import run_live

        return run_live(args)
    for name in ("config", "preset", "log_dir", "signing_key"):
        if getattr(args, name) is not None:
            raise UserError(f"--{name.replace('_', '-')} is for --connect (the excitation flight)")
    if Path(args.from_tlog).is_dir() and (Path(args.from_tlog) / "flight.tlog").is_file():
        args.from_tlog = str(Path(args.from_tlog) / "flight.tlog")
    check_outputs(args)
    try:
        series = (
            read_autopilot_series(args.from_tlog) if is_autopilot_log(args.from_tlog) else read_tlog(args.from_tlog)
        )
    except LogError as exc:
        raise UserError(str(exc)) from None
    try:
        fit = fit_series(series)
    except ValueError as exc:
        raise UserError(f"{args.from_tlog}: cannot fit: {exc}") from None
    lo, hi = series.window_s
    command, position = "SET_ATTITUDE_TARGET", "LOCAL_POSITION_NED"
    if is_autopilot_log(args.from_tlog):
        command, position = series.command_source, series.position_source
    print(
        f"{args.from_tlog}: {series.t_cmd_s.size} {command}, {series.t_att_s.size} "
        f"{series.attitude_source}, {series.t_pos_s.size} {position}; fitted {hi - lo:.1f} s airborne"
    )
    print(format_fit(fit))
    write_outputs(args, series, fit, Path(args.from_tlog))
    return 0
