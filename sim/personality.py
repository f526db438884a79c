"""What a personality (PX4, ArduPilot) is to the vehicle, and what the vehicle is to it.

The core (`sim.vehicle.Vehicle`) owns the airframe, the ground, the clocks, the server socket,
the parameter table and the telemetry streams, and knows how to fly the own-mode behaviours
(`Behaviour`). A personality owns the rules: its mode numbers and which behaviour each flies,
arming checks, how a setpoint is interpreted, failsafes, parameter names and defaults, default
telemetry rates and the COMMAND_ACK results it gives.

The interface is narrow and one-way: a personality READS the vehicle through `VehicleView` (and
may count events), and RETURNS a `Decision` (mode, arming, behaviour, setpoint, stream rates,
STATUSTEXTs, a command's result) that the vehicle applies in one place, `Vehicle.apply`. A
personality imports no vehicle module and changes no vehicle state itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from offboard.control.linalg import Vec3
from sim.estimator_reset import TakeoffResetParams
from sim.fence import FenceRules
from sim.home import Home
from sim.params import IntEncoding, ParamSpec, ParamStore
from sim.setpoint import ExternalSetpoint


class Behaviour(str, Enum):
    """What the core flies. IDLE: motors at zero (disarmed, or armed and sitting on the ground);
    HOLD: position hold at `hold_pos_enu_m`; TAKEOFF: climb to `takeoff_z_enu_m` then the
    personality decides; LAND: descend at `land_speed_m_s` holding x/y, idle once landed;
    EXTERNAL: the client's setpoint (thrust in N, a climb rate for ArduPilot, or a position
    target); LEVEL_ALT_HOLD: level at the current heading, climb rate zero (ArduPilot's
    GUID_TIMEOUT)."""

    IDLE = "idle"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    EXTERNAL = "external"
    LEVEL_ALT_HOLD = "level_alt_hold"


@dataclass(frozen=True)
class CommandContext:
    """One COMMAND_LONG / COMMAND_INT as the personality sees it (params as floats)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


@dataclass(frozen=True)
class StatusText:
    severity: int  # MAV_SEVERITY
    text: str


@dataclass(frozen=True)
class Arming:
    """Arm (True) or disarm (False); `reason` goes out as an INFO STATUSTEXT when it changes."""

    armed: bool
    reason: str = ""


@dataclass(frozen=True)
class Enter:
    """Fly `behaviour`; own-mode target `hold_at_enu_m` (None: where the vehicle stops).
    reset_hold: clear the position controller's integral first (taking over from the client)."""

    behaviour: Behaviour
    hold_at_enu_m: Vec3 | None = None
    reset_hold: bool = False


@dataclass(frozen=True)
class Takeoff:
    """Climb to z_enu_m at speed_m_s, after spool_up_s at ground idle (ArduPilot's MOT_SPOOL_TIME:
    its take-off stays landed until the motors have spooled up)."""

    z_enu_m: float
    speed_m_s: float
    spool_up_s: float = 0.0


@dataclass(frozen=True)
class Decision:
    """A personality's answer. The vehicle applies it in this order: STATUSTEXTs, arming, custom
    mode, setpoint cleared, land speed, behaviour, take-off target, setpoint received (it keeps
    the stream alive), stream intervals; then it ACKs `result` when the decision answers a command
    or a SET_MODE. `advances_lockstep`: a setpoint message that steps lockstep even when it is
    not flown."""

    result: int | None = None  # MAV_RESULT; None: this personality does not know the command
    texts: tuple[StatusText, ...] = ()
    arming: Arming | None = None
    custom_mode: int | None = None
    clear_setpoint: bool = False
    land_speed_m_s: float | None = None
    enter: Enter | None = None
    takeoff: Takeoff | None = None
    setpoint: ExternalSetpoint | None = None
    stream_intervals_us: tuple[tuple[int, int], ...] = ()  # (message id, interval; -1 off)
    advances_lockstep: bool = False


NOTHING = Decision()

# a NAV_TAKEOFF target further above home than this is refused by both personalities (neither
# autopilot has such a limit of its own besides an optional geofence; an unbounded climb is no
# answer to a bad float: the vehicle climbed to 1e30 m before)
MAX_TAKEOFF_HEIGHT_M = 1000.0


class VehicleView(Protocol):
    """What a personality may read of the vehicle, and the one thing it may do: count an event."""

    @property
    def armed(self) -> bool: ...
    @property
    def custom_mode(self) -> int: ...
    @property
    def behaviour(self) -> Behaviour: ...
    @property
    def landed(self) -> bool: ...
    @property
    def gps_fix(self) -> bool: ...
    @property
    def prearm_failure(self) -> str | None: ...  # the pre-arm checks' reason (a boot), None: pass
    @property
    def time_usec(self) -> int: ...
    @property
    def sysid(self) -> int: ...
    @property
    def params(self) -> ParamStore: ...
    @property
    def setpoint(self) -> ExternalSetpoint | None: ...
    @property
    def landed_since_us(self) -> int | None: ...
    @property
    def armed_at_us(self) -> int: ...
    @property
    def flew_since_arming(self) -> bool: ...
    @property
    def home(self) -> Home: ...
    @property
    def ground_z_enu_m(self) -> float: ...
    @property
    def max_thrust_n(self) -> float: ...
    @property
    def pos_enu_m(self) -> Vec3: ...
    @property
    def vel_enu_m_s(self) -> Vec3: ...
    @property
    def hold_pos_enu_m(self) -> Vec3: ...
    @property
    def takeoff_z_enu_m(self) -> float: ...
    def setpoint_age_s(self) -> float: ...
    def count(self, event: str) -> None: ...


class Personality(Protocol):
    """The rules of one autopilot; every hook returns a Decision and changes nothing itself."""

    name: str
    autopilot: int  # MAV_AUTOPILOT
    int_encoding: IntEncoding
    set_mode_ack_command: int  # COMMAND_ACK.command that answers a SET_MODE message
    truth_messages: frozenset[int]  # the simulator's ground truth it sends on request
    fence_rules: FenceRules  # its geofence: the breaches a position makes and what a new one does
    takeoff_reset: TakeoffResetParams | None  # its estimator's reset after lift-off (sim.estimator_reset)

    def param_specs(self, sysid: int, hover_thrust_norm: float) -> tuple[ParamSpec, ...]:
        """The parameter table; hover_thrust_norm: what the vehicle really hovers at (sim.params)."""
        ...

    def default_streams_hz(self) -> dict[int, float]: ...
    def mode_name(self, custom_mode: int) -> str: ...
    def base_mode_flags(self, custom_mode: int) -> int: ...
    def autopilot_version(self, sysid: int): ...
    def spawn(self, v: VehicleView, spawn: str) -> Decision: ...
    def on_command(self, v: VehicleView, c: CommandContext) -> Decision: ...
    def on_set_mode_message(self, v: VehicleView, base_mode: int, custom_mode: int) -> Decision: ...
    def on_request_data_stream(self, v: VehicleView, stream_id: int, rate_hz: int, start: int) -> Decision: ...
    def on_attitude_target(self, v: VehicleView, m) -> Decision: ...
    def on_position_target(self, v: VehicleView, m) -> Decision: ...
    def tick(self, v: VehicleView) -> Decision: ...
    def on_landed(self, v: VehicleView) -> Decision: ...
    def after_step(self, v: VehicleView) -> Decision: ...
