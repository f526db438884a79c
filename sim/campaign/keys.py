"""Which value a `--vary` (or `--sweep`) sets: a config key `SECTION.KEY`, a vector's element
`SECTION.KEY[i]`, or a link impairment's field `link.FIELD` (sim.link_impairment.LinkImpairment).

Config values are checked later by offboard.config.loading.load (range, bounds, the barrier's margin);
here only that the key exists and is a number (or a vector of numbers).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields

from offboard.config.schema import SCHEMA
from sim.campaign.distributions import Distribution, DistributionError, Scale, parse_distribution
from sim.link_impairment import LinkImpairment, checked

LINK = "link"
LINK_FIELDS = tuple(f.name for f in fields(LinkImpairment) if f.name != "seed")  # the seed is drawn per flight


class CampaignInputError(ValueError):
    """A --vary / --sweep / --link key or value that names nothing or cannot be set."""


_KEY = re.compile(r"^([a-z_]+)\.([a-z0-9_]+)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class VaryKey:
    section: str
    name: str
    index: int | None = None

    @property
    def text(self) -> str:
        return f"{self.section}.{self.name}" + ("" if self.index is None else f"[{self.index}]")

    @property
    def is_link(self) -> bool:
        return self.section == LINK


def parse_key(text: str) -> VaryKey:
    m = _KEY.match(text.strip())
    if not m:
        raise CampaignInputError(f"{text!r}: expected SECTION.KEY, SECTION.KEY[i] or link.FIELD")
    section, name, index = m.group(1), m.group(2), None if m.group(3) is None else int(m.group(3))
    if section == LINK:
        if name not in LINK_FIELDS:
            raise CampaignInputError(f"{text!r}: unknown link field (known: {', '.join(LINK_FIELDS)})")
        if index is not None:
            raise CampaignInputError(f"{text!r}: a link field is a number, not a vector")
        return VaryKey(section, name)
    if section not in SCHEMA:
        raise CampaignInputError(f"{text!r}: unknown section (known: {', '.join([*SCHEMA, LINK])})")
    if name not in SCHEMA[section]:
        raise CampaignInputError(f"{text!r}: unknown key (known in [{section}]: {', '.join(SCHEMA[section])})")
    kind = SCHEMA[section][name].kind
    if kind not in ("float", "vec3", "int"):
        raise CampaignInputError(f"{text!r}: a {kind} key cannot be drawn (only numbers and vectors)")
    if index is not None and (kind != "vec3" or index > 2):
        raise CampaignInputError(f"{text!r}: [i] is for a vector's element, i in 0..2")
    return VaryKey(section, name, index)


@dataclass(frozen=True)
class Vary:
    key: VaryKey
    dist: Distribution
    dist_text: str = ""  # as given

    @property
    def text(self) -> str:
        return self.key.text


def parse_vary(text: str, allow_grid: bool = False) -> Vary:
    """'KEY=DIST' -> Vary, every error a CampaignInputError naming the item."""
    key, sep, dist = text.partition("=")
    if not sep or not dist.strip():
        raise CampaignInputError(f"{text!r}: expected KEY=DIST, e.g. plant.mass_kg=uniform:1.12:2.08")
    vk = parse_key(key)
    try:
        d = parse_distribution(dist, allow_grid)
    except DistributionError as exc:
        raise CampaignInputError(f"{vk.text}: {exc}") from None
    return Vary(vk, d, dist.strip())


def check_unique(varies: list[Vary]) -> None:
    """A value is drawn by one --vary (or swept by one --sweep): a key and one of its elements, or
    a key twice, would silently overwrite each other."""
    seen: dict[tuple[str, str], list[int | None]] = {}
    for v in varies:
        prev = seen.setdefault((v.key.section, v.key.name), [])
        if v.key.index in prev or (prev and (v.key.index is None or None in prev)):
            raise CampaignInputError(f"{v.text}: drawn twice (each value by one --vary or --sweep)")
        prev.append(v.key.index)


def set_value(overrides: dict, base_tables: dict, link: dict, vary: Vary, drawn: float) -> float:
    """Put one drawn number where its key says (the overrides of offboard.config.loading.load, or the link
    fields); a Scale multiplies the config's value. Returns the drawn number (a Scale's factor)."""
    k = vary.key
    if k.is_link:
        value = drawn * link.get(k.name, getattr(LinkImpairment(), k.name)) if isinstance(vary.dist, Scale) else drawn
        link[k.name] = value
        return drawn
    table = overrides.setdefault(k.section, {})
    base = table.get(k.name, base_tables[k.section][k.name])
    kind = SCHEMA[k.section][k.name].kind
    if kind != "vec3":
        value = drawn * base if isinstance(vary.dist, Scale) else drawn
        table[k.name] = int(round(value)) if kind == "int" else value
        return drawn
    vec = list(base) if isinstance(base, (list, tuple)) else [base] * 3
    for i in range(3) if k.index is None else (k.index,):
        vec[i] = drawn * vec[i] if isinstance(vary.dist, Scale) else drawn
    table[k.name] = vec
    return drawn


def check_link(link: dict, where: str) -> LinkImpairment:
    """The link fields as a LinkImpairment, each in its range (sim.link_impairment.FIELD_RANGES:
    losses probabilities, times in s)."""
    try:
        return checked(link)
    except ValueError as exc:
        raise CampaignInputError(f"{where}link.{exc}") from None


def parse_link(text: str) -> dict:
    """'telemetry_latency_s=0.05,setpoint_loss=0.2,seed=7' -> {field: value} (the form `offboard
    compare --link` takes; every LinkImpairment field, numbers in Python/TOML syntax)."""
    out: dict = {}
    for item in (p for p in text.split(",") if p.strip()):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in (*LINK_FIELDS, "seed"):
            known = ", ".join([*LINK_FIELDS, "seed"])
            raise CampaignInputError(f"--link {item!r}: expected FIELD=VALUE, FIELD one of {known}")
        try:
            out[name] = int(value) if name == "seed" else float(value)
        except ValueError:
            raise CampaignInputError(f"--link {item!r}: {value!r} is not a number") from None
    return out


def format_link(imp: LinkImpairment) -> str:
    """The fields that differ from an ideal link, and the seed, in parse_link's form (repr: exact)."""
    ideal = LinkImpairment()
    parts = [f"{n}={float(getattr(imp, n))!r}" for n in LINK_FIELDS if getattr(imp, n) != getattr(ideal, n)]
    return ",".join([*parts, f"seed={int(imp.seed)!r}"])
