"""The flights of a campaign: each one's seed, drawn values, config and link, all built (and so
validated by offboard.config.loading.load) before anything flies.

Flight i draws from numpy's SeedSequence(seed, spawn_key=(0, i)): its values depend on the
campaign's seed, its index and the --vary list only, so it is the same flight whatever the
chunking, the worker or the other flights. A sweep's gain sets fly the same N flights (common
random numbers: the sets differ by their gains, not by their luck).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from offboard.config.types import Config
from offboard.control.outer_loop import Method
from sim.campaign.keys import CampaignInputError, Vary, check_link, check_unique, set_value
from sim.campaign.limits import MAX_TOTAL_FLIGHTS
from sim.link_impairment import LinkImpairment

MAX_FLIGHTS = 100_000  # per gain set and method
MAX_CONFIGS = 100_000  # flights x gain sets: every flight's Config is built up front, ~8 kB each (_sharing_tables)
FLIGHT_STREAM = 0  # SeedSequence spawn_key[0] of the flights' draws
SWEEP_STREAM = 1  # ... of a random sweep's gain sets


@dataclass(frozen=True)
class CampaignSpec:
    """What `offboard campaign` was asked for (validated by build_flights)."""

    config_path: str
    preset: str | None
    n: int
    seed: int
    varies: tuple[Vary, ...] = ()
    base_set: dict = field(default_factory=dict)  # offboard.config.presets.parse_overrides of --set
    base_link: dict = field(default_factory=dict)  # keys.parse_link of --link
    methods: tuple[Method, ...] = (Method.ADAPTIVE,)
    engine: str = "reference"


@dataclass(frozen=True)
class Flight:
    """One flight of the envelope, for one gain set."""

    index: int
    gain_set: int
    link_seed: int  # the LinkImpairment's seed, drawn for this flight
    drawn: tuple[float, ...]  # one per --vary (a Scale's factor)
    overrides: dict  # what offboard.config.loading.load got on top of the preset (--set, sweep, drawn)
    link: LinkImpairment
    cfg: Config


def flight_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(FLIGHT_STREAM, index)))


def check_sizes(n: int, n_sets: int, n_methods: int) -> None:
    if not 1 <= n <= MAX_FLIGHTS:
        raise CampaignInputError(f"-n {n}: the flight count must be 1 to {MAX_FLIGHTS}")
    if n * n_sets > MAX_CONFIGS:
        raise CampaignInputError(f"{n} flights x {n_sets} gain sets: more than {MAX_CONFIGS} configs to hold")
    if n * n_sets * n_methods > MAX_TOTAL_FLIGHTS:
        raise CampaignInputError(
            f"{n} flights x {n_sets} gain sets x {n_methods} methods = {n * n_sets * n_methods} flights: "
            f"more than {MAX_TOTAL_FLIGHTS}"
        )


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for section, table in over.items():
        out.setdefault(section, {}).update(copy.deepcopy(table))
    return out


def load_gain_set(spec: CampaignSpec, gain_overrides: dict) -> Config:
    """The config of one gain set (the preset, --set, the swept values): checked once up front."""
    try:
        return config_mod.load(spec.config_path, spec.preset, overrides=_merge(spec.base_set, gain_overrides))
    except ConfigError as exc:
        raise ConfigError(f"{exc}" + (f" (gain set {gain_overrides})" if gain_overrides else "")) from None


def build_flights(spec: CampaignSpec, gain_set: int, gain_overrides: dict, gain_link: dict) -> list[Flight]:
    """The N flights of one gain set, each config loaded and each link checked: a drawn value out
    of its range is a ConfigError naming the flight, before anything flies."""
    check_unique(list(spec.varies))
    base = load_gain_set(spec, gain_overrides)
    start = _merge(spec.base_set, gain_overrides)
    link0 = {**spec.base_link, **gain_link}
    flights = []
    for i in range(spec.n):
        rng = flight_rng(spec.seed, i)
        link_seed = int(rng.integers(2**31))
        overrides, link = copy.deepcopy(start), dict(link0)
        drawn = tuple(set_value(overrides, base.tables, link, v, v.dist.draw(rng)) for v in spec.varies)
        where = f"flight {i} (seed {spec.seed}): "
        imp = check_link({**link, "seed": link_seed}, where)
        try:
            cfg = config_mod.load(spec.config_path, spec.preset, overrides=overrides)
        except ConfigError as exc:
            values = ", ".join(f"{v.text}={d!r}" for v, d in zip(spec.varies, drawn))
            raise ConfigError(f"{where}{exc} (drawn: {values})") from None
        flights.append(Flight(i, gain_set, link_seed, drawn, overrides, imp, _sharing_tables(cfg, base)))
    return flights


def _sharing_tables(cfg: Config, base: Config) -> Config:
    """cfg with each of its raw tables that equals the gain set's (most: a --vary sets a few keys)
    being that one object, not a copy: the campaign holds every flight's Config, and the raw
    tables are half of one (~7 of ~15 kB). Nothing changes a Config's tables in place."""
    shared = {k: base.tables[k] if base.tables.get(k) == v else v for k, v in cfg.tables.items()}
    return replace(cfg, tables=shared)
