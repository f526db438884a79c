"""`python -m sim --personality px4 ...`: the same as `offboard vehicle ...`."""

import argparse
import sys


def main(argv=None) -> int:
    from offboard.cli import UserError
    from offboard.config import ConfigError
    from sim import cli

    parser = argparse.ArgumentParser(prog="python -m sim", description="Serve the simulated vehicle over MAVLink 2.")
    cli.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cli.run(args)
    except ConfigError as exc:
        print(f"python -m sim: config error: {exc}", file=sys.stderr)
        return 2
    except UserError as exc:
        print(f"python -m sim: {exc}", file=sys.stderr)
        return exc.code


if __name__ == "__main__":
    sys.exit(main())
