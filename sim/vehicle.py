"""The simulated vehicle: a MAVLink 2 autopilot (PX4 or ArduPilot personality) flying the paper's
plant with the paper's inner adaptive attitude loop, that real clients can fly.

Composition (nothing here inherits from the plant); `Vehicle` is the one place that changes the
vehicle's state, and `Vehicle.apply` the one place where a personality's decisions take effect:

    Vehicle
      personality       PX4 or ArduPilot rules (sim.personality_px4 / sim.personality_ardupilot):
                        reads the vehicle through sim.personality.VehicleView, returns Decisions
      FlightControl     what the core flies per behaviour, the airframe stepped with ground
                        contact (sim.flight_control)
        Airframe        the true plant + inner attitude law (sim.airframe), stepped at inner_hz
        Ground          ground contact (sim.ground); LandDetector the landed state
        HoldController  the autopilot's own position controller (sim.hold_controller)
      MessageHandlers   what each received message does (sim.message_handlers)
      ParamStore        parameters (sim.params)
      Streams           outgoing telemetry and its rates in simulated time (sim.streams)
      ServerSocket      UDP or TCP server socket + MAVLink codec + signing (sim.server_socket)
      ServeLoop         lockstep / real-time pacing against the wall clock (sim.serve_loop, sim.clock)

Time. Simulated time advances in whole control periods (1/rates.outer_hz); inside one, the inner
law and the plant run at their own rates (>= 1 kHz). Every timestamp sent is simulated time since
boot. Lockstep and real time: see sim.serve_loop.

Malformed input never raises: it is counted in `counters` (and the server socket's) and ignored.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config.types import Config
from offboard.control.linalg import ZERO3, Vec3
from offboard.control.types import AttitudeThrustCommand
from offboard.conversions.frames import matrix_from_euler_zyx
from sim import streams
from sim.airframe import AirframeRates, compiled_unavailable, make_airframe
from sim.battery import Battery
from sim.boot import Boot, BootParams, boot_report, estimated
from sim.clock import Clock, VehicleClock, WallClock
from sim.closed_loop import identified_inner_loop
from sim.dynamics import PlantState
from sim.estimate_error import EstimateError, EstimateErrorParams
from sim.estimator_reset import TakeoffReset
from sim.flight_control import FlightControl
from sim.gcs_link import GcsLink
from sim.gcs_link import streams_hz as gcs_streams_hz
from sim.ground import Ground, GroundParams, LandDetector
from sim.hold_controller import HoldController, HoldGains
from sim.home import Home
from sim.message_handlers import MessageHandlers
from sim.params import ParamStore, hover_thrust_norm
from sim.personality import NOTHING, Behaviour, Decision, Personality
from sim.personality_ardupilot import ArduPilotPersonality
from sim.personality_px4 import Px4Personality
from sim.serve_loop import ServeLoop
from sim.server_socket import ServerSocket, SocketSpec, Transport, vehicle_socket
from sim.setpoint import ExternalSetpoint
from sim.streams import AttitudeTargetReport

MIN_INNER_HZ = 1000.0


@dataclass(frozen=True)
class VehicleOptions:
    """How to run: personality 'px4' | 'ardupilot', spawn 'ground' | 'hover', lockstep or real
    time x speed_up, MAVLink ids, server socket, signing key (32 bytes) and wall-clock behaviour."""

    personality: str = "px4"
    spawn: str = "ground"
    lockstep: bool = False
    speed_up: float = 1.0
    sysid: int = 1
    compid: int = 1
    server_socket: SocketSpec = SocketSpec(Transport.UDP, ("127.0.0.1", 14580), ("127.0.0.1", 14540))
    signing_key: bytes | None = None
    signing_state: Path | None = None  # where the signing timestamp is kept across restarts
    lockstep_idle_s: float = 0.075
    status_interval_s: float = 5.0
    status_stream: object = None  # file for status lines; None = no status lines
    boot: BootParams | None = None  # a cold boot (sim.boot); None: ready at once
    gcs_socket: SocketSpec | None = None  # the second link, for a ground station (sim.gcs_link); None: none
    takeoff_reset: bool = True  # the personality's estimator reset after lift-off (sim.estimator_reset)
    # the vehicle's clock (its timestamps and its TIMESYNC answers): this offset, s, plus its
    # simulated time running this many parts per million fast (a real autopilot's boot clock is
    # an arbitrary offset from ours, and its crystal drifts)
    clock_offset_s: float = 0.0
    clock_drift_ppm: float = 0.0
    # what steps the plant and the inner law (sim.airframe.AIRFRAMES): the compiled kernel, or the
    # readable Python reference (the same numbers); compiled falls back to python without numba
    airframe: str = "compiled"


@dataclass(frozen=True)
class VehicleParams:
    """The [vehicle] table of the config, typed."""

    max_thrust_n: float
    ground_below_hover_m: float
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    hold: HoldGains
    battery_capacity_mah: float
    gps_fix: bool = True

    @staticmethod
    def from_config(cfg: Config) -> VehicleParams:
        t = cfg.tables["vehicle"]
        return VehicleParams(
            t["max_thrust_n"],
            t["ground_below_hover_m"],
            t["home_lat_deg"],
            t["home_lon_deg"],
            t["home_alt_m"],
            HoldGains(
                tuple(t["hold_kp"]),
                tuple(t["hold_kd"]),
                tuple(t["hold_ki"]),
                max_tilt_rad=math.radians(t["hold_max_tilt_deg"]),
            ),
            t["battery_capacity_mah"],
            t["gps_fix"],
        )


def make_personality(name: str) -> Personality:
    if name == "px4":
        return Px4Personality()
    if name == "ardupilot":
        return ArduPilotPersonality()
    raise ValueError(f"unknown personality {name!r} (px4 or ardupilot)")


@dataclass(frozen=True)
class Spawn:
    """Where the vehicle starts. The airframe flies in ENU relative to the local origin (LOCAL_NED
    origin); the config's initial position is that origin for a hover spawn."""

    start: PlantState  # relative to the local origin
    ground_z_enu_m: float  # relative to the local origin
    home_ned_m: Vec3
    yaw_enu_rad: float

    @staticmethod
    def of(cfg: Config, vp: VehicleParams, spawn: str) -> Spawn:
        pos0, yaw0 = cfg.initial_position_enu_m, cfg.initial_yaw_enu_rad
        R0 = matrix_from_euler_zyx(0.0, 0.0, yaw0)
        if spawn == "hover":  # the take-off point is under the spawn
            below = vp.ground_below_hover_m
            return Spawn(PlantState(ZERO3, ZERO3, R0, ZERO3), (pos0[2] - below) - pos0[2], (0.0, 0.0, below), yaw0)
        if spawn == "ground":
            return Spawn(PlantState(ZERO3, ZERO3, R0, ZERO3), 0.0, (0.0, 0.0, 0.0), yaw0)
        raise ValueError(f"unknown spawn {spawn!r} (ground or hover)")


