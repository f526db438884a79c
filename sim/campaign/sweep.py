"""`--sweep KEY=GRID ...`: gain sets (a grid: the product of lists and grid:a:b:n axes; random:
--sweep-n sets drawn from distributions), each flown over the same envelope, ranked by an
objective with bound violations and divergences as a hard constraint."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from offboard.config.types import Config
from sim.campaign.distributions import grid_values
from sim.campaign.keys import CampaignInputError, Vary, set_value
from sim.campaign.limits import MAX_GAIN_SETS, OBJECTIVE_TEXT
from sim.campaign.plan import SWEEP_STREAM
from sim.campaign.stats import tails


@dataclass(frozen=True)
class GainSet:
    index: int
    values: tuple[float, ...]  # one per --sweep (a Scale's factor)
    overrides: dict  # config overrides of the set
    link: dict  # link fields of the set


def _grid(sweeps: list[Vary]) -> list[tuple[float, ...]]:
    axes = [grid_values(s.dist) for s in sweeps]
    if any(a is None for a in axes):
        raise AssertionError("not a grid")
    count = math.prod(len(a) for a in axes if a is not None)
    if count > MAX_GAIN_SETS:
        raise CampaignInputError(f"--sweep: a grid of {count} gain sets, more than {MAX_GAIN_SETS}")
    return list(itertools.product(*[a for a in axes if a is not None]))


def gain_sets(sweeps: list[Vary], base: Config, n_random: int, seed: int) -> list[GainSet]:
    """The sets to fly: one empty set without --sweep; the grid when every --sweep is a list or a
    grid; else n_random sets, each value drawn (SeedSequence(seed, spawn_key=(SWEEP_STREAM, j)))."""
    if not sweeps:
        return [GainSet(0, (), {}, {})]
    if all(grid_values(s.dist) is not None for s in sweeps):
        draws = _grid(sweeps)
    else:
        if not 1 <= n_random <= MAX_GAIN_SETS:
            raise CampaignInputError(f"--sweep-n {n_random}: must be 1 to {MAX_GAIN_SETS}")
        draws = []
        for j in range(n_random):
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SWEEP_STREAM, j)))
            draws.append(tuple(s.dist.draw(rng) for s in sweeps))
    sets = []
    for j, values in enumerate(draws):
        overrides: dict = {}
        link: dict = {}
        for s, v in zip(sweeps, values):
            set_value(overrides, base.tables, link, s, float(v))
        sets.append(GainSet(j, tuple(float(v) for v in values), overrides, link))
    return sets


def _p95_rms(m: dict) -> float:
    return _tail(m["rms_m"], "tail95")


def _tail(x: np.ndarray, which: str) -> float:
    v = tails(x)[which]
    return math.inf if v is None else v


_RANKINGS = {
    "p95_rms": _p95_rms,
    "p99_rms": lambda m: _tail(m["rms_m"], "tail99"),
    "max_rms": lambda m: _tail(m["rms_m"], "worst"),
    "p95_sse": lambda m: _tail(m["sse_norm_m"], "tail95"),
}
OBJECTIVES = {name: (text, _RANKINGS[name]) for name, text in OBJECTIVE_TEXT.items()}  # name -> (what, how)


def violations(m: dict) -> int:
    """Flights that crossed (or, diverged, reached) a bound, or diverged: the hard constraint."""
    return int(np.count_nonzero(m["bound_violation"] | m["diverged"]))


def rank(groups: list[dict], objective: str) -> list[dict]:
    """Rows {gain_set, method, values, violations, failsafes, objective} ranked: sets that never
    violate first, then by the objective (smaller is better), then by their violations."""
    _, fn = OBJECTIVES[objective]
    rows = []
    for g in groups:
        m = g["metrics"]
        rows.append(
            {
                "gain_set": g["gain_set"],
                "method": g["method"],
                "values": g["gains"],
                "violations": violations(m),
                "failsafes": int(np.count_nonzero(m["failsafe"])),
                "objective": fn(m),
            }
        )
    rows.sort(key=lambda r: (r["violations"] > 0, r["objective"], r["violations"], r["gain_set"], r["method"]))
    for i, r in enumerate(rows):
        r["rank"] = i + 1
        r["feasible"] = r["violations"] == 0
    return rows
