"""`python -m sim --personality px4 ...`: the same as `offboard vehicle ...`."""

import argparse
import sys


def main(argv=None) -> int:
    from sim.parent_death import die_with_parent

    die_with_parent()  # started by `offboard sim` (sim.vehicle_process): we end when it does
    from offboard.command.errors import run_guarded
    from sim import cli

    parser = argparse.ArgumentParser(prog="python -m sim", description="Serve the simulated vehicle over MAVLink 2.")
    cli.add_arguments(parser)
    args = parser.parse_args(argv)
    return run_guarded("python -m sim", cli.run, args)


if __name__ == "__main__":
    sys.exit(main())