def reported_state(
    msg_id: int,
    truth: PlantState,
    error: EstimateError | None,
    boot: Boot | None,
    t_s: float,
    velocity_bias_enu_m_s: Vec3 = ZERO3,
    takeoff_reset: TakeoffReset | None = None,
):
    """The state a message reports: the estimate (the truth, with the estimate's error model when
    configured, the velocity estimate's bias, and a boot's offset, sim.boot); a simulator's truth
    message (streams.TRUTH_MESSAGES) the true state when the estimate has an error model or a
    velocity bias (without either, the estimate, as before)."""
    if error is None and velocity_bias_enu_m_s == ZERO3:
        return estimated(truth, boot, t_s, takeoff_reset)
    if msg_id in streams.TRUTH_MESSAGES:
        return truth
    est = error.apply(truth) if error is not None else truth
    return estimated(with_velocity_bias(est, velocity_bias_enu_m_s), boot, t_s, takeoff_reset)


def with_velocity_bias(state: PlantState, bias_enu_m_s: Vec3) -> PlantState:
    """The estimate with its velocity off by a constant: ArduPilot SITL's EKF reports a velocity
    that differs from the truth (and from the derivative of its own position) by ~(11, -16) mm/s
    over the recorded figure-eight; a controller that damps on it holds the position off by about
    -bias / k1 (docs/howto/vehicle-prediction.md, "A simulated vehicle that predicts real flights")."""
    if bias_enu_m_s == ZERO3:
        return state
    v, b = state.vel_enu_m_s, bias_enu_m_s
    return replace(state, vel_enu_m_s=(v[0] + b[0], v[1] + b[1], v[2] + b[2]))


