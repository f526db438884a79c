"""The simulated vehicle: a MAVLink 2 autopilot (PX4 or ArduPilot personality) flying the paper's
plant with the paper's inner adaptive attitude loop, that real clients can fly.

Composition (nothing here inherits from the plant):

    Vehicle
      Airframe          the true plant + inner attitude law (sim.airframe), stepped at inner_hz
      Ground, LandDetector   ground contact and the landed state (sim.ground)
      HoldController    the autopilot's own position controller (sim.hold_controller)
      personality       PX4 or ArduPilot rules (sim.personality_px4 / sim.personality_ardupilot)
      ParamStore        parameters (sim.params)
      Streams           telemetry rates in simulated time (sim.telemetry)
      Endpoint          UDP or TCP socket + MAVLink codec + signing (sim.endpoint)
      RealTimePacer     wall-clock pacing (sim.clock)

Time. Simulated time advances in whole control periods (1/rates.outer_hz); inside one, the inner
law and the plant run at their own rates (>= 1 kHz). Every timestamp sent is simulated time since
boot. In real-time mode the periods are paced to the wall clock times `speed_up`. In lockstep
mode each setpoint message received (SET_ATTITUDE_TARGET addressed to this vehicle, whether or
not the current mode applies it) advances exactly one period and then the telemetry due in
simulated time is sent; when no setpoint has arrived for `lockstep_idle_s` of wall time the vehicle
runs in real time, so heartbeats, connection and failsafes (COM_OF_LOSS_T, GUID_TIMEOUT) keep
working while the client is quiet. A HEARTBEAT also goes out at least once per wall second.

Malformed input never raises: it is counted in `counters` (and the endpoint's) and ignored.
"""

from __future__ import annotations

import math
import select
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import Config
from offboard.control.linalg import ZERO3, mat_mul, orthonormalize, rodrigues
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState
from offboard.frames import (
    R_enu_from_flu_of,
    R_ned_from_frd_of,
    frd_from_flu,
    matrix_from_euler_zyx,
    quat_wxyz_from_matrix,
    yaw_of_matrix,
)
from sim import telemetry
from sim.airframe import Airframe, AirframeRates
from sim.clock import Clock, RealTimePacer, WallClock
from sim.dynamics import PlantState
from sim.endpoint import Endpoint, EndpointSpec
from sim.ground import Ground, GroundParams, LandDetector
from sim.hold_controller import HoldController, HoldGains
from sim.params import ParamStore
from sim.personality import (
    AttitudeTargetReport,
    Battery,
    Behaviour,
    CommandContext,
    ExternalSetpoint,
)

MIN_INNER_HZ = 1000.0
# body-rate feed-forward is limited like PX4's MC_ROLLRATE_MAX / MC_PITCHRATE_MAX (220 deg/s) and
# MC_YAWRATE_MAX (200 deg/s): a physical vehicle cannot be asked for more
MAX_RATE_FRD_RAD_S = (math.radians(220.0), math.radians(220.0), math.radians(200.0))
GROUND_CHECK_MARGIN_M = 0.5  # step the plant inner period by inner period below this height


@dataclass(frozen=True)
class VehicleOptions:
    """How to run: personality 'px4' | 'ardupilot', spawn 'ground' | 'hover', lockstep or real
    time x speed_up, MAVLink ids, endpoint, signing key (32 bytes) and wall-clock behaviour."""

    personality: str = "px4"
    spawn: str = "ground"
    lockstep: bool = False
    speed_up: float = 1.0
    sysid: int = 1
    compid: int = 1
    endpoint: EndpointSpec = EndpointSpec("udp", ("127.0.0.1", 14580), ("127.0.0.1", 14540))
    signing_key: bytes | None = None
    lockstep_idle_s: float = 0.075
    status_interval_s: float = 5.0
    status_stream: object = None  # file for status lines; None = no status lines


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


def make_personality(name: str):
    if name == "px4":
        from sim.personality_px4 import Px4Personality

        return Px4Personality()
    if name == "ardupilot":
        from sim.personality_ardupilot import ArduPilotPersonality

        return ArduPilotPersonality()
    raise ValueError(f"unknown personality {name!r} (px4 or ardupilot)")


