"""Expected failures and how a command line reports them: one line on stderr and an exit code,
never a traceback (`offboard ...` and `python -m sim ...` share this)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from offboard.command.options import range_problem


class ConfigError(ValueError):
    """A configuration that cannot be flown; the message names the key and the reason (raised by
    the modules of offboard.config; defined here so that a command line can catch it without
    loading the configuration machinery)."""


class UserError(Exception):
    """An expected failure: printed as one line, exit code `code` (2: usage or config)."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def run_guarded(prog: str, func: Callable[[argparse.Namespace], int | None], args: argparse.Namespace) -> int:
    """func(args) with expected failures turned into one line on stderr and an exit code; first
    every ranged option in its range (offboard.command.options)."""
    problem = range_problem(args)
    if problem:
        print(f"{prog}: {problem}", file=sys.stderr)
        return 2
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `offboard ... | head`: the reader left; nothing more to say
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush does not fail
        return 141  # 128 + SIGPIPE, as a shell reports it
    except ConfigError as exc:
        print(f"{prog}: config error: {exc}", file=sys.stderr)
        return 2
    except UserError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return exc.code
