"""What a flight is flown with: the config's [runner] table plus the command line's choices.

The [runner] keys, their defaults and ranges are declared once, in the config schema
(offboard/config/schema.py), validated at load; here they only become typed fields. The rate
and the duration come from the command line (or the config's rates / scenario) and are checked here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from offboard.command.errors import ConfigError
from offboard.config.feasibility import check_above_ground, check_reference
from offboard.config.types import Config

MIN_RATE_HZ, MAX_RATE_HZ = 50.0, 250.0
# a battery's worth; the reference is checked every 10 ms over the whole flight
MAX_FLIGHT_S = 3600.0


class Pacing(str, Enum):
    REALTIME = "realtime"  # a fixed rate on the monotonic clock
    LOCKSTEP = "lockstep"  # driven by a simulated vehicle's telemetry (one period per setpoint)


class Baseline(str, Enum):
    """Who flies the reference: our outer law (NONE: SET_ATTITUDE_TARGET), or the autopilot's own
    position controller (POSITION: SET_POSITION_TARGET_LOCAL_NED, offboard.runner.baseline)."""

    NONE = "none"
    POSITION = "position"


class Law(str, Enum):
    """How the outer law is evaluated: the readable reference (offboard.control, in Python) or
    its compiled mirror (offboard.kernel, numba; the same values bit for bit)."""

    PYTHON = "python"
    COMPILED = "compiled"


class HoverThrustSource(str, Enum):
    CONFIG = "config"
    VEHICLE = "vehicle"  # MPC_THR_HOVER / MOT_THST_HOVER when reported


class AirborneAnchor(str, Enum):
    VEHICLE = "vehicle"  # a flying vehicle is at the scenario's initial position
    HOME = "home"  # HOME_POSITION + origin_altitude_m


class EndAction(str, Enum):
    HOLD = "hold"
    LAND = "land"


class FailsafeAction(str, Enum):
    HOLD = "hold"
    LAND = "land"
    STOP_STREAMING = "stop_streaming"  # the autopilot's own offboard-loss failsafe acts


@dataclass(frozen=True)
class RunnerSettings:
    """Units in the names; see the [runner] table of offboard/config/schema.py for each key's meaning."""

    rate_hz: float
    duration_s: float
    pacing: Pacing
    autopilot: str  # auto | px4 | ardupilot
    hover_thrust_norm: float
    hover_thrust_source: HoverThrustSource
    telemetry_max_age_s: float
    heartbeat_timeout_s: float
    connect_timeout_s: float
    position_timeout_s: float
    ready_timeout_s: float
    prestream_s: float
    origin_altitude_m: float
    airborne_anchor: AirborneAnchor
    transfer_speed_m_s: float
    settle_tolerance_m: float
    settle_timeout_s: float
    blend_s: float
    end_action: EndAction
    failsafe_action: FailsafeAction
    land_timeout_s: float
    baseline: Baseline  # a command-line choice (--baseline), not a config key
    # where a vehicle started on the ground stands in the scenario frame, (x east, y north) m at
    # ground level: its take-off point is there (offboard.runner.plan). Not a config key: (0, 0)
    # for one vehicle; a fleet's vehicle i stands at its formation offset (offboard.fleet)
    takeoff_place_enu_m: tuple[float, float]
    # the outer law's evaluation (a command-line choice, --law; not a config key): COMPILED falls
    # back to PYTHON, with one line, where numba is not importable (Runner._prepare)
    law: Law

    @staticmethod
    def from_config(
        cfg: Config,
        rate_hz: float | None = None,
        duration_s: float | None = None,
        pacing: Pacing = Pacing.REALTIME,
        autopilot: str = "auto",
        baseline: Baseline = Baseline.NONE,
        takeoff_place_enu_m: tuple[float, float] = (0.0, 0.0),
        law: Law = Law.PYTHON,
    ) -> RunnerSettings:
        """The validated [runner] table of `cfg`; rate_hz / duration_s override the config's;
        takeoff_place_enu_m: where a landed vehicle stands in the scenario frame (x, y m)."""
        rate = float(rate_hz) if rate_hz is not None else cfg.rates.outer_hz
        if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
            raise ConfigError(f"setpoint rate {rate:g} Hz is outside {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz")
        duration = float(duration_s) if duration_s is not None else cfg.duration_s
        if not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"duration {duration} s must be positive")
        if duration > MAX_FLIGHT_S:
            raise ConfigError(f"duration {duration:g} s: longer than {MAX_FLIGHT_S:g} s is not one flight")
        if duration != cfg.duration_s or rate != cfg.rates.outer_hz:
            # the reference beyond the config's duration, and the barrier's margin at this rate
            check_reference(cfg, duration, rate, barrier_law=baseline is Baseline.NONE)
        check_above_ground(cfg, duration)  # a flight, not a study: the plan meets the ground
        r = dict(cfg.tables["runner"])
        r["hover_thrust_source"] = HoverThrustSource(r["hover_thrust_source"])
        r["airborne_anchor"] = AirborneAnchor(r["airborne_anchor"])
        r["end_action"] = EndAction(r["end_action"])
        r["failsafe_action"] = FailsafeAction(r["failsafe_action"])
        place = (float(takeoff_place_enu_m[0]), float(takeoff_place_enu_m[1]))
        if not all(math.isfinite(c) for c in place):
            raise ConfigError(f"take-off place {place} m must be finite")
        return RunnerSettings(
            rate_hz=rate,
            duration_s=duration,
            pacing=pacing,
            autopilot=autopilot,
            baseline=baseline,
            takeoff_place_enu_m=place,
            law=law,
            **r,
        )