def estimate_error_of(cfg: Config, period_s: float) -> EstimateError | None:
    """The estimate's error model of the [vehicle] table, or None when it is off (the default)."""
    p = EstimateErrorParams.from_vehicle_table(cfg.tables["vehicle"])
    return EstimateError(p, period_s) if p.enabled else None


def telemetry_snapshot(v: Vehicle, msg_id: int, cache: dict[bool, streams.Snapshot]) -> streams.Snapshot:
    """The Snapshot msg_id is built from (reported_state), converted once per step into `cache`."""
    bias = v.estimate_velocity_bias_enu_m_s
    truth = msg_id in streams.TRUTH_MESSAGES and (v.estimate_error is not None or bias != ZERO3)
    if truth not in cache:
        state = reported_state(msg_id, v.airframe.state, v.estimate_error, v.boot, v.sim_time_s, bias, v.takeoff_reset)
        cache[truth] = streams.Snapshot(state, v.home)
    return cache[truth]


def fence_decision(v: Vehicle) -> Decision:
    """The personality's geofence on the estimated position (PX4 and ArduPilot both check their
    estimate, not a truth they do not have): its decision on a new breach, else nothing."""
    bias = v.estimate_velocity_bias_enu_m_s
    est = reported_state(
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        v.airframe.state,
        v.estimate_error,
        v.boot,
        v.sim_time_s,
        bias,
        v.takeoff_reset,
    )
    return v.handlers.fence.check(v, v.personality.fence_rules, est.pos_enu_m) or NOTHING


def gcs_link_of(options: VehicleOptions, offboard_defaults_hz: dict[int, float]) -> GcsLink | None:
    """The second link of the options (sim.gcs_link), or None."""
    if options.gcs_socket is None:
        return None
    defaults = gcs_streams_hz(options.personality, offboard_defaults_hz)
    return GcsLink(options.gcs_socket, options.sysid, options.compid, defaults, options.signing_key)


MAX_HOVER_THRUST_NORM = 0.95  # a multirotor needs thrust above its weight to control (tuned ones hover at ~0.2-0.6)


def cannot_fly(cfg: Config) -> str:
    """Why this airframe cannot fly ("" when it can): its full thrust (vehicle.max_thrust_n) must
    lift its true weight with MAX_HOVER_THRUST_NORM's headroom; below that it never leaves the
    ground or falls, and its own hold controller has no thrust range (so the vehicle refuses to
    start, with this reason, rather than serve a vehicle that cannot fly)."""
    weight_n = cfg.plant.mass_kg * cfg.plant.gravity_m_s2
    max_thrust_n = cfg.tables["vehicle"]["max_thrust_n"]
    hover = weight_n / max_thrust_n
    if hover < MAX_HOVER_THRUST_NORM:
        return ""
    return (
        f"vehicle.max_thrust_n = {max_thrust_n:g} N cannot lift the plant's weight {weight_n:.3g} N with "
        f"{100 * (1 - MAX_HOVER_THRUST_NORM):.0f} % to spare (it would hover at {hover:.3g} of full thrust)"
    )