class Vehicle:
    """One simulated autopilot. `start()` opens the endpoint; `serve()` runs until `stop()`;
    usable as a context manager."""

    def __init__(self, cfg: Config, options: VehicleOptions, clock: Clock | None = None):
        self.cfg = cfg
        self.options = options
        self.clock = clock or WallClock()
        self.vp = VehicleParams.from_config(cfg)
        self.personality = make_personality(options.personality)
        self.counters: Counter[str] = Counter()
        self.params = ParamStore(self.personality.param_specs(options.sysid), self.personality.int_encoding)
        self.streams = telemetry.Streams(self.personality.default_streams_hz())

        inner_hz = max(cfg.rates.inner_hz, MIN_INNER_HZ)
        plant_hz = max(cfg.rates.plant_hz, inner_hz)
        plant_hz = inner_hz * max(1, round(plant_hz / inner_hz))
        self.rates_note = (
            ""
            if inner_hz == cfg.rates.inner_hz
            else (
                f"inner loop raised from {cfg.rates.inner_hz:g} Hz to {inner_hz:g} Hz (a rate loop below 1 kHz "
                "is unstable with these gains)"
            )
        )
        self.period_us = int(round(1e6 / cfg.rates.outer_hz))
        self.period_s = self.period_us * 1e-6

        pos0 = cfg.initial_position_enu_m
        yaw0 = cfg.initial_yaw_enu_rad
        if options.spawn == "hover":
            ground_z = pos0[2] - self.vp.ground_below_hover_m
            start = PlantState(tuple(pos0), ZERO3, matrix_from_euler_zyx(0.0, 0.0, yaw0), ZERO3)
            home_ned = (0.0, 0.0, self.vp.ground_below_hover_m)  # the take-off point under the spawn
            local_origin_enu = tuple(pos0)
        elif options.spawn == "ground":
            ground_z = 0.0
            start = PlantState((0.0, 0.0, 0.0), ZERO3, matrix_from_euler_zyx(0.0, 0.0, yaw0), ZERO3)
            home_ned = (0.0, 0.0, 0.0)
            local_origin_enu = (0.0, 0.0, 0.0)
        else:
            raise ValueError(f"unknown spawn {options.spawn!r} (ground or hover)")
        # The airframe flies in ENU relative to the local origin (LOCAL_NED origin); the config's
        # initial position is that origin for a hover spawn.
        self._origin_enu = local_origin_enu
        start = replace(start, pos_enu_m=tuple(start.pos_enu_m[i] - local_origin_enu[i] for i in range(3)))
        self.airframe = Airframe(cfg.plant, cfg.attitude, AirframeRates(inner_hz, plant_hz), start, 0.0)
        self.ground = Ground(GroundParams(ground_z - local_origin_enu[2]), cfg.plant.mass_kg, cfg.plant.gravity_m_s2)
        self.land_detector = LandDetector(self.ground.params, landed=options.spawn == "ground")
        self.hold = HoldController(cfg.plant.mass_kg, cfg.plant.gravity_m_s2, self.vp.hold, self.vp.max_thrust_n)
        self.home = telemetry.Home(self.vp.home_lat_deg, self.vp.home_lon_deg, self.vp.home_alt_m, home_ned)
        self.battery = Battery(self.vp.battery_capacity_mah)
        self.endpoint = Endpoint(options.endpoint, options.sysid, options.compid, options.signing_key)

        # flight state
        self.step_count = 0
        self.armed = False
        self.custom_mode = 0
        self.behaviour = Behaviour.IDLE
        self.hold_pos_enu_m = tuple(start.pos_enu_m)
        self.hold_yaw_enu_rad = yaw0
        self.takeoff_z_enu_m = 0.0
        self.takeoff_speed_m_s = 1.0
        self.land_speed_m_s = 0.7
        self.setpoint: ExternalSetpoint | None = None
        self.last_setpoint_us: int | None = None
        self._attitude_target = AttitudeTargetReport()
        self._last_thrust_norm = 0.0
        self._target_stale = True
        self.reset_counter = 0
        self.armed_at_us = 0
        self.disarmed_at_us: int | None = None
        self.landed_since_us: int | None = 0 if options.spawn == "ground" else None
        self.flew_since_arming = False
        self._last_cmd = AttitudeThrustCommand(0.0, self.airframe.x[6:15])
        self._rate_R_d = None  # the turning attitude reference of a rates-only setpoint
        self._stop = threading.Event()
        self._last_heartbeat_wall = -1e9
        self._last_status_wall = -1e9
        self._last_setpoint_wall = -1e9
        self._pacer = RealTimePacer(self.clock, 1.0 if options.lockstep else options.speed_up)
        self._realtime_active = False
        self.personality.spawn(self, options.spawn)
        self._started = False

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self) -> Vehicle:
        self.endpoint.start()
        self._pacer.anchor(self.sim_time_s)
        self._started = True
        return self

    def close(self) -> None:
        self.endpoint.close()

    def __enter__(self) -> Vehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.close()

    def stop(self) -> None:
        self._stop.set()

    def ready_line(self) -> str:
        timing = "lockstep" if self.options.lockstep else f"real time x{self.options.speed_up:g}"
        signed = ", signed" if self.options.signing_key else ""
        return (
            f"vehicle ready: {self.options.personality} {self.endpoint.describe()}, {timing}, "
            f"sysid {self.options.sysid}{signed}"
        )

    # ---- clocks -----------------------------------------------------------------------------
    @property
    def time_usec(self) -> int:
        return self.step_count * self.period_us

    @property
    def time_boot_ms(self) -> int:
        return (self.step_count * self.period_us) // 1000

    @property
    def sim_time_s(self) -> float:
        return self.step_count * self.period_s

    # ---- state views ------------------------------------------------------------------------
    @property
    def landed(self) -> bool:
        return self.land_detector.landed

    @property
    def landed_state(self) -> int:
        if self.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.behaviour is Behaviour.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if self.behaviour is Behaviour.LAND:
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def translational(self) -> TranslationalState:
        return self.airframe.translational()

    def pos_ned_m(self):
        x = self.airframe.x
        return (x[1], x[0], -x[2])

    def height_above_ground_m(self) -> float:
        return self.airframe.x[2] - self.ground.z_m

    def yaw_enu_rad(self) -> float:
        return yaw_of_matrix(self.airframe.x[6:15])

    @property
    def gps_fix(self) -> bool:
        return self.vp.gps_fix

    def sensors_present(self) -> int:
        """SYS_STATUS sensors. Without a GPS fix the local position is taken to come from an
        external source (motion capture, vision), reported as VISION_POSITION."""
        if self.gps_fix:
            return telemetry.SENSORS_PRESENT
        return telemetry.SENSORS_PRESENT | mav.MAV_SYS_STATUS_SENSOR_VISION_POSITION

    def sensors_health(self) -> int:
        """SYS_STATUS health: every present sensor healthy, but the GPS without a fix."""
        if self.gps_fix:
            return telemetry.SENSORS_PRESENT
        return self.sensors_present() & ~mav.MAV_SYS_STATUS_SENSOR_GPS

    def mode_name(self) -> str:
        return self.personality.mode_name(self.custom_mode)

    def setpoint_age_s(self) -> float:
        if self.last_setpoint_us is None:
            return math.inf
        return (self.time_usec - self.last_setpoint_us) * 1e-6

    def heartbeat_message(self):
        p = self.personality
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | p.base_mode_flags(self)
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, p.autopilot, base, self.custom_mode, status, 3)

    # ---- behaviours (called by personalities) ----------------------------------------------
    def enter(self, behaviour: Behaviour, hold_at_enu_m=None) -> None:
        """Switch what the core flies. The own-mode target is `hold_at_enu_m`, or where the vehicle
        stops (current position plus a braking distance). The position controller's integral is
        kept between its own modes (Hold, Takeoff, Land: one controller, as PX4's) and starts
        fresh when it takes over from the client or from idle."""
        x = self.airframe.x
        own = (Behaviour.HOLD, Behaviour.LAND, Behaviour.TAKEOFF, Behaviour.LEVEL_ALT_HOLD)
        if behaviour in own:
            if self.behaviour not in own:
                self.hold.reset()
            if hold_at_enu_m is not None:
                self.hold_pos_enu_m = tuple(hold_at_enu_m)
            else:
                self.hold_pos_enu_m = (x[0] + 0.3 * x[3], x[1] + 0.3 * x[4], x[2] + 0.3 * x[5])
            self.hold_yaw_enu_rad = self.yaw_enu_rad()
        self.behaviour = behaviour

    def set_armed(self, armed: bool, reason: str = "") -> None:
        if armed == self.armed:
            return
        self.armed = armed
        if not armed:
            self.disarmed_at_us = self.time_usec
        if armed:
            self.armed_at_us = self.time_usec
            self.flew_since_arming = not self.landed
            if self.landed:
                # home is where the vehicle arms on the ground, as PX4 and ArduPilot set it
                self.home = replace(self.home, pos_ned_m=self.pos_ned_m())
            self.hold.reset()
        self.counters["armed" if armed else "disarmed"] += 1
        if reason:
            self.statustext(mav.MAV_SEVERITY_INFO, reason)

    def statustext(self, severity: int, text: str) -> None:
        self.endpoint.send(mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    # ---- stepping ---------------------------------------------------------------------------
    def step(self) -> None:
        """One control period of simulated time: rules, command, plant, landed state, telemetry."""
        dt = self.period_s
        self.personality.tick(self)
        cmd = self._command(dt)
        in_contact = self._advance(cmd, dt)
        self.step_count += 1
        vertical_n = cmd.thrust_n * self.airframe.x[14]
        was_landed = self.landed
        self.land_detector.update(in_contact, vertical_n < self.ground.weight_n, dt)
        if self.landed and not was_landed:
            self.landed_since_us = self.time_usec
            self.personality.on_landed(self)
        elif was_landed and not self.landed:
            self.landed_since_us = None
            self.flew_since_arming = True
        thrust_norm = cmd.thrust_n / self.vp.max_thrust_n
        self.battery.update(thrust_norm, self.armed, dt)
        self._report_target(cmd, thrust_norm)
        self.personality.after_step(self)
        self._send_due()

    def _command(self, dt: float) -> AttitudeThrustCommand:
        x = self.airframe.x
        R_now = x[6:15]
        idle = AttitudeThrustCommand(0.0, R_now)
        if not self.armed:
            return idle
        b = self.behaviour
        state = self.airframe.translational()
        if b is Behaviour.EXTERNAL and self.setpoint is not None and self.setpoint.position is not None:
            if self.landed and not self._position_target_lifts():
                return idle
            return self.hold.update(state, self._position_reference(self.setpoint.position, dt), dt)
        if b is Behaviour.EXTERNAL and self.setpoint is not None:
            sp = self.setpoint
            if sp.R_enu_from_flu_d is not None:
                R_d = sp.R_enu_from_flu_d
                self._rate_R_d = None
            else:
                # body rates only: the attitude reference turns at the commanded rate, inner step
                # by inner step (see _advance), starting from the attitude of the moment
                if self._rate_R_d is None or self.landed:
                    self._rate_R_d = R_now
                R_d = self._rate_R_d
            if sp.thrust_n is not None:
                return AttitudeThrustCommand(sp.thrust_n, R_d, sp.rate_flu_rad_s_d)
            if self.landed and sp.climb_rate_m_s <= 0.0:
                return AttitudeThrustCommand(0.0, R_now)
            thrust = self.hold.vertical_thrust_n(x[5], sp.climb_rate_m_s, x[14], dt)
            return AttitudeThrustCommand(thrust, R_d, sp.rate_flu_rad_s_d)
        if b is Behaviour.LEVEL_ALT_HOLD:
            if self.landed:
                return idle
            R_d = matrix_from_euler_zyx(0.0, 0.0, self.hold_yaw_enu_rad)
            return AttitudeThrustCommand(self.hold.vertical_thrust_n(x[5], 0.0, x[14], dt), R_d)
        if b is Behaviour.HOLD:
            if self.landed:
                return idle
            ref = ReferenceSample(self.hold_pos_enu_m, ZERO3, ZERO3, self.hold_yaw_enu_rad)
            return self.hold.update(state, ref, dt)
        if b is Behaviour.TAKEOFF:
            zr = self.hold_pos_enu_m[2]
            z_next = min(self.takeoff_z_enu_m, max(zr, x[2] - 0.5) + self.takeoff_speed_m_s * dt)
            climbing = z_next < self.takeoff_z_enu_m
            self.hold_pos_enu_m = (self.hold_pos_enu_m[0], self.hold_pos_enu_m[1], z_next)
            ref = ReferenceSample(
                self.hold_pos_enu_m,
                (0.0, 0.0, self.takeoff_speed_m_s if climbing else 0.0),
                ZERO3,
                self.hold_yaw_enu_rad,
            )
            return self.hold.update(state, ref, dt)
        if b is Behaviour.LAND:
            if self.landed:
                return idle
            hp = self.hold_pos_enu_m
            ref = ReferenceSample((hp[0], hp[1], x[2]), (0.0, 0.0, -self.land_speed_m_s), ZERO3, self.hold_yaw_enu_rad)
            return self.hold.update(state, ref, dt)
        return idle

    def _position_reference(self, t, dt: float) -> ReferenceSample:
        """The hold controller's reference for a position target: per axis the target position,
        or (velocity control) the current position, and velocity likewise."""
        x = self.airframe.x
        pos = tuple(t.pos_enu_m[i] if t.pos_enu_m[i] is not None else x[i] for i in range(3))
        vel = tuple(
            t.vel_enu_m_s[i] if t.vel_enu_m_s[i] is not None else (0.0 if t.pos_enu_m[i] is not None else x[3 + i])
            for i in range(3)
        )
        acc = tuple(a if a is not None else 0.0 for a in t.acc_enu_m_s2)
        if t.yaw_enu_rad is not None:
            self.hold_yaw_enu_rad = t.yaw_enu_rad
        elif t.yaw_rate_rad_s is not None:
            self.hold_yaw_enu_rad += t.yaw_rate_rad_s * dt
        return ReferenceSample(pos, vel, acc, self.hold_yaw_enu_rad)

    def _position_target_lifts(self) -> bool:
        """On the ground, a position target flies only when it asks to go up."""
        t = self.setpoint.position
        z, vz = t.pos_enu_m[2], t.vel_enu_m_s[2]
        return (z is not None and z > self.airframe.x[2] + 0.05) or (z is None and vz is not None and vz > 0.0)

    def _advance(self, cmd: AttitudeThrustCommand, dt: float) -> bool:
        """Advance the airframe one control period with ground contact; True when touching."""
        af = self.airframe
        n = af.inner_steps_for(dt)
        x_before = af.x
        contact = False
        rate_only = (
            self.behaviour is Behaviour.EXTERNAL
            and self.setpoint is not None
            and self.setpoint.position is None
            and self.setpoint.R_enu_from_flu_d is None
            and self.armed
        )
        if rate_only:
            R_d = cmd.R_enu_from_flu_d
            turn = rodrigues(cmd.rate_flu_rad_s_d, 1.0 / af.rates.inner_hz)
            for _ in range(n):
                af.inner_step(AttitudeThrustCommand(cmd.thrust_n, R_d, cmd.rate_flu_rad_s_d))
                R_d = orthonormalize(mat_mul(R_d, turn))
                if self.ground.near(af.x, GROUND_CHECK_MARGIN_M):
                    af.x, c = self.ground.constrain(af.x, cmd.thrust_n)
                    contact = contact or c
            self._rate_R_d = R_d
        elif not self.ground.near(af.x, GROUND_CHECK_MARGIN_M + abs(af.x[5]) * dt * 2):
            af.advance(cmd, dt)
        else:
            for _ in range(n):
                af.inner_step(cmd)
                af.x, c = self.ground.constrain(af.x, cmd.thrust_n)
                contact = contact or c
        if not af.is_finite():
            # not reachable with the bounded commands accepted; never let NaN reach the wire:
            # the vehicle is put down on the ground below its last finite position, disarmed
            self.counters["non_finite_state"] += 1
            af.x = (
                x_before[0],
                x_before[1],
                self.ground.z_m,
                0.0,
                0.0,
                0.0,
                *matrix_from_euler_zyx(0.0, 0.0, yaw_of_matrix(x_before[6:15])),
                0.0,
                0.0,
                0.0,
            )
            af.attitude_adaptive = type(af.attitude_adaptive)()
            self.armed = False
            contact = True
        return contact

    def _report_target(self, cmd: AttitudeThrustCommand, thrust_norm: float) -> None:
        self._last_cmd = cmd
        self._last_thrust_norm = thrust_norm
        self._target_stale = True

    @property
    def attitude_target(self) -> AttitudeTargetReport:
        """What ATTITUDE_TARGET reports, converted only when asked (it is not sent every step)."""
        t = self._attitude_target
        if self._target_stale:
            cmd = self._last_cmd
            t.q_wxyz = quat_wxyz_from_matrix(R_ned_from_frd_of(cmd.R_enu_from_flu_d))
            t.rate_frd_rad_s = frd_from_flu(cmd.rate_flu_rad_s_d)
            t.thrust_norm = self._last_thrust_norm
            t.type_mask = self.setpoint.type_mask if (self.behaviour is Behaviour.EXTERNAL and self.setpoint) else 0
            self._target_stale = False
        return t

    # ---- telemetry --------------------------------------------------------------------------
    def _send_due(self) -> None:
        due = self.streams.due(self.time_usec)
        if not due:
            return
        snap = telemetry.Snapshot(self.airframe.x, self.home)
        self.endpoint.begin_batch()
        try:
            for mid in due:
                msg = telemetry.build(mid, self, snap)
                if msg is not None:
                    self.endpoint.send(msg)
                    if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                        self._last_heartbeat_wall = self.clock.monotonic()
        finally:
            self.endpoint.flush()

    def send_now(self, msg_id: int) -> bool:
        """Send one message now (REQUEST_MESSAGE); False when this vehicle cannot build it."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.endpoint.send(self.personality.autopilot_version(self))
            return True
        if not telemetry.can_build(msg_id):
            return False
        msg = telemetry.build(msg_id, self, telemetry.Snapshot(self.airframe.x, self.home))
        if msg is None:
            return False
        self.endpoint.send(msg)
        return True

    def ack(self, command: int, result: int, ctx_or_src, progress: int = 0) -> None:
        src_sys, src_comp = ctx_or_src
        self.endpoint.send(mav.MAVLink_command_ack_message(command, result, progress, 0, src_sys, src_comp))

    # ---- receiving --------------------------------------------------------------------------
    def _target_ok(self, target_system: int, target_component: int | None) -> bool:
        ok = target_system in (0, self.options.sysid) and (
            target_component is None or target_component in (0, self.options.compid)
        )
        if not ok:
            self.counters["wrong_target"] += 1
        return ok

    def handle(self, m) -> bool:
        """Act on one received message; True when it is a setpoint that advances lockstep."""
        try:
            return self._handle(m)
        except Exception as exc:  # a bug in a handler must not take the vehicle down
            self.counters["handler_error"] += 1
            self.counters[f"handler_error:{m.get_type()}:{type(exc).__name__}"] += 1
            return False

    def _handle(self, m) -> bool:
        kind = m.get_type()
        self.counters[f"rx:{kind}"] += 1
        if kind == "SET_ATTITUDE_TARGET":
            if not self._target_ok(m.target_system, m.target_component):
                return False
            return self.personality.on_attitude_target(self, m)
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._target_ok(m.target_system, m.target_component):
                return False
            if kind == "COMMAND_LONG":
                params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            else:
                params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
            ctx = CommandContext(m.command, params, m.get_srcSystem(), m.get_srcComponent())
            self._command_message(ctx)
            return False
        if kind == "SET_MODE":
            if not self._target_ok(m.target_system, None):
                return False
            self.personality.on_set_mode_message(
                self, m.base_mode, m.custom_mode, (m.get_srcSystem(), m.get_srcComponent())
            )
            return False
        if kind == "PARAM_REQUEST_LIST":
            if self._target_ok(m.target_system, m.target_component):
                for name in self.params.names():
                    self._send_param(name)
            return False
        if kind == "PARAM_REQUEST_READ":
            if self._target_ok(m.target_system, m.target_component):
                name = self.params.name_at(m.param_index) if m.param_index >= 0 else _param_name(m.param_id)
                if name is None or name not in self.params:
                    self.counters["param_unknown"] += 1
                else:
                    self._send_param(name)
            return False
        if kind == "PARAM_SET":
            if self._target_ok(m.target_system, m.target_component):
                self._param_set(_param_name(m.param_id), m.param_value, m.param_type)
            return False
        if kind == "REQUEST_DATA_STREAM":
            if self._target_ok(m.target_system, m.target_component):
                self.personality.on_request_data_stream(self, m.req_stream_id, m.req_message_rate, m.start_stop)
            return False
        if kind == "TIMESYNC":
            if m.tc1 == 0:
                self.endpoint.send(mav.MAVLink_timesync_message(self.time_usec * 1000, m.ts1))
            return False
        if kind == "HEARTBEAT":
            return False
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._target_ok(m.target_system, m.target_component):
                return False
            return self.personality.on_position_target(self, m)
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self.counters["unsupported_setpoint"] += 1
            return False
        self.counters["ignored_message"] += 1
        return False

    def _send_param(self, name: str) -> None:
        p = self.params
        self.endpoint.send(
            mav.MAVLink_param_value_message(
                name.encode(), p.wire_value(name), p.spec(name).param_type, len(p), p.index_of(name)
            )
        )

    def _param_set(self, name: str, wire_value: float, param_type: int) -> None:
        if name not in self.params:
            self.counters["param_unknown"] += 1
            return
        try:
            value = self.params.decode_wire(name, wire_value, param_type)
            self.params.set(name, value)
        except (ValueError, OverflowError):
            self.counters["param_bad_value"] += 1
        self._send_param(name)  # echo the value now in force, accepted or not
        self.personality.on_param_set(self, name)

    def _command_message(self, c: CommandContext) -> None:
        src = (c.source_system, c.source_component)
        p = c.params
        cmd = c.command
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) and 0 <= p[0] < 1 << 24 else -1
            buildable = msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION or telemetry.can_build(msg_id)
            self.ack(cmd, mav.MAV_RESULT_ACCEPTED if buildable else mav.MAV_RESULT_DENIED, src)
            if buildable:
                self.send_now(msg_id)
            return
        if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.ack(cmd, mav.MAV_RESULT_ACCEPTED, src)
            self.send_now(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            return
        if cmd == mav.MAV_CMD_GET_HOME_POSITION:
            self.ack(cmd, mav.MAV_RESULT_ACCEPTED, src)
            self.send_now(mav.MAVLINK_MSG_ID_HOME_POSITION)
            return
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = math.isfinite(p[0]) and math.isfinite(p[1]) and telemetry.can_build(int(p[0])) and p[1] >= -1
            if ok:
                self.streams.set_interval_us(int(p[0]), int(p[1]), self.time_usec)
            self.ack(cmd, mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED, src)
            return
        if cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            if math.isfinite(p[0]) and 0 <= p[0] < 1 << 24:
                mid = int(p[0])
                interval = self.streams.interval_us(mid) if telemetry.can_build(mid) else 0
                self.ack(cmd, mav.MAV_RESULT_ACCEPTED, src)
                self.endpoint.send(mav.MAVLink_message_interval_message(mid, interval))
            else:
                self.ack(cmd, mav.MAV_RESULT_DENIED, src)
            return
        result = self.personality.on_command(self, c)
        if result is None:
            self.counters["command_unsupported"] += 1
            result = mav.MAV_RESULT_UNSUPPORTED
        self.ack(cmd, result, src)

    # ---- the loop ---------------------------------------------------------------------------
    def poll(self, max_wait_s: float = 0.05) -> None:
        """Wait for input or the next due period (at most max_wait_s), then do what is due."""
        now = self.clock.monotonic()
        lockstep = self.options.lockstep
        idle = (now - self._last_setpoint_wall) > self.options.lockstep_idle_s
        realtime = (not lockstep) or idle
        if realtime and not self._realtime_active:
            self._pacer.anchor(self.sim_time_s)
        self._realtime_active = realtime
        if realtime:
            wait = self._pacer.seconds_until(self.sim_time_s + self.period_s)
        else:
            wait = self.options.lockstep_idle_s - (now - self._last_setpoint_wall)
        wait = max(0.0, min(wait, max_wait_s, 1.0 - (now - self._last_heartbeat_wall)))
        socks = self.endpoint.fileno_list()
        if socks:
            try:
                writers = socks[:1] if self.endpoint.backlog_bytes else []
                select.select(socks, writers, [], wait)
            except (OSError, ValueError):
                pass
        else:
            time.sleep(wait)
        self.endpoint.pump()
        for m in self.endpoint.receive():
            if self.handle(m) and lockstep:
                self._last_setpoint_wall = self.clock.monotonic()
                if self._realtime_active:
                    self._realtime_active = False
                self.step()
        if self._realtime_active:
            for _ in range(50):  # bounded catch-up, then read the socket again
                if not self._pacer.due(self.sim_time_s + self.period_s):
                    break
                self.step()
        now = self.clock.monotonic()
        if now - self._last_heartbeat_wall >= 1.0:
            self.endpoint.send(self.heartbeat_message())
            self._last_heartbeat_wall = now
        if self.options.status_stream is not None and now - self._last_status_wall >= self.options.status_interval_s:
            self._last_status_wall = now
            print(self.status_line(), file=self.options.status_stream, flush=True)

    def serve(self) -> None:
        """Run until stop() (from another thread or a signal handler)."""
        if not self._started:
            self.start()
        while not self._stop.is_set():
            try:
                self.poll()
            except Exception as exc:  # a bug must not silence the vehicle: count, say it once, go on
                self.counters["loop_error"] += 1
                if self.counters["loop_error"] == 1:
                    print(
                        f"vehicle: internal error ({type(exc).__name__}: {exc}); continuing",
                        file=sys.stderr,
                        flush=True,
                    )
                time.sleep(0.001)

    def status_line(self) -> str:
        n, e, d = (round(v, 2) + 0.0 for v in self.pos_ned_m())  # + 0.0: no "-0.00"
        bad = sum(
            v for k, v in self.endpoint.counters.items() if k in ("bad_data", "unknown_id") or k.startswith("rejected_")
        )
        return (
            f"vehicle: t={self.sim_time_s:.1f}s mode={self.mode_name()} armed={'yes' if self.armed else 'no'} "
            f"{'landed' if self.landed else 'in air'} pos_ned=({n:.2f}, {e:.2f}, {d:.2f}) m "
            f"rx={self.endpoint.counters['received']} rejected={bad}"
        )


def _param_name(param_id) -> str:
    if isinstance(param_id, (bytes, bytearray)):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).split("\x00", 1)[0]


def external_attitude(q_wxyz, rates_frd, ignore_mask: int):
    """(R_enu_from_flu_d or None, rate feed-forward FLU) from a MAVLink attitude (NED/FRD q) and
    body rates (FRD), per type_mask bit."""
    from offboard.frames import flu_from_frd, matrix_from_quat_wxyz
    from sim.personality import (
        TYPEMASK_ATTITUDE_IGNORE,
        TYPEMASK_PITCH_RATE_IGNORE,
        TYPEMASK_ROLL_RATE_IGNORE,
        TYPEMASK_YAW_RATE_IGNORE,
    )

    R = None
    if not ignore_mask & TYPEMASK_ATTITUDE_IGNORE:
        R = R_enu_from_flu_of(matrix_from_quat_wxyz(q_wxyz))
    lim = MAX_RATE_FRD_RAD_S
    r = (
        0.0 if ignore_mask & TYPEMASK_ROLL_RATE_IGNORE else max(-lim[0], min(lim[0], rates_frd[0])),
        0.0 if ignore_mask & TYPEMASK_PITCH_RATE_IGNORE else max(-lim[1], min(lim[1], rates_frd[1])),
        0.0 if ignore_mask & TYPEMASK_YAW_RATE_IGNORE else max(-lim[2], min(lim[2], rates_frd[2])),
    )
    return R, flu_from_frd(r)
