"""Numeric command-line options with their ranges, declared where each option is added.

`add_ranged(parser, "--speed-up", lo=0.01, hi=100.0, unit="x real time", ...)` adds the option
(argparse parses the number) and records its range on the parser; a value outside it (not finite
included) is refused with one line, exit 2, before the command runs: offboard.command.errors.run_guarded
asks `range_problem(args)` first, for `offboard ...` and `python -m sim ...` alike.
As the config's keys have offboard.config.schema.RANGES, every numeric option has a range: a value no
vehicle, link or machine can have (a 1e-9 speed-up, a boot of 1e12 s, 100 000 workers) is bad
input, not a run that hangs or exhausts the machine. `off`: one value outside the range that
means "none" (--status-interval 0).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

RANGES_DEST = "_option_ranges"  # the parsed namespace's attribute holding its parser's ranges


@dataclass(frozen=True)
class OptionRange:
    option: str  # as the user types it, e.g. --speed-up
    dest: str  # the namespace attribute
    lo: float  # inclusive
    hi: float  # inclusive
    unit: str = ""
    off: float | None = None  # a value outside [lo, hi] that means "none" (e.g. 0), or None

    def problem(self, value) -> str:
        """Why `value` is not allowed ("" when it is); a list (nargs) is checked entry by entry."""
        for v in value if isinstance(value, (list, tuple)) else (value,):
            if self.off is not None and v == self.off:
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and self.lo <= v <= self.hi):
                return f"{self.option} must be {self.describe()}, got {v}"
        return ""

    def describe(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        span = f"{self.lo:g}..{self.hi:g}{unit}"
        return span if self.off is None else f"{self.off:g} (none) or {span}"


def add_ranged(
    p,
    *flags: str,
    lo: float,
    hi: float,
    unit: str = "",
    off: float | None = None,
    type=float,
    **kw,
) -> argparse.Action:
    """p.add_argument(*flags, type=type, **kw) with the range [lo, hi] (and `off`) recorded on `p`
    (a parser or an argument group) and said in the option's help."""
    rng_help = f" [{OptionRange('', '', lo, hi, unit, off).describe()}]"
    if "help" in kw and kw["help"] is not argparse.SUPPRESS:
        kw["help"] = kw["help"] + rng_help
    action = p.add_argument(*flags, type=type, **kw)
    option = max(action.option_strings, key=len)
    ranges = tuple(p.get_default(RANGES_DEST) or ())
    p.set_defaults(**{RANGES_DEST: (*ranges, OptionRange(option, action.dest, lo, hi, unit, off))})
    return action


def range_problem(args: argparse.Namespace) -> str:
    """Why the parsed options cannot run ("" when they can): the first ranged option given (not
    None) outside its range."""
    for rng in getattr(args, RANGES_DEST, None) or ():
        value = getattr(args, rng.dest, None)
        problem = "" if value is None else rng.problem(value)
        if problem:
            return problem
    return ""