def inner_rates(cfg: Config) -> tuple[AirframeRates, str]:
    """The airframe's rates (inner loop at least MIN_INNER_HZ, plant a whole multiple of it) and
    a note when the config's inner rate was raised."""
    inner_hz = max(cfg.rates.inner_hz, MIN_INNER_HZ)
    plant_hz = max(cfg.rates.plant_hz, inner_hz)
    plant_hz = inner_hz * max(1, round(plant_hz / inner_hz))
    note = ""
    if inner_hz != cfg.rates.inner_hz:
        note = (
            f"inner loop raised from {cfg.rates.inner_hz:g} Hz to {inner_hz:g} Hz (a rate loop below 1 kHz "
            "is unstable with these gains)"
        )
    return AirframeRates(inner_hz, plant_hz), note


def airframe_kind(wanted: str) -> tuple[str, str]:
    """The airframe that flies (sim.airframe.AIRFRAMES) and a note when it is not the one wanted
    (the compiled one without numba: the Python reference, the same numbers slower)."""
    if wanted == "compiled":
        why = compiled_unavailable()
        if why:
            return "python", f"the compiled airframe is not available ({why}): the Python airframe flies"
    return wanted, ""


class Vehicle:
    """One simulated autopilot. `start()` opens the server socket; `serve()` runs until `stop()`;
    usable as a context manager."""

    def __init__(self, cfg: Config, options: VehicleOptions, clock: Clock | None = None):
        self.cfg = cfg
        self.options = options
        self.clock = clock or WallClock()
        self.vp = VehicleParams.from_config(cfg)
        self.personality = make_personality(options.personality)
        self.counters: Counter[str] = Counter()
        hover = hover_thrust_norm(cfg.plant.mass_kg, cfg.plant.gravity_m_s2, self.vp.max_thrust_n)
        self._params = ParamStore(self.personality.param_specs(options.sysid, hover), self.personality.int_encoding)
        self.streams = streams.Streams(self.personality.default_streams_hz())
        rates, self.rates_note = inner_rates(cfg)
        self.period_us = int(round(1e6 / cfg.rates.outer_hz))
        self.period_s = self.period_us * 1e-6
        sp = Spawn.of(cfg, self.vp, options.spawn)
        kind, self.airframe_note = airframe_kind(options.airframe)
        airframe = make_airframe(kind, cfg.plant, cfg.attitude, rates, sp.start, 0.0, identified_inner_loop(cfg))
        self.estimate_error = estimate_error_of(cfg, self.period_s)
        self.estimate_velocity_bias_enu_m_s: Vec3 = tuple(cfg.tables["vehicle"]["estimate_velocity_bias_m_s"])
        self.ground = Ground(GroundParams(sp.ground_z_enu_m), cfg.plant.mass_kg, cfg.plant.gravity_m_s2)
        self.land_detector = LandDetector(self.ground.params, landed=options.spawn == "ground")
        hold = HoldController(cfg.plant.mass_kg, cfg.plant.gravity_m_s2, self.vp.hold, self.vp.max_thrust_n)
        self.flight = FlightControl(airframe, self.ground, hold, sp.yaw_enu_rad)
        self.airframe = airframe
        self._home = Home(self.vp.home_lat_deg, self.vp.home_lon_deg, self.vp.home_alt_m, sp.home_ned_m)
        self._battery = Battery(self.vp.battery_capacity_mah)
        self.server_socket = vehicle_socket(options)  # the link being served (sim.gcs_link.replying_on)
        self.offboard_socket = self.server_socket  # the offboard link's, always
        self.gcs = gcs_link_of(options, self.personality.default_streams_hz())
        self.handlers = MessageHandlers(self)
        # flight state
        self.step_count = 0
        self.vehicle_clock = VehicleClock(options, self.period_us, self.clock)
        self._armed = False
        self._custom_mode = 0
        self._setpoint: ExternalSetpoint | None = None
        self.last_setpoint_us: int | None = None
        self._armed_at_us = 0
        self.disarmed_at_us: int | None = None
        self._landed_since_us: int | None = 0 if options.spawn == "ground" else None
        self._flew_since_arming = False
        self.loop = ServeLoop(self)
        self.boot = Boot(options.boot, options.personality) if options.boot is not None else None
        self.takeoff_reset = TakeoffReset(self.personality.takeoff_reset if options.takeoff_reset else None)
        self.apply(self.personality.spawn(self, options.spawn))

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self) -> Vehicle:
        self.server_socket.start()
        if self.gcs is not None:
            self.gcs.start()
        self.loop.started()
        return self

    def close(self) -> None:
        self.server_socket.close()
        if self.gcs is not None:
            self.gcs.close()

    def __enter__(self) -> Vehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.close()

    def serve(self) -> None:
        """Run until stop() (from another thread or a signal handler)."""
        self.loop.serve()

    def stop(self) -> None:
        self.loop.stop()

    def ready_line(self) -> str:
        timing = "lockstep" if self.options.lockstep else f"real time x{self.options.speed_up:g}"
        signed = ", signed" if self.options.signing_key else ""
        return (
            f"vehicle ready: {self.options.personality} {self.server_socket.describe()}, {timing}, "
            f"sysid {self.options.sysid}{signed}"
        )

    # ---- what a personality and the streams read (sim.personality.VehicleView) ------------------
    time_usec = property(lambda self: self.vehicle_clock.usec(self.step_count))  # the timestamps' clock
    time_boot_ms = property(lambda self: self.time_usec // 1000)
    timesync_usec = property(lambda self: self.vehicle_clock.now_usec(self.step_count))  # a TIMESYNC answer's

    @property
    def sim_time_s(self) -> float:
        return self.step_count * self.period_s

    armed = property(lambda self: self._armed)
    custom_mode = property(lambda self: self._custom_mode)
    setpoint = property(lambda self: self._setpoint)
    params = property(lambda self: self._params)
    home = property(lambda self: self._home)
    battery = property(lambda self: self._battery)
    armed_at_us = property(lambda self: self._armed_at_us)
    landed_since_us = property(lambda self: self._landed_since_us)
    flew_since_arming = property(lambda self: self._flew_since_arming)
    behaviour = property(lambda self: self.flight.behaviour)
    hold_pos_enu_m = property(lambda self: self.flight.hold_pos_enu_m)
    takeoff_z_enu_m = property(lambda self: self.flight.takeoff_z_enu_m)
    pos_enu_m = property(lambda self: self.airframe.pos_enu_m)
    vel_enu_m_s = property(lambda self: self.airframe.vel_enu_m_s)
    landed = property(lambda self: self.land_detector.landed)
    gps_fix = property(lambda self: self.vp.gps_fix)
    max_thrust_n = property(lambda self: self.vp.max_thrust_n)
    ground_z_enu_m = property(lambda self: self.ground.z_m)
    sysid = property(lambda self: self.options.sysid)
    compid = property(lambda self: self.options.compid)

    estimator = property(lambda self: boot_report(self.boot, self.sim_time_s, self.takeoff_reset))  # resets, pre-arm
    prearm_failure = property(lambda self: self.estimator.prearm_failure)

    def count(self, event: str) -> None:
        self.counters[event] += 1

    def setpoint_age_s(self) -> float:
        if self.last_setpoint_us is None:
            return math.inf
        return (self.time_usec - self.last_setpoint_us) * 1e-6

    @property
    def landed_state(self) -> int:
        if self.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.behaviour is Behaviour.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if self.behaviour is Behaviour.LAND:
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def pos_ned_m(self) -> Vec3:
        p = self.airframe.pos_enu_m
        return (p[1], p[0], -p[2])

    def mode_name(self) -> str:
        return self.personality.mode_name(self.custom_mode)

    @property
    def attitude_target(self) -> AttitudeTargetReport:
        return self.flight.attitude_target(self.setpoint)

    def heartbeat_message(self):
        p = self.personality
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | p.base_mode_flags(self.custom_mode)
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_QUADROTOR,
            p.autopilot,
            base,
            self.custom_mode,
            status,
            3,  # mavlink_version: always 3
        )

    # ---- decisions ------------------------------------------------------------------------------
    def apply(self, d: Decision) -> None:
        """Carry out a personality's decision, in the order sim.personality.Decision documents."""
        for t in d.texts:
            self.statustext(t.severity, t.text)
        if d.arming is not None:
            self._set_armed(d.arming.armed, d.arming.reason)
        if d.custom_mode is not None:
            self._custom_mode = d.custom_mode
        if d.clear_setpoint:
            self._setpoint = None
        if d.land_speed_m_s is not None:
            self.flight.land_speed_m_s = d.land_speed_m_s
        if d.enter is not None:
            if d.enter.reset_hold:
                self.flight.hold.reset()
            self.flight.enter(d.enter.behaviour, d.enter.hold_at_enu_m)
        if d.takeoff is not None:
            self.flight.start_takeoff(d.takeoff.z_enu_m, d.takeoff.speed_m_s, d.takeoff.spool_up_s)
        if d.setpoint is not None:
            self._setpoint = d.setpoint
            self.last_setpoint_us = self.time_usec
        for msg_id, interval_us in d.stream_intervals_us:
            self.streams.set_interval_us(msg_id, interval_us, self.time_usec)

    def _set_armed(self, armed: bool, reason: str) -> None:
        if armed == self._armed:
            return
        self._armed = armed
        if not armed:
            self.disarmed_at_us = self.time_usec
        if armed:
            self._armed_at_us = self.time_usec
            if self.boot is not None:
                self.boot.on_armed(self.sim_time_s)
            self._flew_since_arming = not self.landed
            if self.landed:
                # home is where the vehicle arms on the ground, as PX4 and ArduPilot set it
                self._home = replace(self._home, pos_ned_m=self.pos_ned_m())
            self.flight.hold.reset()
        self.counters["armed" if armed else "disarmed"] += 1
        if reason:
            self.statustext(mav.MAV_SEVERITY_INFO, reason)

    def statustext(self, severity: int, text: str) -> None:
        """To every link (an autopilot's STATUSTEXT goes to all its MAVLink channels)."""
        msg = mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)
        for sock in serving_sockets(self):
            sock.send(msg)

    # ---- stepping ---------------------------------------------------------------------------
    def step(self) -> None:
        """One control period of simulated time: rules, command, plant, landed state, telemetry."""
        dt = self.period_s
        self.apply(self.personality.tick(self))
        self.apply(fence_decision(self))
        cmd = self.flight.command(self.armed, self.landed, self.setpoint, dt)
        in_contact = self._advance(cmd, dt)
        self.step_count += 1
        self.vehicle_clock.stepped()
        if self.estimate_error is not None:
            self.estimate_error.step(self.airframe.pos_enu_m, self.airframe.vel_enu_m_s)
        was_landed = self.landed
        self.land_detector.update(in_contact, cmd.thrust_n * self.airframe.cos_tilt < self.ground.weight_n, dt)
        if self.landed and not was_landed:
            self._landed_since_us = self.time_usec
            self.apply(self.personality.on_landed(self))
        elif was_landed and not self.landed:
            self._landed_since_us = None
            self._flew_since_arming = True
            self.takeoff_reset.on_airborne(self.sim_time_s)
        thrust_norm = cmd.thrust_n / self.vp.max_thrust_n
        self.battery.update(thrust_norm, self.armed, dt)
        self.flight.report(cmd, thrust_norm)
        self.apply(self.personality.after_step(self))
        if self.boot is not None and (text := self.boot.text_due(self.sim_time_s)):
            self.statustext(mav.MAV_SEVERITY_WARNING, text)
        self._send_due()

    def _advance(self, cmd: AttitudeThrustCommand, dt: float) -> bool:
        """The airframe through one period; True when touching the ground."""
        sp = self.setpoint
        rates_only = (
            self.behaviour is Behaviour.EXTERNAL
            and sp is not None
            and sp.position is None
            and sp.R_enu_from_flu_d is None
            and self.armed
        )
        before = self.airframe.state
        contact = self.flight.advance(cmd, dt, rates_only)
        if not self.airframe.is_finite():
            # not reachable with the bounded commands accepted; never let NaN reach the wire:
            # the vehicle is put down on the ground below its last finite position, disarmed
            self.counters["non_finite_state"] += 1
            self.flight.put_down(before)
            self._armed = False
            contact = True
        return contact

    # ---- telemetry --------------------------------------------------------------------------
    def _send_due(self) -> None:
        snaps: dict[bool, streams.Snapshot] = {}
        send_streams(self, self.server_socket, self.streams, snaps)
        if self.gcs is not None and self.gcs.served:
            send_streams(self, self.gcs.socket, self.gcs.streams, snaps)

    def send_now(self, msg_id: int) -> bool:
        """Send one message now (REQUEST_MESSAGE); False when this vehicle cannot build it."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.server_socket.send(self.personality.autopilot_version(self.sysid))
            return True
        msg = streams.build(msg_id, self, telemetry_snapshot(self, msg_id, {}))
        if msg is None:
            return False
        self.server_socket.send(msg)
        return True

    def ack(self, command: int, result: int, src: tuple[int, int]) -> None:
        src_sys, src_comp = src
        self.server_socket.send(mav.MAVLink_command_ack_message(command, result, 0, 0, src_sys, src_comp))

    def handle(self, m) -> bool:
        """Act on one received message; True when it is a setpoint that advances lockstep."""
        return self.handlers.handle(m)

    def status_line(self) -> str:
        n, e, d = (round(v, 2) + 0.0 for v in self.pos_ned_m())  # + 0.0: no "-0.00"
        bad = sum(
            v
            for k, v in self.server_socket.counters.items()
            if k in ("bad_data", "unknown_id") or k.startswith("rejected_")
        )
        return (
            f"vehicle: t={self.sim_time_s:.1f}s mode={self.mode_name()} armed={'yes' if self.armed else 'no'} "
            f"{'landed' if self.landed else 'in air'} pos_ned=({n:.2f}, {e:.2f}, {d:.2f}) m "
            f"rx={self.server_socket.counters['received']} rejected={bad}"
        )


def send_streams(v: Vehicle, sock: ServerSocket, link_streams: streams.Streams, snaps) -> None:
    """The messages due on one link (the offboard one, or the GCS link with its own rates), built
    from the step's snapshots, which both links share."""
    due = link_streams.due(v.time_usec)
    if not due:
        return
    sock.begin_batch()
    try:
        for mid in due:
            built = streams.build_args(mid, v, telemetry_snapshot(v, mid, snaps))
            if built is None:
                continue
            sock.send(built)  # (class, arguments): the message's bytes without making the message
            if mid == mav.MAVLINK_MSG_ID_HEARTBEAT and sock is v.offboard_socket:
                v.loop.heartbeat_sent()
    finally:
        sock.flush()


def serving_sockets(v: Vehicle) -> tuple[ServerSocket, ...]:
    """The socket being served now (sim.gcs_link.replying_on), and the other link's when served."""
    gcs = v.gcs
    if gcs is None or not gcs.served:
        return (v.server_socket,)
    other = gcs.socket if v.server_socket is not gcs.socket else v.offboard_socket
    return (v.server_socket, other)
