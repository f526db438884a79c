"""What a `--vary KEY=DIST` draws: uniform:a:b, normal:mu:sigma, loguniform:a:b, a list (a choice),
a number (a constant), and scale:... (a factor of the config's own value); grid:a:b:n is a sweep's.

Each distribution draws a fixed count of numbers from the flight's generator, so that a flight's
values depend on its seed and the --vary list only, never on which other flights were drawn.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

import numpy as np


class DistributionError(ValueError):
    """A distribution that cannot be drawn; the message says which and why."""


@dataclass(frozen=True)
class Uniform:
    low: float
    high: float

    def draw(self, rng: np.random.Generator) -> float:
        return float(self.low + (self.high - self.low) * rng.random())


@dataclass(frozen=True)
class Normal:
    mean: float
    sigma: float

    def draw(self, rng: np.random.Generator) -> float:
        return float(self.mean + self.sigma * rng.standard_normal())


@dataclass(frozen=True)
class LogUniform:
    low: float
    high: float

    def draw(self, rng: np.random.Generator) -> float:
        return float(math.exp(math.log(self.low) + (math.log(self.high) - math.log(self.low)) * rng.random()))


@dataclass(frozen=True)
class Choice:
    values: tuple[float, ...]

    def draw(self, rng: np.random.Generator) -> float:
        return float(self.values[int(rng.integers(len(self.values)))])


@dataclass(frozen=True)
class Constant:
    value: float

    def draw(self, rng: np.random.Generator) -> float:
        rng.random()  # one draw like the others, so a constant swapped for a range keeps the rest
        return self.value


@dataclass(frozen=True)
class Grid:
    """A sweep's axis: n values evenly from low to high (or the listed values)."""

    values: tuple[float, ...]

    def draw(self, rng: np.random.Generator) -> float:
        return Choice(self.values).draw(rng)


Absolute = Uniform | Normal | LogUniform | Choice | Constant | Grid


@dataclass(frozen=True)
class Scale:
    """A factor drawn from `factor` times the config's value of the key (each element of a vector
    by the same factor)."""

    factor: Absolute

    def draw(self, rng: np.random.Generator) -> float:
        return self.factor.draw(rng)


Distribution = Absolute | Scale

MAX_CHOICES = 10_000


def _numbers(text: str, parts: list[str], count: int) -> list[float]:
    if len(parts) != count:
        raise DistributionError(f"{text!r}: expected {count} numbers after the kind, got {len(parts)}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise DistributionError(f"{text!r}: {':'.join(parts)!r} are not all numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise DistributionError(f"{text!r}: the numbers must be finite")
    return values


def _list(text: str) -> Choice:
    try:
        values = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        raise DistributionError(f"{text!r}: not a list of numbers (TOML syntax: [1.0, 2.0])") from None
    if not isinstance(values, list) or not values or len(values) > MAX_CHOICES:
        raise DistributionError(f"{text!r}: expected a list of 1 to {MAX_CHOICES} numbers")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in values):
        raise DistributionError(f"{text!r}: every value of the list must be a finite number")
    return Choice(tuple(float(v) for v in values))


def _grid(text: str, parts: list[str]) -> Grid:
    low, high, n = _numbers(text, parts, 3)
    if n != int(n) or not 1 <= n <= MAX_CHOICES:
        raise DistributionError(f"{text!r}: grid:LOW:HIGH:N needs a whole N from 1 to {MAX_CHOICES}")
    if n > 1 and not low < high:
        raise DistributionError(f"{text!r}: grid needs LOW < HIGH")
    return Grid(tuple(float(v) for v in np.linspace(low, high, int(n))))


def parse_distribution(text: str, allow_grid: bool = False) -> Distribution:
    """`uniform:a:b`, `normal:mu:sigma`, `loguniform:a:b`, `[v1, v2, ...]`, a number,
    `scale:a:b` (= scale:uniform:a:b) or `scale:DIST`; with allow_grid `grid:a:b:n`."""
    text = text.strip()
    if text.startswith("scale:"):
        rest = text[len("scale:") :]
        inner = rest if rest.split(":")[0] in KINDS or rest.startswith("[") else f"uniform:{rest}"
        factor = parse_distribution(inner, allow_grid)
        if isinstance(factor, Scale):
            raise DistributionError(f"{text!r}: a scale of a scale")
        return Scale(factor)
    if text.startswith("["):
        return _list(text)
    kind, _, rest = text.partition(":")
    parts = rest.split(":") if rest else []
    if kind == "grid":
        if not allow_grid:
            raise DistributionError(f"{text!r}: grid:... is a sweep's axis (--sweep), not a random draw")
        return _grid(text, parts)
    if kind in ("uniform", "loguniform"):
        low, high = _numbers(text, parts, 2)
        if not low < high:
            raise DistributionError(f"{text!r}: {kind} needs LOW < HIGH")
        if kind == "loguniform" and low <= 0:
            raise DistributionError(f"{text!r}: loguniform needs 0 < LOW")
        return Uniform(low, high) if kind == "uniform" else LogUniform(low, high)
    if kind == "normal":
        mean, sigma = _numbers(text, parts, 2)
        if not sigma > 0:
            raise DistributionError(f"{text!r}: normal needs SIGMA > 0")
        return Normal(mean, sigma)
    try:
        return Constant(float(_numbers(text, [text], 1)[0]))
    except DistributionError:
        raise DistributionError(
            f"{text!r}: unknown distribution (uniform:a:b, normal:mu:sigma, loguniform:a:b, [v1, v2], a number, "
            "scale:a:b, scale:DIST" + (", grid:a:b:n" if allow_grid else "") + ")"
        ) from None


KINDS = ("uniform", "normal", "loguniform", "grid")


def grid_values(dist: Distribution) -> tuple[float, ...] | None:
    """The values of a grid axis (a grid or a list, possibly scaled), None for a random draw."""
    inner = dist.factor if isinstance(dist, Scale) else dist
    if isinstance(inner, (Grid, Choice)):
        return inner.values
    if isinstance(inner, Constant):
        return (inner.value,)
    return None
