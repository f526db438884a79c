"""Typed, validated configuration from TOML (`configs/*.toml`), with presets.

A file holds base tables and a `[presets.NAME]` table per preset whose tables override the base
ones key by key (a preset with `extends = "OTHER"` overrides that preset's tables instead). Every
key is declared below with its type, unit and range: an unknown key, a missing key, a value of the
wrong type or outside its range, inverted bounds, or a trajectory that leaves the bounds are
rejected at load with the key's dotted path and the reason (`ConfigError`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from offboard import trajectory as traj
from offboard.control.attitude import AttitudeErrorForm, AttitudeParams
from offboard.control.barrier import BarrierForm, PositionBounds
from offboard.control.barrier_margin import least_margin_m
from offboard.control.compensation import ChannelLag, CompensationParams
from offboard.control.outer_loop import Method, OuterParams
from offboard.control.position import BacksteppingParams, NominalModel, PDParams
from offboard.control.thrust_attitude import ThrustLimits
from offboard.control.types import RobustForm
from offboard.plant_params import PlantParams, SinusoidalDisturbance

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper.toml"


class ConfigError(ValueError):
    """A configuration that cannot be flown; the message names the key and the reason."""


# ---- key declarations ----------------------------------------------------------------------


@dataclass(frozen=True)
class Key:
    kind: str  # "float", "vec3", "int", "bool", "str"
    check: str = ""  # "", "positive", "nonnegative", "unit" (0 < x < 1)
    choices: tuple[str, ...] = ()
    required: bool = True
    default: Any = None
    doc: str = ""
    minimum: float = -math.inf  # inclusive, on top of `check`
    maximum: float = math.inf  # inclusive


def _f(check="", doc="", required=True, default=None, minimum=-math.inf):
    return Key("float", check, (), required, default, doc, minimum)


def _r(lo: float, hi: float, default: float, doc: str) -> Key:
    """An optional float in [lo, hi] (a physically meaningful range)."""
    return Key("float", "", (), False, default, doc, lo, hi)


def _v(check="", doc="", required=True, default=None):
    return Key("vec3", check, (), required, default, doc)


def _s(choices, doc="", required=True, default=None):
    return Key("str", "", tuple(choices), required, default, doc)


def _b(doc="", required=True, default=None):
    return Key("bool", "", (), required, default, doc)


def _inner_loop_keys() -> dict[str, Key]:
    """[inner_loop]: the autopilot's identified inner loop (`offboard identify` writes it; see
    offboard/identify.py): per axis y = gain * G(s) e^(-delay s) u, G first order 1/(tau s + 1) or
    second order wn^2/(s^2 + 2 zeta wn s + wn^2); thrust: a_up = accel_per_norm * (T cos tilt -
    hover_thrust_norm) after delay and lag. All optional; the defaults are a generic fast loop."""
    keys: dict[str, Key] = {
        "source": Key("str", doc="the recording it was identified from", required=False, default="")
    }
    for axis in ("roll", "pitch", "yaw"):
        keys |= {
            f"{axis}_order": _s(["first", "second"], f"{axis} model order", required=False, default="first"),
            f"{axis}_delay_s": _f("nonnegative", "pure delay, s (0 to ~0.3)", required=False, default=0.0),
            f"{axis}_time_constant_s": _f("positive", "first order: tau, s (~0.01 to 3)", required=False, default=0.1),
            f"{axis}_natural_frequency_rad_s": _f(
                "positive", "second order: wn, rad/s (~1 to 120)", required=False, default=20.0
            ),
            f"{axis}_damping": _f("positive", "second order: zeta (~0.2 to 2)", required=False, default=0.7),
            f"{axis}_gain": _f("positive", "steady-state gain, rad/rad (~1)", required=False, default=1.0),
        }
    return keys | {
        "thrust_delay_s": _f("nonnegative", "thrust to vertical acceleration delay, s", required=False, default=0.0),
        "thrust_time_constant_s": _f("positive", "thrust lag, s", required=False, default=0.05),
        "thrust_accel_per_norm_m_s2": _f(
            "positive", "vertical acceleration per unit normalized thrust, m/s^2", required=False, default=19.6
        ),
        "hover_thrust_norm": _f("unit", "normalized thrust that hovers, (0, 1)", required=False, default=0.5),
    }


def _estimate_spectrum_keys() -> dict[str, Key]:
    """[vehicle] keys of the estimate error's filter shape (sim/estimate_error.py); the default,
    first-order, is the filter of estimate_error_time_constant_s, as before these keys."""
    return {
        "estimate_error_filter": _s(
            ["first-order", "second-order"],
            "the filter of the estimate's error: first-order (time constant estimate_error_time_constant_s) "
            "or second-order (estimate_error_corner_hz, estimate_error_damping), an EKF's smooth error",
            required=False,
            default="first-order",
        ),
        "estimate_error_corner_hz": _f(
            "positive", "natural (corner) frequency of the second-order error filter, Hz (~0.01 to 1)", False, 0.05
        ),
        "estimate_error_damping": _f(
            "positive",
            "damping ratio of the second-order error filter (~0.3 to 2; 1 = two first-order stages)",
            False,
            math.sqrt(0.5),
        ),
    }


def _identify_keys() -> dict[str, Key]:
    """[identify]: the excitation flight of `offboard identify --connect` (offboard/excitation.py):
    near hover, one channel at a time with rests between; the defaults keep a 1 kg SIH-like
    vehicle within ~0.3 m of the hover point (the stop radius is the guard)."""
    return {
        "rest_s": _r(0.5, 10.0, 2.0, "rest between excitations (the law alone), s"),
        "attitude_step_deg": _r(0.5, 10.0, 5.0, "roll / pitch step, deg (+ then -)"),
        "attitude_step_s": _r(0.2, 5.0, 1.0, "roll / pitch step length, s"),
        "yaw_step_deg": _r(5.0, 90.0, 30.0, "yaw step, deg (+ then -)"),
        "yaw_step_s": _r(0.5, 10.0, 3.0, "yaw step length, s"),
        "chirp_amplitude_deg": _r(0.5, 8.0, 3.0, "roll / pitch chirp amplitude, deg"),
        "chirp_start_hz": _r(0.05, 2.0, 0.2, "chirp start frequency, Hz"),
        "chirp_end_hz": _r(0.5, 10.0, 3.0, "chirp end frequency, Hz (above the start)"),
        "chirp_s": _r(2.0, 60.0, 10.0, "chirp length per axis, s"),
        "thrust_step_fraction": _r(0.01, 0.2, 0.05, "thrust step, fraction of the hover thrust (+ then -)"),
        "thrust_step_s": _r(0.2, 5.0, 1.5, "thrust step length, s"),
        "stop_radius_m": _r(
            0.1, 5.0, 0.5, "the excitation stops for good beyond this distance from the hover point, m"
        ),
    }


def _estimate_velocity_keys() -> dict[str, Key]:
    """[vehicle] keys of the velocity estimate's error coupled to the position's (sim/estimate_error.py;
    PX4 SIH's EKF: README, "A simulated vehicle that predicts real flights"); off by default."""
    return {
        "estimate_velocity_error": _s(
            ["true", "coupled"],
            "the velocity estimate: true, or coupled = off by e_p' + k e_p, the error whose integral, "
            "pulled towards GNSS at estimate_position_correction_per_s, is the position's (second-order only)",
            required=False,
            default="true",
        ),
        "estimate_position_correction_per_s": _v(
            "nonnegative",
            "k per ENU axis, 1/s: the rate at which the estimate's position is pulled towards GNSS "
            "(PX4 SIH: ~[1.17, 1.17, 0.43]; used by estimate_velocity_error = coupled)",
            required=False,
            default=(0.0, 0.0, 0.0),
        ),
        "estimate_velocity_noise_m_s": _f(
            "nonnegative",
            "RMS of the velocity estimate's own noise per axis, m/s (first order; PX4 SIH: ~0.06; 0 = off)",
            False,
            0.0,
        ),
        "estimate_velocity_noise_time_constant_s": _f(
            "positive", "time constant of the velocity estimate's own noise, s (~0.1 to 10)", False, 1.0
        ),
    }


def _check_estimate_velocity(v: dict, where: str) -> None:
    """The coupled velocity error needs the second order's state (its derivative is defined)."""
    if v["estimate_velocity_error"] == "coupled" and v["estimate_error_filter"] != "second-order":
        raise ConfigError(
            f"{where}vehicle.estimate_velocity_error: coupled needs estimate_error_filter = second-order, "
            f"got {v['estimate_error_filter']}"
        )


def _vehicle_prediction_keys() -> dict[str, Key]:
    """[vehicle] keys of a simulated vehicle that imitates a real one (sim/inner_loop_model.py,
    sim/estimate_error.py); all optional, off by default."""
    return {
        "inner_loop": _s(
            ["auto", "paper", "identified"],
            "the simulated inner loop: paper = the paper's attitude law; identified = the [inner_loop] "
            "table's delays and lags; auto = identified when the config has an [inner_loop] table",
            required=False,
            default="auto",
        ),
        "estimate_error_horizontal_m": _f(
            "nonnegative", "RMS of the estimate's error per horizontal axis, m (0 = off; ~0 to 1)", False, 0.0
        ),
        "estimate_error_vertical_m": _f(
            "nonnegative", "RMS of the estimate's vertical error, m (0 = off; ~0 to 2)", False, 0.0
        ),
        "estimate_error_time_constant_s": _f(
            "positive", "time constant of the filter the error's white noise goes through, s (~0.1 to 30)", False, 1.0
        ),
        **_estimate_spectrum_keys(),
        **_estimate_velocity_keys(),
        "estimate_lag_s": _f(
            "nonnegative", "the estimate is the truth this long ago, s (0 = off; ~0 to 0.2)", False, 0.0
        ),
        "estimate_seed": Key("int", "nonnegative", (), False, 0, "seed of the estimate's error (reproducible)"),
        "estimate_velocity_bias_m_s": _v(
            "",
            "constant error of the velocity estimate, ENU m/s, added to the reported velocity only (the "
            "position estimate is not its integral; ArduPilot SITL's EKF: ~[0.011, -0.016, 0]; 0 = off)",
            required=False,
            default=(0.0, 0.0, 0.0),
        ),
    }


def _compensation_keys() -> dict[str, Key]:
    """[compensation]: the outer loop's model of the autopilot's attitude loop
    (offboard/control/compensation.py), taken from the [inner_loop] table; all optional, off."""
    return {
        "enabled": _b("compensate the [inner_loop] table's delays and lags in the outer loop", False, False),
        "predict_delay": _b("evaluate the law on the state predicted over the delay", False, True),
        "invert_lag": _b(
            "one backstepping step through the lag (PX4: it ignores roll/pitch rate feed-forward)", False, True
        ),
        "rate_feedforward": _b(
            "send the commanded attitude's body rate (ArduPilot follows it: then invert_lag = false)", False, False
        ),
        "lag_gain": _f("positive", "K3 T: how fast the model's acceleration error decays (~0.5 to 2)", False, 1.0),
        "observer_time_constant_s": _f(
            "positive", "of the observer of the acceleration the model does not explain, s (~0.1 to 5)", False, 0.5
        ),
        "velocity_crossover_s": _f(
            "nonnegative",
            "damp on the position estimate's derivative below ~1/(2 pi this) and on the autopilot's velocity "
            "above, s (0 = the velocity as reported; ~0.1 to 30)",
            False,
            0.0,
        ),
    }


SCHEMA: dict[str, dict[str, Key]] = {
    "scenario": {
        "duration_s": _f("positive", "flight length, s"),
        "trajectory": _s(["paper", "hover", "circle", "figure_eight"], "reference kind"),
        "initial_position_m": _v("", "initial position, ENU m"),
        "initial_yaw_deg": _f("", "initial heading, ENU deg", required=False, default=0.0),
    },
    "trajectory": {
        # paper: 2 sin 0.5t, 1.5 cos 0.5t, atan 0.1t, 0.1 sin 0.1t; circle/figure-eight use
        # center/radius/half sizes; unused keys for a kind are allowed but ignored.
        "amplitude_x_m": _f("", "paper: x amplitude, m", required=False, default=2.0),
        "amplitude_y_m": _f("", "paper: y amplitude, m", required=False, default=1.5),
        "omega_rad_s": _f("", "paper / circle / figure-eight: angular rate, rad/s", required=False, default=0.5),
        "amplitude_z_m": _f("", "paper: z = amplitude atan(rate t), m", required=False, default=1.0),
        "rate_z_1_s": _f("", "paper: the rate in z's atan, 1/s", required=False, default=0.1),
        "yaw_amplitude_rad": _f("", "paper: yaw amplitude, rad", required=False, default=0.1),
        "yaw_omega_rad_s": _f("", "paper: yaw angular rate, rad/s", required=False, default=0.1),
        "center_m": _v("", "hover / circle / figure-eight: center, ENU m", required=False, default=(0.0, 0.0, 1.0)),
        "radius_m": _f("positive", "circle: radius, m", required=False, default=1.0),
        "half_length_m": _f("positive", "figure-eight: half length, m", required=False, default=1.5),
        "half_width_m": _f("positive", "figure-eight: half width, m", required=False, default=1.0),
        "yaw_deg": _f("", "hover / circle / figure-eight: heading, ENU deg", required=False, default=0.0),
    },
    "bounds": {
        "lower_m": _v("", "lower position bounds, ENU m, relative to the take-off point"),
        "upper_m": _v("", "upper position bounds, ENU m"),
        "form": _s([f.value for f in BarrierForm], "barrier form (centered fixes erratum 2)"),
    },
    "model": {
        "mass_kg": _f("positive", "the controller's nominal mass, kg"),
        "inertia_kg_m2": _v("positive", "nominal diag(J), FLU, kg m^2"),
        "drag_kg_s": _v("nonnegative", "nominal diag(A), N per m/s"),
        "gravity_m_s2": _f("positive", "gravity, m/s^2"),
    },
    "plant": {
        "mass_kg": _f("positive", "true mass, kg"),
        "inertia_kg_m2": _v("positive", "true diag(J), FLU, kg m^2"),
        "drag_kg_s": _v("nonnegative", "true diag(A), N per m/s"),
        "force_disturbance_bias_n": _v("", "constant part of the force disturbance, ENU N"),
        "force_disturbance_amplitude_n": _v("", "sinusoidal part, N"),
        "force_disturbance_omega_rad_s": _f("nonnegative", "its angular frequency, rad/s"),
        "force_disturbance_phase_rad": _f("", "its phase at t = 0, rad", required=False, default=0.0),
        "torque_disturbance_bias_n_m": _v("", "constant part of the torque disturbance, FLU N m"),
        "torque_disturbance_amplitude_n_m": _v("", "sinusoidal part, N m"),
        "torque_disturbance_omega_rad_s": _f("nonnegative", "its angular frequency, rad/s"),
        "torque_disturbance_phase_rad": _f("", "its phase at t = 0, rad", required=False, default=0.0),
    },
    "limits": {
        "max_tilt_deg": _f("positive", "largest tilt the outer loop commands, deg (< 90)"),
        "thrust_min_n": _f("positive", "smallest collective thrust command, N"),
        "thrust_max_n": _f("positive", "largest collective thrust command, N"),
    },
    "rates": {
        "outer_hz": _f("positive", "position-law rate (the offboard setpoint rate), Hz"),
        "inner_hz": _f("positive", "attitude-law rate, Hz"),
        "plant_hz": _f("positive", "plant integrator rate (RK4), multiple of inner_hz, Hz"),
    },
    "position": {
        "k1": _v("positive", "1/s"),
        "k2": _v("positive", "1/s"),
        "adapt_lambda": _f("nonnegative", "bound-estimate rate lambda_p, 1/s"),
        "adapt_sigma": _f("positive", "robust-term smoothing sigma_p, m/s"),
        "robust_form": _s([f.value for f in RobustForm]),
        "disturbance_gain": _v("nonnegative", "disturbance-estimate gain, 1/s^2 (0 = off)"),
        "disturbance_max_m_s2": _f("positive", "projection bound of the disturbance estimate, m/s^2"),
        "thrust_gain": _f(
            "nonnegative",
            "gain of the online hover-thrust (thrust effectiveness) estimate, s^3/m^2 (0 = off; ~0.001 to 0.05; "
            "with the vertical disturbance_gain 0)",
            required=False,
            default=0.0,
        ),
        "barrier_cross_weight": _f(
            "positive",
            "c >= 1: the barrier's cross term -H eps1 / c, so a sampled loop holds it nearer a bound "
            "(offboard/control/barrier_margin.py; 1 = the paper's), dimensionless",
            required=False,
            default=1.0,
            minimum=1.0,
        ),
        "thrust_scale_min": _f(
            "positive", "lowest thrust effectiveness it may learn, ratio (1 = as assumed)", False, 0.7
        ),
        "thrust_scale_max": _f("positive", "highest thrust effectiveness it may learn, ratio", False, 1.4),
    },
    "pd": {
        "kp": _v("positive", "1/s^2"),
        "kd": _v("positive", "1/s"),
    },
    "attitude": {
        "k3": _v("positive", "N m per unit attitude error"),
        "k4": _v("positive", "N m s/rad"),
        "adapt_lambda": _f("nonnegative", "lambda_a, 1/s"),
        "adapt_sigma": _f("positive", "sigma_a, rad/s"),
        "error_form": _s([f.value for f in AttitudeErrorForm]),
        "robust_form": _s([f.value for f in RobustForm]),
        "disturbance_gain": _v("nonnegative", "torque-disturbance estimate gain, 1/s (0 = off)"),
        "disturbance_cross": _f("nonnegative", "weight of e_R in its update, 1/s"),
        "disturbance_max_n_m": _f("positive", "projection bound of the torque-disturbance estimate, N m"),
        "disturbance_freeze_error": _f(
            "positive",
            "hold the torque estimate while |e_R| (dimensionless) exceeds this (default: never)",
            required=False,
            default=math.inf,
        ),
    },
    "vehicle": {
        # the simulated vehicle's hardware, the thing a real autopilot has and the controller
        # only models: normalized thrust 1.0 = max_thrust_n
        "max_thrust_n": _f("positive", "thrust at normalized thrust 1.0, N (true vehicle)"),
        # owned by the simulated vehicle (sim/): all optional, defaults as documented
        "ground_below_hover_m": _f(
            "positive", "--spawn hover: ground this far below the initial position, m", required=False, default=5.0
        ),
        "home_lat_deg": _f("", "home latitude, deg (PX4 SITL's default)", required=False, default=47.397742),
        "home_lon_deg": _f("", "home longitude, deg", required=False, default=8.545594),
        "home_alt_m": _f("", "home altitude AMSL, m", required=False, default=488.0),
        "hold_kp": _v("positive", "own-mode position gain, 1/s^2 (ENU axes)", required=False, default=(2.0, 2.0, 4.0)),
        "hold_kd": _v("positive", "own-mode velocity gain, 1/s", required=False, default=(2.5, 2.5, 4.0)),
        "hold_ki": _v("nonnegative", "own-mode integral gain, 1/s^3", required=False, default=(0.5, 0.5, 2.0)),
        "hold_max_tilt_deg": _f("positive", "own-mode tilt limit, deg", required=False, default=35.0),
        "battery_capacity_mah": _f("positive", "simulated battery capacity, mAh", required=False, default=5000.0),
        "gps_fix": _b(
            "false: no GPS fix (indoors); local position still comes from an external source",
            required=False,
            default=True,
        ),
        **_vehicle_prediction_keys(),
    },
    "runner": {
        # the offboard runner (offboard fly / offboard sim); everything but hover_thrust_norm is
        # optional with the default shown
        "hover_thrust_norm": _f("unit", "normalized thrust the controller assumes hovers model.mass_kg"),
        "hover_thrust_source": _s(
            ["config", "vehicle"],
            "vehicle: read MPC_THR_HOVER / MOT_THST_HOVER when the vehicle has it, else hover_thrust_norm",
            required=False,
            default="vehicle",
        ),
        "telemetry_max_age_s": _f(
            "positive", "failsafe when no fresh state for this long, s", required=False, default=0.2
        ),
        "heartbeat_timeout_s": _f(
            "positive",
            "failsafe when no vehicle HEARTBEAT for this long, s (at "
            "most 0.5 s when the vehicle agrees to send 10 Hz heartbeats)",
            required=False,
            default=2.0,
        ),
        "connect_timeout_s": _f(
            "positive", "wait this long for the link and the first HEARTBEAT, s", required=False, default=10.0
        ),
        "position_timeout_s": _f(
            "positive",
            "wait this long for a valid local position, s (ArduPilot SITL needs ~40 s for its EKF origin)",
            required=False,
            default=90.0,
        ),
        "ready_timeout_s": _f(
            "positive",
            "wait this long for the vehicle to report it can arm (pre-arm checks, estimator), s; "
            "then give up with its reason",
            required=False,
            default=60.0,
            minimum=1.0,
        ),
        "prestream_s": _f(
            "positive",
            "stream setpoints this long before arming / the mode switch, s (>= 1: autopilots want a live stream first)",
            required=False,
            default=1.0,
            minimum=1.0,
        ),
        "origin_altitude_m": _f(
            "",
            "height of the scenario origin above the take-off point, m (a "
            "vehicle starting landed takes off to initial_position_m + this)",
            required=False,
            default=0.0,
        ),
        "airborne_anchor": _s(
            ["vehicle", "home"],
            "a vehicle already flying: vehicle = it is at "
            "initial_position_m; home = the origin is HOME_POSITION + origin_altitude_m",
            required=False,
            default="vehicle",
        ),
        "transfer_speed_m_s": _f(
            "positive",
            "peak speed of the take-off / transfer to the initial position, m/s",
            required=False,
            default=0.75,
        ),
        "settle_tolerance_m": _f(
            "positive", "position error at which the transfer counts as settled, m", required=False, default=0.05
        ),
        "settle_timeout_s": _f(
            "positive", "longest wait for settling after the transfer, s", required=False, default=5.0
        ),
        "blend_s": _f(
            "nonnegative",
            "blend from the initial position into the reference over this "
            "time, s (0: the scenario as configured, with its initial error)",
            required=False,
            default=0.0,
        ),
        "end_action": _s(["hold", "land"], "after the flight", required=False, default="land"),
        "failsafe_action": _s(
            ["hold", "land", "stop_streaming"],
            "on a failsafe (a lost link or a pilot's mode change always stops streaming)",
            required=False,
            default="hold",
        ),
        "land_timeout_s": _f("positive", "longest wait for landed and disarmed, s", required=False, default=60.0),
    },
    "inner_loop": _inner_loop_keys(),
    "compensation": _compensation_keys(),
    "identify": _identify_keys(),
}


# ---- ranges ----------------------------------------------------------------------------------
# Every numeric key's physically meaningful range (inclusive, on top of its `check`): what any
# multirotor this controller could fly can have (10 g to 500 kg, up to an hour of flight, rates a
# process can keep). They make bad input a ConfigError instead of an overflow, a hang (an
# hour-long duration bounds validation's sampling of the reference to 360 000 samples; rates
# bound the work of one simulated period) or a vehicle that cannot fly. `_apply_ranges` adds
# each to its key's doc; tests/hostile/test_bad_input.py checks that every numeric key has one
# and that none refuses a shipped preset.
_AXES = ("roll", "pitch", "yaw")
RANGES: dict[str, tuple[float, float]] = {
    "scenario.duration_s": (0.01, 3600.0),
    "scenario.initial_position_m": (-1000.0, 1000.0),
    "scenario.initial_yaw_deg": (-360.0, 360.0),
    "trajectory.amplitude_x_m": (-100.0, 100.0),
    "trajectory.amplitude_y_m": (-100.0, 100.0),
    "trajectory.omega_rad_s": (-10.0, 10.0),
    "trajectory.amplitude_z_m": (-100.0, 100.0),
    "trajectory.rate_z_1_s": (-10.0, 10.0),
    "trajectory.yaw_amplitude_rad": (-math.pi, math.pi),
    "trajectory.yaw_omega_rad_s": (-10.0, 10.0),
    "trajectory.center_m": (-1000.0, 1000.0),
    "trajectory.radius_m": (0.01, 100.0),
    "trajectory.half_length_m": (0.01, 100.0),
    "trajectory.half_width_m": (0.01, 100.0),
    "trajectory.yaw_deg": (-360.0, 360.0),
    "bounds.lower_m": (-1000.0, 1000.0),
    "bounds.upper_m": (-1000.0, 1000.0),
    "model.mass_kg": (0.01, 500.0),
    "model.inertia_kg_m2": (1e-6, 1000.0),
    "model.drag_kg_s": (0.0, 100.0),
    "model.gravity_m_s2": (1.0, 30.0),
    "plant.mass_kg": (0.01, 500.0),
    "plant.inertia_kg_m2": (1e-6, 1000.0),
    "plant.drag_kg_s": (0.0, 100.0),
    "plant.force_disturbance_bias_n": (-10000.0, 10000.0),
    "plant.force_disturbance_amplitude_n": (-10000.0, 10000.0),
    "plant.force_disturbance_omega_rad_s": (0.0, 1000.0),
    "plant.force_disturbance_phase_rad": (-2 * math.pi, 2 * math.pi),
    "plant.torque_disturbance_bias_n_m": (-1000.0, 1000.0),
    "plant.torque_disturbance_amplitude_n_m": (-1000.0, 1000.0),
    "plant.torque_disturbance_omega_rad_s": (0.0, 1000.0),
    "plant.torque_disturbance_phase_rad": (-2 * math.pi, 2 * math.pi),
    "limits.max_tilt_deg": (1.0, 89.0),
    "limits.thrust_min_n": (0.001, 20000.0),
    "limits.thrust_max_n": (0.01, 20000.0),
    "rates.outer_hz": (1.0, 1000.0),
    "rates.inner_hz": (1.0, 10000.0),
    "rates.plant_hz": (1.0, 10000.0),
    "position.k1": (0.001, 1000.0),
    "position.k2": (0.001, 1000.0),
    "position.adapt_lambda": (0.0, 1000.0),
    "position.adapt_sigma": (1e-6, 100.0),
    "position.disturbance_gain": (0.0, 100000.0),
    "position.disturbance_max_m_s2": (0.001, 100.0),
    "position.thrust_gain": (0.0, 10.0),
    "position.barrier_cross_weight": (1.0, 10000.0),
    "position.thrust_scale_min": (0.1, 1.0),
    "position.thrust_scale_max": (1.0, 10.0),
    "pd.kp": (0.001, 100000.0),
    "pd.kd": (0.001, 1000.0),
    "attitude.k3": (1e-6, 10000.0),
    "attitude.k4": (1e-6, 1000.0),
    "attitude.adapt_lambda": (0.0, 1000.0),
    "attitude.adapt_sigma": (1e-6, 100.0),
    "attitude.disturbance_gain": (0.0, 10000.0),
    "attitude.disturbance_cross": (0.0, 10000.0),
    "attitude.disturbance_max_n_m": (1e-6, 100.0),
    "attitude.disturbance_freeze_error": (1e-6, 10.0),
    "vehicle.max_thrust_n": (0.1, 20000.0),
    "vehicle.ground_below_hover_m": (0.1, 1000.0),
    "vehicle.home_lat_deg": (-90.0, 90.0),
    "vehicle.home_lon_deg": (-180.0, 180.0),
    "vehicle.home_alt_m": (-500.0, 10000.0),
    "vehicle.hold_kp": (0.001, 1000.0),
    "vehicle.hold_kd": (0.001, 1000.0),
    "vehicle.hold_ki": (0.0, 1000.0),
    "vehicle.hold_max_tilt_deg": (1.0, 89.0),
    "vehicle.battery_capacity_mah": (1.0, 1e6),
    "vehicle.estimate_error_horizontal_m": (0.0, 100.0),
    "vehicle.estimate_error_vertical_m": (0.0, 100.0),
    "vehicle.estimate_error_time_constant_s": (0.001, 1000.0),
    "vehicle.estimate_error_corner_hz": (1e-4, 100.0),
    "vehicle.estimate_error_damping": (0.01, 10.0),
    "vehicle.estimate_position_correction_per_s": (0.0, 100.0),
    "vehicle.estimate_velocity_noise_m_s": (0.0, 10.0),
    "vehicle.estimate_velocity_noise_time_constant_s": (0.001, 1000.0),
    "vehicle.estimate_lag_s": (0.0, 2.0),
    "vehicle.estimate_seed": (0, 2**63 - 1),
    "vehicle.estimate_velocity_bias_m_s": (-10.0, 10.0),
    "runner.hover_thrust_norm": (0.01, 0.99),
    "runner.telemetry_max_age_s": (0.001, 10.0),
    "runner.heartbeat_timeout_s": (0.01, 60.0),
    "runner.connect_timeout_s": (0.01, 3600.0),
    "runner.position_timeout_s": (0.01, 3600.0),
    "runner.ready_timeout_s": (1.0, 3600.0),
    "runner.prestream_s": (1.0, 60.0),
    "runner.origin_altitude_m": (-100.0, 1000.0),
    "runner.transfer_speed_m_s": (0.01, 20.0),
    "runner.settle_tolerance_m": (0.001, 10.0),
    "runner.settle_timeout_s": (0.01, 600.0),
    "runner.blend_s": (0.0, 600.0),
    "runner.land_timeout_s": (0.01, 3600.0),
    **{f"inner_loop.{a}_delay_s": (0.0, 2.0) for a in _AXES},
    **{f"inner_loop.{a}_time_constant_s": (1e-4, 10.0) for a in _AXES},
    **{f"inner_loop.{a}_natural_frequency_rad_s": (0.01, 1000.0) for a in _AXES},
    **{f"inner_loop.{a}_damping": (0.01, 10.0) for a in _AXES},
    **{f"inner_loop.{a}_gain": (0.01, 10.0) for a in _AXES},
    "inner_loop.thrust_delay_s": (0.0, 2.0),
    "inner_loop.thrust_time_constant_s": (1e-4, 10.0),
    "inner_loop.thrust_accel_per_norm_m_s2": (0.1, 1000.0),
    "inner_loop.hover_thrust_norm": (0.01, 0.99),
    "compensation.lag_gain": (0.001, 100.0),
    "compensation.observer_time_constant_s": (0.001, 100.0),
    "compensation.velocity_crossover_s": (0.0, 100.0),
}


def _apply_ranges() -> None:
    """Each RANGES entry into its key (minimum, maximum) and its doc ("range LO to HI")."""
    for dotted, (lo, hi) in RANGES.items():
        section, name = dotted.split(".")
        key = SCHEMA[section][name]
        doc = f"{key.doc}; range {lo:g} to {hi:g}" if key.doc else f"range {lo:g} to {hi:g}"
        SCHEMA[section][name] = replace(key, minimum=max(lo, key.minimum), maximum=min(hi, key.maximum), doc=doc)


_apply_ranges()


# ---- parsing ---------------------------------------------------------------------------------


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _coerce(path: str, key: Key, value: Any) -> Any:
    if key.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        v = _as_float(path, value)
        if not math.isfinite(v):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        _range(path, key, (v,))
        return v
    if key.kind == "vec3":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * 3
        if (
            not isinstance(value, list)
            or len(value) != 3
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in value)
        ):
            raise ConfigError(f"{path}: expected a number or a list of 3 numbers, got {value!r}")
        v3 = tuple(_as_float(path, x) for x in value)
        if not all(math.isfinite(x) for x in v3):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        _range(path, key, v3)
        return v3
    if key.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        _range(path, key, (value,))
        return value
    if key.kind == "str":
        if not isinstance(value, str) or (key.choices and value not in key.choices):
            raise ConfigError(f"{path}: expected one of {list(key.choices)}, got {value!r}")
        return value
    if key.kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    raise AssertionError(key.kind)


