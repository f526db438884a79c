"""Presets and overrides: the layers merged over a config file's base tables before validation.

A file holds base tables and a `[presets.NAME]` table per preset whose tables override the base
ones key by key; a preset with `extends = "OTHER"` overrides that preset's tables instead (a chain
of at most MAX_PRESET_CHAIN, never a circle). `--set SECTION.KEY=VALUE` overrides (TOML values,
parse_overrides) go on top of the chosen preset. Every failure is a ConfigError naming the file and
the preset; the merged tables are then validated against the schema (`offboard.config.loading`).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from offboard.command.errors import ConfigError


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def parse_overrides(items: list[str]) -> dict:
    """["position.k1=[1, 2, 3]", ...] -> {"position": {"k1": [1, 2, 3]}} (values in TOML syntax)."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()  # a bare word: a string
        out.setdefault(section, {})[name] = parsed
    return out


def preset_tables(path: Path, raw: dict, preset: str | None, overrides: dict | None) -> tuple[str, dict]:
    """(preset name, the file's base tables merged with the preset's and the overrides)."""
    presets = raw.pop("presets", {})
    default = raw.pop("default_preset", None)
    if not isinstance(presets, dict):
        raise ConfigError(f"{path}: presets: expected a table of [presets.NAME] tables, got {presets!r:.60}")
    for other, table in presets.items():  # every preset, chosen or not: a file is valid or not as a whole
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: presets.{other}: expected a table, got {table!r:.60}")
    if default is not None and not isinstance(default, str):
        raise ConfigError(f"{path}: default_preset: expected a preset's name, got {default!r:.60}")
    name = preset or default
    if name is None:
        tables, name = raw, "base"
    else:
        if name not in presets:
            raise ConfigError(f"{path}: no preset {name!r} (presets: {', '.join(presets) or 'none'})")
        tables = raw
        for layer in preset_chain(path, presets, name):
            tables = _deep_merge(tables, layer)
    if overrides:
        tables = _deep_merge(tables, overrides)
    return name, tables


MAX_PRESET_CHAIN = 64  # presets extending one another; a config has a handful (paper.toml: 2)


def preset_chain(path: Path, presets: dict, name: str) -> list[dict]:
    """The preset's tables and those of the presets it extends (`extends = "OTHER"`), base-most
    first, without the `extends` keys. Linear in the chain's length (each name looked up once),
    and the chain at most MAX_PRESET_CHAIN presets long: a longer one is refused (25 000 chained
    presets took 15 s to resolve)."""
    chain: list[dict] = []
    seen: dict[str, int] = {}  # name -> its place in the chain
    first = name
    while True:
        if name in seen:
            raise ConfigError(f"{path}: presets extend each other in a circle: {' -> '.join([*seen, name])}")
        if len(seen) == MAX_PRESET_CHAIN:
            raise ConfigError(
                f"{path}: [presets.{first}] extends a chain of more than {MAX_PRESET_CHAIN} presets "
                f"(at most {MAX_PRESET_CHAIN}; {name!r} is the {MAX_PRESET_CHAIN + 1}th)"
            )
        if name not in presets:
            raise ConfigError(f"{path}: [presets.{list(seen)[-1]}] extends {name!r}, which is not a preset")
        seen[name] = len(seen)
        preset = presets[name]
        if not isinstance(preset, dict):
            raise ConfigError(f"{path}: presets.{name}: expected a table")
        parent = preset.get("extends")
        chain.append({k: v for k, v in preset.items() if k != "extends"})
        if parent is None:
            chain.reverse()
            return chain
        if not isinstance(parent, str):
            raise ConfigError(f"{path}: presets.{name}.extends: expected a preset's name")
        name = parent
