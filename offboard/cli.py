"""`offboard` command line: one console script, one subcommand per job.

Each subcommand lives in its own module exposing `register(subparsers)`, which adds its parser and
sets `func` to a callable taking the parsed arguments and returning the exit code. Expected
failures (bad config, unreachable endpoint, refused arming) end with one line on stderr and a
non-zero code, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from offboard import __version__

# module path of each subcommand, in the order --help lists them
SUBCOMMANDS = (
    "offboard.commands.sim_job",  # offboard sim: the loopback main job
    "offboard.commands.fly",  # offboard fly: fly a real or simulated autopilot
    "offboard.commands.compare",  # offboard compare: the in-process Table 2 study
    "sim.cli",  # offboard vehicle: serve the simulated vehicle
)


class UserError(Exception):
    """An expected failure: printed as one line, exit code `code`."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="offboard",
        description="Adaptive position-constrained quadrotor tracking controller over MAVLink "
        "(PX4 / ArduPilot), with a simulated vehicle.",
    )
    parser.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue  # a subcommand not built yet in this checkout
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_guarded(f"offboard {args.command}", args.func, args)


def run_guarded(prog: str, func, args) -> int:
    """func(args) with expected failures turned into one line on stderr and an exit code."""
    from offboard.config import ConfigError

    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except ConfigError as exc:
        print(f"{prog}: config error: {exc}", file=sys.stderr)
        return 2
    except UserError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return exc.code


if __name__ == "__main__":
    sys.exit(main())