def _as_float(path: str, value: int | float) -> float:
    """float(value); an integer too large for a float (TOML allows 64-bit) is out of range."""
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(f"{path}: too large, got an integer of {len(str(abs(value)))} digits") from None


def _range(path: str, key: Key, values) -> None:
    if key.check == "positive" and not all(x > 0 for x in values):
        raise ConfigError(f"{path}: must be > 0, got {values if len(values) > 1 else values[0]}")
    if key.check == "nonnegative" and not all(x >= 0 for x in values):
        raise ConfigError(f"{path}: must be >= 0, got {values if len(values) > 1 else values[0]}")
    if key.check == "unit" and not all(0 < x < 1 for x in values):
        raise ConfigError(f"{path}: must be in (0, 1), got {values[0]}")
    if not all(x >= key.minimum for x in values):
        raise ConfigError(f"{path}: must be >= {key.minimum:g}, got {values if len(values) > 1 else values[0]}")
    if not all(x <= key.maximum for x in values):
        raise ConfigError(f"{path}: must be <= {key.maximum:g}, got {values if len(values) > 1 else values[0]}")


def _validate_tables(raw: dict, where: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for section, value in raw.items():
        if section not in SCHEMA:
            raise ConfigError(f"{where}{section}: unknown section (known: {', '.join(SCHEMA)})")
        if not isinstance(value, dict):
            raise ConfigError(f"{where}{section}: expected a table")
        keys = SCHEMA[section]
        for k in value:
            if k not in keys:
                raise ConfigError(f"{where}{section}.{k}: unknown key (known: {', '.join(keys)})")
    for section, keys in SCHEMA.items():
        table = raw.get(section, {})
        parsed = {}
        for k, key in keys.items():
            path = f"{where}{section}.{k}"
            if k in table:
                parsed[k] = _coerce(path, key, table[k])
            elif key.required:
                raise ConfigError(f"{path}: missing")
            else:
                parsed[k] = key.default
        out[section] = parsed
    return out


@dataclass(frozen=True)
class Rates:
    outer_hz: float
    inner_hz: float
    plant_hz: float


@dataclass(frozen=True)
class Config:
    """A loaded preset. `tables` keeps the validated raw values (for records and the runner)."""

    path: str
    preset: str
    duration_s: float
    reference: traj.Reference
    initial_position_enu_m: tuple[float, float, float]
    initial_yaw_enu_rad: float
    bounds: PositionBounds
    model: NominalModel
    plant: PlantParams
    limits: ThrustLimits
    rates: Rates
    backstepping: BacksteppingParams
    pd: PDParams
    attitude: AttitudeParams
    tables: dict = field(repr=False, default_factory=dict)
    given_sections: frozenset[str] = frozenset()  # the tables the file, preset or overrides gave
    compensation: CompensationParams | None = None  # the autopilot's loop in the outer loop (None: off)

    def outer_params(self, method: Method) -> OuterParams:
        return OuterParams(method, self.bounds, self.model, self.backstepping, self.pd, self.limits)

    def with_plant(self, **changes) -> Config:
        """A copy with true-plant fields replaced (for robustness studies)."""
        return replace(self, plant=replace(self.plant, **changes))


def _reference(t: dict) -> traj.Reference:
    kind = t["scenario"]["trajectory"]
    tr = t["trajectory"]
    if kind == "paper":
        return traj.PaperTrajectory(
            tr["amplitude_x_m"],
            tr["amplitude_y_m"],
            tr["omega_rad_s"],
            tr["amplitude_z_m"],
            tr["rate_z_1_s"],
            tr["yaw_amplitude_rad"],
            tr["yaw_omega_rad_s"],
        )
    if kind == "hover":
        return traj.Hover(tr["center_m"], math.radians(tr["yaw_deg"]))
    if kind == "circle":
        return traj.Circle(tr["center_m"], tr["radius_m"], tr["omega_rad_s"], math.radians(tr["yaw_deg"]))
    return traj.FigureEight(
        tr["center_m"], tr["half_length_m"], tr["half_width_m"], tr["omega_rad_s"], math.radians(tr["yaw_deg"])
    )


MAX_CONFIG_BYTES = 1 << 20  # a config is a few kB; anything larger is not one (and would be slow to parse)


def _read(path: Path) -> dict:
    """The file's TOML, checked first: a regular file (not a directory, a FIFO that would block
    or a device), at most MAX_CONFIG_BYTES, UTF-8; every failure is a ConfigError."""
    try:
        if not path.exists():
            raise ConfigError(f"{path}: no such config file")
        if not path.is_file():
            raise ConfigError(f"{path}: not a regular file (a config is a TOML file)")
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: larger than {MAX_CONFIG_BYTES} bytes: not a config")
        with open(path, "rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}): not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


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


def load(
    path: str | Path = DEFAULT_CONFIG,
    preset: str | None = None,
    overrides: dict | None = None,
    barrier_law: bool = True,
) -> Config:
    """Load and validate `preset` of the file (the file's `default_preset` when None), then apply
    `overrides` ({section: {key: value}}), validated like the file. barrier_law False: the flight
    will not fly our barrier law (`--baseline position`), so its margin is not checked."""
    path = Path(path)
    name, tables = _preset_tables(path, _read(path), preset, overrides)
    where = f"{path.name}[{name}] "
    t = _validate_tables(tables, where)
    bounds = _bounds(t["bounds"], where)
    _check_limits_and_rates(t["limits"], t["rates"], where)
    _check_estimate_velocity(t["vehicle"], where)
    reference = _reference(t)
    _check_inside_bounds(reference, bounds, t["scenario"], where)
    if barrier_law:
        _check_barrier_margin(reference, bounds, t, frozenset(tables), t["scenario"]["duration_s"], where)
    sc, m, lim, r = t["scenario"], t["model"], t["limits"], t["rates"]
    return Config(
        path=str(path),
        preset=name,
        duration_s=sc["duration_s"],
        reference=reference,
        initial_position_enu_m=sc["initial_position_m"],
        initial_yaw_enu_rad=math.radians(sc["initial_yaw_deg"]),
        bounds=bounds,
        model=NominalModel(m["mass_kg"], m["drag_kg_s"], m["gravity_m_s2"]),
        plant=_plant(t["plant"], m["gravity_m_s2"]),
        limits=ThrustLimits(math.radians(lim["max_tilt_deg"]), lim["thrust_min_n"], lim["thrust_max_n"]),
        rates=Rates(r["outer_hz"], r["inner_hz"], r["plant_hz"]),
        backstepping=_backstepping(t["position"], where),
        pd=PDParams(t["pd"]["kp"], t["pd"]["kd"]),
        attitude=_attitude(t["attitude"], m["inertia_kg_m2"]),
        tables=t,
        given_sections=frozenset(tables),
        compensation=_compensation(t, frozenset(tables), where),
    )


def _preset_tables(path: Path, raw: dict, preset: str | None, overrides: dict | None) -> tuple[str, dict]:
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
        for layer in _preset_chain(path, presets, name):
            tables = _deep_merge(tables, layer)
    if overrides:
        tables = _deep_merge(tables, overrides)
    return name, tables


def _preset_chain(path: Path, presets: dict, name: str) -> list[dict]:
    """The preset's tables and those of the presets it extends (`extends = "OTHER"`), base-most
    first, without the `extends` keys."""
    chain: list[dict] = []
    seen: list[str] = []
    while True:
        if name in seen:
            raise ConfigError(f"{path}: presets extend each other in a circle: {' -> '.join([*seen, name])}")
        seen.append(name)
        if name not in presets:
            raise ConfigError(f"{path}: [presets.{seen[-2]}] extends {name!r}, which is not a preset")
        preset = presets[name]
        if not isinstance(preset, dict):
            raise ConfigError(f"{path}: presets.{name}: expected a table")
        parent = preset.get("extends")
        chain.insert(0, {k: v for k, v in preset.items() if k != "extends"})
        if parent is None:
            return chain
        if not isinstance(parent, str):
            raise ConfigError(f"{path}: presets.{name}.extends: expected a preset's name")
        name = parent


def _bounds(b: dict, where: str) -> PositionBounds:
    for i in range(3):
        if not b["lower_m"][i] < b["upper_m"][i]:
            raise ConfigError(
                f"{where}bounds: lower_m[{i}] = {b['lower_m'][i]} must be below upper_m[{i}] = {b['upper_m'][i]}"
            )
    try:
        bounds = PositionBounds(b["lower_m"], b["upper_m"], BarrierForm(b["form"]))
        bounds.axes()
    except ValueError as exc:
        raise ConfigError(f"{where}bounds: {exc}") from None
    return bounds


def _check_limits_and_rates(lim: dict, r: dict, where: str) -> None:
    if not lim["max_tilt_deg"] < 90.0:
        raise ConfigError(f"{where}limits.max_tilt_deg: must be below 90, got {lim['max_tilt_deg']}")
    if not lim["thrust_min_n"] < lim["thrust_max_n"]:
        raise ConfigError(f"{where}limits: thrust_min_n must be below thrust_max_n")
    ratio = r["plant_hz"] / r["inner_hz"]
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f"{where}rates.plant_hz: must be an integer multiple of inner_hz")
    if r["inner_hz"] < r["outer_hz"]:
        raise ConfigError(f"{where}rates.inner_hz: must be >= outer_hz")


def _check_inside_bounds(reference: traj.Reference, bounds: PositionBounds, sc: dict, where: str) -> None:
    """The reference over the scenario's duration and the initial position lie inside the bounds."""
    lo, hi = traj.extent(reference, sc["duration_s"])
    lower, upper = bounds.lower_m, bounds.upper_m
    for i in range(3):
        if not (lower[i] < lo[i] and hi[i] < upper[i]):
            raise ConfigError(
                f"{where}bounds: the trajectory spans [{lo[i]:.3f}, {hi[i]:.3f}] m on {'xyz'[i]}, "
                f"which is not inside ({lower[i]}, {upper[i]})"
            )
    p0 = sc["initial_position_m"]
    if not bounds.contains(p0):
        raise ConfigError(f"{where}scenario.initial_position_m: {list(p0)} is not inside the bounds")


def _inner_response(t: dict, given: frozenset[str]) -> tuple[tuple[float, float], tuple[float, float]]:
    """(lag, delay) of the inner loop as the outer loop sees it, horizontal and vertical, s: with
    [compensation] none (the compensated loop removes them, to the model's accuracy); with an
    [inner_loop] table its roll/pitch and thrust figures (a real autopilot flying the plain law);
    else none: the paper's inner law is not modelled here (its adaptive attitude loop has no one
    lag; a known limit of the margin, README)."""
    if t["compensation"]["enabled"] or "inner_loop" not in given:
        return (0.0, 0.0), (0.0, 0.0)
    il = t["inner_loop"]
    lag = 0.5 * (il["roll_time_constant_s"] + il["pitch_time_constant_s"])
    delay = 0.5 * (il["roll_delay_s"] + il["pitch_delay_s"])
    return (lag, delay), (il["thrust_time_constant_s"], il["thrust_delay_s"])


def _check_barrier_margin(
    reference: traj.Reference,
    bounds: PositionBounds,
    t: dict,
    given: frozenset[str],
    duration_s: float,
    where: str,
) -> None:
    """The reference stays farther from each bound than the barrier's sampled loop needs
    (offboard/control/barrier_margin.py: closer, the loop the barrier stiffens beyond what the
    outer rate and the inner loop's lag can hold oscillates through the bound)."""
    pos, outer_hz = t["position"], t["rates"]["outer_hz"]
    lo, hi = traj.extent(reference, duration_s)
    dt = 1.0 / outer_hz
    inner = _inner_response(t, given)
    for i, axis in enumerate(bounds.axes()):
        k1, k2 = pos["k1"][i], pos["k2"][i]
        lag, delay = inner[1] if i == 2 else inner[0]
        for upper, distance in ((True, axis.upper - hi[i]), (False, lo[i] - axis.lower)):
            need = least_margin_m(axis, k1, k2, dt, upper, pos["barrier_cross_weight"], lag, delay)
            if distance < need:
                bound = axis.upper if upper else axis.lower
                raise ConfigError(
                    f"{where}trajectory: {'xyz'[i]} comes within {1e3 * distance:.0f} mm of its "
                    f"{'upper' if upper else 'lower'} bound {bound} m; with k1 = {k1:g}, k2 = {k2:g} /s at "
                    f"{outer_hz:g} Hz the barrier's sampled loop is stable only from {1e3 * need:.0f} mm "
                    "(offboard/control/barrier_margin.py): move the reference or the bound, or raise "
                    "position.barrier_cross_weight"
                )


def check_reference(cfg: Config, duration_s: float, outer_hz: float | None = None, barrier_law: bool = True) -> None:
    """The checks of the reference against the bounds for a flight of duration_s at outer_hz (a
    `--duration` longer than the config's flies parts of the reference that load() did not
    check; a `--rate` changes the sampled loop's margin)."""
    t, where = cfg.tables, f"{Path(cfg.path).name}[{cfg.preset}] "
    sc = {**t["scenario"], "duration_s": duration_s}
    _check_inside_bounds(cfg.reference, cfg.bounds, sc, where)
    if barrier_law:
        rates = {**t["rates"], "outer_hz": outer_hz if outer_hz is not None else t["rates"]["outer_hz"]}
        _check_barrier_margin(cfg.reference, cfg.bounds, {**t, "rates": rates}, cfg.given_sections, duration_s, where)


def _plant(pl: dict, gravity_m_s2: float) -> PlantParams:
    return PlantParams(
        pl["mass_kg"],
        pl["inertia_kg_m2"],
        pl["drag_kg_s"],
        gravity_m_s2,
        SinusoidalDisturbance(
            pl["force_disturbance_bias_n"],
            pl["force_disturbance_amplitude_n"],
            pl["force_disturbance_omega_rad_s"],
            pl["force_disturbance_phase_rad"],
        ),
        SinusoidalDisturbance(
            pl["torque_disturbance_bias_n_m"],
            pl["torque_disturbance_amplitude_n_m"],
            pl["torque_disturbance_omega_rad_s"],
            pl["torque_disturbance_phase_rad"],
        ),
    )


def _compensation(t: dict, given: frozenset[str], where: str) -> CompensationParams | None:
    """[compensation] with the [inner_loop] table's figures: x and y get the mean of roll and
    pitch (a second order as its equivalent first order, tau = 2 zeta / wn; no lag with the rate
    feed-forward, which the autopilot then follows), z the thrust's."""
    c = t["compensation"]
    if not c["enabled"]:
        return None
    if "inner_loop" not in given:
        raise ConfigError(
            f"{where}compensation.enabled: needs an [inner_loop] table (what `offboard identify --out` writes)"
        )
    if c["invert_lag"] and c["rate_feedforward"]:
        raise ConfigError(
            f"{where}compensation: invert_lag and rate_feedforward both remove the same lag (an autopilot "
            "that follows the rate feed-forward would lead twice): choose one"
        )
    il = t["inner_loop"]

    def tau(axis: str) -> float:
        if il[f"{axis}_order"] == "second":
            return 2.0 * il[f"{axis}_damping"] / il[f"{axis}_natural_frequency_rad_s"]
        return il[f"{axis}_time_constant_s"]

    # an autopilot that follows the rate feed-forward (ArduPilot) has no lag left behind its delay
    lag = 0.0 if c["rate_feedforward"] else 0.5 * (tau("roll") + tau("pitch"))
    horizontal = ChannelLag(0.5 * (il["roll_delay_s"] + il["pitch_delay_s"]), lag)
    vertical = ChannelLag(il["thrust_delay_s"], il["thrust_time_constant_s"])
    return CompensationParams(
        horizontal,
        vertical,
        c["predict_delay"],
        c["invert_lag"],
        c["rate_feedforward"],
        c["lag_gain"],
        c["observer_time_constant_s"],
        c["velocity_crossover_s"],
    )


def _backstepping(pos: dict, where: str = "") -> BacksteppingParams:
    if pos["thrust_gain"] > 0.0 and pos["disturbance_gain"][2] > 0.0:
        raise ConfigError(
            f"{where}position.thrust_gain: the hover-thrust estimate and the vertical disturbance estimate "
            "(disturbance_gain[2]) explain the same constant in hover and drift against each other: set one to 0"
        )
    if not pos["thrust_scale_min"] <= 1.0 <= pos["thrust_scale_max"]:
        raise ConfigError(f"{where}position.thrust_scale_min/max: the interval must contain 1 (as assumed)")
    return BacksteppingParams(
        pos["k1"],
        pos["k2"],
        pos["adapt_lambda"],
        pos["adapt_sigma"],
        RobustForm(pos["robust_form"]),
        pos["disturbance_gain"],
        pos["disturbance_max_m_s2"],
        pos["thrust_gain"],
        pos["thrust_scale_min"],
        pos["thrust_scale_max"],
        pos["barrier_cross_weight"],
    )


def _attitude(att: dict, inertia_kg_m2: tuple[float, float, float]) -> AttitudeParams:
    return AttitudeParams(
        inertia_kg_m2,
        att["k3"],
        att["k4"],
        att["adapt_lambda"],
        att["adapt_sigma"],
        AttitudeErrorForm(att["error_form"]),
        RobustForm(att["robust_form"]),
        att["disturbance_gain"],
        att["disturbance_cross"],
        att["disturbance_max_n_m"],
        att["disturbance_freeze_error"],
    )
