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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from offboard.command.errors import ConfigError
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.config.plant_params import PlantParams, SinusoidalDisturbance
from offboard.control.attitude import AttitudeErrorForm, AttitudeParams
from offboard.control.barrier import AxisBarrier, BarrierForm, PositionBounds
from offboard.control.barrier_margin import (
    AxisLoop,
    acceleration_authority_m_s2,
    least_margin_m,
    least_margin_with_disturbance_m,
)
from offboard.control.compensation import ChannelLag, CompensationParams
from offboard.control.corridor import Corridor, MovingBox, Tube, WidthSchedule
from offboard.control.latency import LatencyParams
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import Method, OuterParams
from offboard.control.position import BacksteppingParams, NominalModel, PDParams
from offboard.control.thrust_attitude import ThrustLimits
from offboard.control.types import RobustForm
from offboard.reference import path as path_mod
from offboard.reference import trajectory as traj
from offboard.reference.excitation import table_problem as excitation_table_problem
from offboard.reference.path_file import read_waypoints

# ---- key declarations ----------------------------------------------------------------------


@dataclass(frozen=True)
class Key:
    kind: str  # "float", "vec3", "int", "bool", "str", "vec3_list", "float_list" (one entry per vehicle)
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


def _fleet_keys() -> dict[str, Key]:
    """[fleet]: several vehicles (`offboard fleet`, `offboard sim --vehicles N`; offboard/fleet/formation.py):
    vehicle i flies the config's reference, bounds and initial position moved by offsets_m[i] and
    started time_offsets_s[i] later, and keeps min_separation_m from the others by the barrier of
    offboard/control/separation.py (whose docstring derives these keys)."""
    return {
        "offsets_m": Key("vec3_list", "", (), False, (), "each vehicle's formation offset, ENU m (empty: none)"),
        "time_offsets_s": Key("float_list", "", (), False, (), "each vehicle's reference starts this much later, s"),
        "min_separation_m": _f("positive", "d_min: the least distance between two vehicles, m", False, 0.5),
        "margin_m": _f("nonnegative", "delta: added to d_min for the others' information age, m", False, 0.05),
        "activation_m": _f("positive", "h_a: the barrier acts within d_min + delta + this, m", False, 0.7),
        "gain_m2_s2": _f("positive", "k: the barrier's gain, m^2/s^2", False, 2.0),
        "damping_1_s": _f("nonnegative", "c: damping of the approach inside the zone, 1/s", False, 4.0),
        "approach_accel_max_m_s2": _f(
            "nonnegative", "inside the zone, the tracking law's largest pull towards a peer, m/s^2", False, 0.5
        ),
    }


def _inner_loop_keys() -> dict[str, Key]:
    """[inner_loop]: the autopilot's identified inner loop (`offboard identify` writes it; see
    offboard/identification/fit.py): per axis y = gain * G(s) e^(-delay s) u, G first order 1/(tau s + 1) or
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
    """[identify]: the excitation flight of `offboard identify --connect` (offboard/reference/excitation.py):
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
    PX4 SIH's EKF: docs/howto/vehicle-prediction.md, "A simulated vehicle that predicts real flights");
    off by default."""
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


def _latency_keys() -> dict[str, Key]:
    """[latency]: the link's age in the law and in the barrier's margin (offboard/control/latency.py);
    a config without the table is the law and the margin that assume the current period's state."""
    return {
        "aware": _b(
            "evaluate the law on the state predicted over the sample's age and the setpoint's delay", False, False
        ),
        "worst_age_s": _f(
            "positive",
            "the largest telemetry age the barrier's margin is computed for; a flight that measures an older "
            "sample takes the failsafe action, s",
            False,
            0.05,
        ),
        "setpoint_delay_s": _f(
            "nonnegative", "our setpoint's delay to the vehicle, predicted over and in the margin, s", False, 0.0
        ),
        "observer_time_constant_s": _f(
            "positive",
            "of the predictor's observer of the vehicle's thrust effectiveness and unexplained acceleration, s",
            False,
            0.2,
        ),
    }


def _fence_keys() -> dict[str, Key]:
    """[fence]: the bounds, widened, as the autopilot's own geofence (offboard.runner.fence)."""
    return {
        "enabled": _b("upload the bounds as the vehicle's geofence before arming", required=False, default=False),
        "margin_m": _r(0.0, 50.0, 1.0, "the fence is the flight's bounds widened by this on every side, m"),
        "action": _s(["hold", "land"], "the autopilot's action on a breach", required=False, default="hold"),
    }


def _path_keys() -> dict[str, Key]:
    """[path]: scenario.trajectory = "path", waypoints from a file smoothed into a least-snap
    reference (offboard/reference/path.py, offboard/reference/path_file.py); the limits hold on the smooth path, they
    time an untimed file and are checked on a timed one."""
    return {
        "file": Key(
            "str",
            doc="the path file (.csv or .toml: t,x,y,z,yaw in s, ENU m, deg; t optional), relative to this "
            "config file's directory",
            required=False,
            default="",
        ),
        "at_waypoints": _s(
            ["pass", "stop"],
            "pass: the least-snap curve flows through the waypoints (it rounds and can overshoot corners); "
            "stop: at rest at each, straight lines between",
            required=False,
            default="pass",
        ),
        "max_speed_m_s": _r(0.01, 20.0, 1.0, "largest speed along the smooth path, m/s"),
        "max_acceleration_m_s2": _r(0.01, 50.0, 1.0, "largest acceleration along the smooth path, m/s^2"),
        "max_jerk_m_s3": _r(0.0, 1000.0, 0.0, "largest jerk along the smooth path, m/s^3 (0 = no limit)"),
        "max_yaw_rate_deg_s": _r(1.0, 720.0, 45.0, "largest yaw rate along the smooth path, deg/s"),
    }


class CorridorKind(str, Enum):
    """[corridor] kind: fixed ([bounds] alone), a moving box, or a tube around the reference."""

    FIXED = "fixed"
    BOX = "box"
    TUBE = "tube"


def _corridor_keys() -> dict[str, Key]:
    """[corridor]: bounds that move (offboard/control/corridor.py), inside the fixed [bounds]; all
    optional, kind = "fixed" (the default) flies [bounds] as before."""
    return {
        "kind": _s(
            [k.value for k in CorridorKind], "fixed, box (a moving box) or tube (around the reference)", False, "fixed"
        ),
        "center_m": _v("", "box: its centre at t = 0, ENU m", False, (0.0, 0.0, 1.0)),
        "half_width_m": _v("positive", "box and tube: the half width at t = 0, m", False, (1.0, 1.0, 1.0)),
        "velocity_m_s": _v("", "box: its centre's constant velocity, ENU m/s", False, (0.0, 0.0, 0.0)),
        "amplitude_m": _v("", "box: its centre's sinusoid a sin(omega t), ENU m", False, (0.0, 0.0, 0.0)),
        "omega_rad_s": _f("nonnegative", "box: the sinusoid's angular rate, rad/s", False, 0.0),
        "narrow_factor": _f("positive", "the half width narrows to this share of half_width_m (1 = not)", False, 1.0),
        "narrow_start_s": _f("nonnegative", "when the narrowing starts, scenario s", False, 0.0),
        "narrow_duration_s": _f(
            "nonnegative", "over how long (a quintic: continuous rate and acceleration), s", False, 0.0
        ),
    }


SCHEMA: dict[str, dict[str, Key]] = {
    "scenario": {
        "duration_s": _f("positive", "flight length, s"),
        "trajectory": _s(["paper", "hover", "circle", "figure_eight", "path"], "reference kind (path: [path] file)"),
        "initial_position_m": _v("", "initial position, ENU m"),
        "initial_yaw_deg": _f("", "initial heading, ENU deg", required=False, default=0.0),
        "barrier_margin": _s(
            ["enforce", "report"],
            "a reference the barrier's margin cannot hold (offboard/control/barrier_margin.py): enforce "
            "refuses the config; report loads it with the reason in Config.margin_warning, for studies "
            "of setups that cannot hold (the paper's printed gains); `offboard fly` refuses it anyway",
            required=False,
            default="enforce",
        ),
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
    "path": _path_keys(),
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
        "disturbance_bound_m_s2": _v(
            "nonnegative",
            "largest acceleration disturbance per axis (ENU) the barrier's margin must absorb, m/s^2: "
            "what the adaptive estimates may leave (gusts, model error); default 0.36, the paper's "
            "force disturbance tripled over the nominal 2 kg",
            required=False,
            default=(0.36, 0.36, 0.36),
        ),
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
            "vehicle starting landed takes off to initial_position_m + this); z = -this is the ground, "
            "which no reference, initial position or lower bound of a flight may go below",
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
    "fence": _fence_keys(),
    "inner_loop": _inner_loop_keys(),
    "fleet": _fleet_keys(),
    "compensation": _compensation_keys(),
    "latency": _latency_keys(),
    "corridor": _corridor_keys(),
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
    "limits.disturbance_bound_m_s2": (0.0, 50.0),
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
    "latency.worst_age_s": (0.001, 1.0),
    "latency.setpoint_delay_s": (0.0, 1.0),
    "latency.observer_time_constant_s": (0.001, 100.0),
    "fleet.offsets_m": (-1000.0, 1000.0),
    "fleet.time_offsets_s": (-3600.0, 3600.0),
    "fleet.min_separation_m": (0.01, 100.0),
    "fleet.margin_m": (0.0, 10.0),
    "fleet.activation_m": (0.01, 100.0),
    "fleet.gain_m2_s2": (0.001, 1000.0),
    "fleet.damping_1_s": (0.0, 1000.0),
    "fleet.approach_accel_max_m_s2": (0.0, 100.0),
    "corridor.center_m": (-1000.0, 1000.0),
    "corridor.half_width_m": (0.01, 1000.0),
    "corridor.velocity_m_s": (-20.0, 20.0),
    "corridor.amplitude_m": (-100.0, 100.0),
    "corridor.omega_rad_s": (0.0, 10.0),
    "corridor.narrow_factor": (0.01, 1.0),
    "corridor.narrow_start_s": (0.0, 3600.0),
    "corridor.narrow_duration_s": (0.0, 3600.0),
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
    if key.kind in ("vec3_list", "float_list"):
        return _coerce_list(path, key, value)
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


MAX_LIST_ENTRIES = 64  # one entry per vehicle of a fleet


def _coerce_list(path: str, key: Key, value: Any) -> tuple:
    """A list of 3-vectors (vec3_list) or of numbers (float_list), each entry as its kind."""
    if not isinstance(value, list) or len(value) > MAX_LIST_ENTRIES:
        raise ConfigError(f"{path}: expected a list of at most {MAX_LIST_ENTRIES} entries, got {value!r:.60}")
    inner = replace(key, kind="vec3" if key.kind == "vec3_list" else "float")
    out = []
    for i, entry in enumerate(value):
        if key.kind == "vec3_list" and not isinstance(entry, list):
            raise ConfigError(f"{path}[{i}]: expected a list of 3 numbers, got {entry!r}")
        out.append(_coerce(f"{path}[{i}]", inner, entry))
    return tuple(out)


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
    margin_warning: str = ""  # why the barrier's margin does not hold ([scenario] barrier_margin = "report")
    corridor: Corridor | None = None  # moving bounds inside `bounds` ([corridor]; None: fixed bounds)
    latency: LatencyParams | None = None  # the link's age in the law and the margin ([latency]; None: not)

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


def _path_reference(t: dict, config_path: Path, where: str) -> traj.Reference:
    """The [path] file's smooth reference. The file's name is made absolute against the config
    file's directory, in `t` too (the records, and `offboard sim`'s vehicle process, which runs in
    another directory, see it so); a PathError becomes a ConfigError naming the key."""
    p = t["path"]
    if not p["file"]:
        raise ConfigError(f'{where}path.file: missing (scenario.trajectory = "path" flies the waypoints of a file)')
    file = Path(p["file"]).expanduser()
    if not file.is_absolute():
        file = config_path.resolve().parent / file
    p["file"] = str(file)
    lim = t["limits"]
    limits = path_mod.PathLimits(
        p["max_speed_m_s"], p["max_acceleration_m_s2"], p["max_jerk_m_s3"], math.radians(p["max_yaw_rate_deg_s"])
    )
    vehicle = path_mod.VehicleLimits(
        t["model"]["mass_kg"],
        t["model"]["gravity_m_s2"],
        math.radians(lim["max_tilt_deg"]),
        lim["thrust_min_n"],
        lim["thrust_max_n"],
    )
    try:
        return path_mod.build(read_waypoints(file), limits, vehicle, stop=p["at_waypoints"] == "stop")
    except path_mod.PathError as exc:
        raise ConfigError(f"{where}path.file: {exc}") from None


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
    identify_problem = excitation_table_problem(t["identify"])  # the excitation of `offboard identify --connect`
    if identify_problem:
        raise ConfigError(f"{where}{identify_problem}")
    reference = _path_reference(t, path, where) if t["scenario"]["trajectory"] == "path" else _reference(t)
    _check_inside_bounds(reference, bounds, t["scenario"], where)
    margin_warning = ""
    corridor = _corridor(t, reference, frozenset(tables), where)
    if corridor is not None:
        _check_corridor(
            reference, bounds, corridor, t, frozenset(tables), t["scenario"]["duration_s"], where, barrier_law
        )
    elif barrier_law:
        margin_warning = _margin_or_report(
            lambda: _check_barrier_margin(reference, bounds, t, frozenset(tables), t["scenario"]["duration_s"], where),
            t["scenario"]["barrier_margin"],
        )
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
        margin_warning=margin_warning,
        corridor=corridor,
        latency=_latency(t, frozenset(tables), where),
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


MAX_PRESET_CHAIN = 64  # presets extending one another; a config has a handful (paper.toml: 2)


def _preset_chain(path: Path, presets: dict, name: str) -> list[dict]:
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
                + _on_the_path(reference, i, not lower[i] < lo[i], sc["duration_s"], "path outside the bounds")
            )
    p0 = sc["initial_position_m"]
    if not bounds.contains(p0):
        raise ConfigError(f"{where}scenario.initial_position_m: {list(p0)} is not inside the bounds")


GROUND_TOLERANCE_M = 1e-9  # touching the ground is not going below it


def check_above_ground(cfg: Config, duration_s: float) -> None:
    """A flight's plan stays above the ground (ConfigError otherwise). The ground is the scenario
    frame's z = -runner.origin_altitude_m: a vehicle that starts landed has its origin that high
    above the take-off point, so the ground is the take-off point's altitude there (a fleet's
    vehicles all on one level ground); with runner.airborne_anchor = "home" it is home's; a vehicle
    already flying (airborne_anchor = "vehicle") is flown in the same frame, whose ground the config
    states the same way. Refused: a reference (over duration_s) whose lowest point, an initial
    position (the take-off / transfer's end: the transfer runs between the start and it), or a lower
    z bound below that ground. The transfer's own bounds reach TRANSFER_MARGIN_M below a landed
    start by design (they must contain the vehicle standing on the ground) and are not refused."""
    alt_m = cfg.tables["runner"]["origin_altitude_m"]
    ground_z_m = -alt_m
    where = f"{Path(cfg.path).name}[{cfg.preset}] "
    ground = (
        f"the ground (the take-off point, runner.origin_altitude_m = {alt_m:g} m below the scenario's "
        f"origin) is at z = {ground_z_m:g} m"
    )
    lowest_m = traj.extent(cfg.reference, duration_s)[0][2]
    if lowest_m < ground_z_m - GROUND_TOLERANCE_M:
        t_s = _time_of_lowest(cfg.reference, duration_s)
        raise ConfigError(
            f"{where}trajectory: the reference goes {ground_z_m - lowest_m:.3f} m below the ground: its lowest "
            f"point is z = {lowest_m:.3f} m at t = {t_s:.2f} s, and {ground}"
            + _on_the_path(cfg.reference, 2, False, duration_s, "below the ground")
        )
    z0 = cfg.initial_position_enu_m[2]
    if z0 < ground_z_m - GROUND_TOLERANCE_M:
        raise ConfigError(f"{where}scenario.initial_position_m: z = {z0:g} m is below the ground: {ground}")
    lower_m = cfg.bounds.lower_m[2]
    if lower_m < ground_z_m - GROUND_TOLERANCE_M:
        raise ConfigError(f"{where}bounds.lower_m[2]: {lower_m:g} m is below the ground: {ground}")


def _time_of_lowest(reference: traj.Reference, duration_s: float, step_s: float = 0.01) -> float:
    """When the reference is lowest over [0, duration_s] (sampled; for the message)."""
    if isinstance(reference, path_mod.PathReference):
        return reference.time_of_extreme(2, False, duration_s)
    n = int(round(duration_s / step_s))
    return min((reference.sample(k * step_s).pos_enu_m[2], k * step_s) for k in range(n + 1))[1]


def _on_the_path(reference: traj.Reference, axis: int, upper: bool, duration_s: float, what: str) -> str:
    """For a path from a file, where along it the bound is crossed or neared ("" for the others)."""
    if not isinstance(reference, path_mod.PathReference):
        return ""
    t = reference.time_of_extreme(axis, upper, duration_s)
    hint = "add waypoints where it swings out" + ("" if reference.stops else ', or set path.at_waypoints = "stop"')
    return f" ({what}: {reference.source} {reference.where(t)}; {hint})"


def _inner_response(t: dict, given: frozenset[str]) -> tuple[tuple[float, float], tuple[float, float]]:
    """(lag, delay) of the inner loop as the outer loop sees it, horizontal and vertical, s: with
    [compensation] none (the compensated loop removes them, to the model's accuracy); with an
    [inner_loop] table its roll/pitch and thrust figures (a real autopilot flying the plain law);
    else the paper's inner law (what the in-process loop and the simulated vehicle fly), as
    paper_inner_lag_s gives it, and no vertical lag (its thrust acts at once)."""
    if t["compensation"]["enabled"]:
        return (0.0, 0.0), (0.0, 0.0)
    if "inner_loop" not in given:
        return (paper_inner_lag_s(t["attitude"]), 0.0), (0.0, 0.0)
    il = t["inner_loop"]
    lag = 0.5 * (il["roll_time_constant_s"] + il["pitch_time_constant_s"])
    delay = 0.5 * (il["roll_delay_s"] + il["pitch_delay_s"])
    return (lag, delay), (il["thrust_time_constant_s"], il["thrust_delay_s"])


def paper_inner_lag_s(att: dict) -> float:
    """The paper's attitude law as one lag, s: linearized about hover, tau = -K3 e_R - K4 e_w with
    e_R ~ c theta (c = 1/2 for the sqrt error form, 1/4 for the paper's) makes each tilt axis
    J theta'' + K4 theta' + c K3 theta = c K3 theta_d, whose mean delay (the sum of its time
    constants, the lag of the first-order loop with the same area) is K4 / (c K3); the slower of
    roll and pitch (27 ms for the `best` gains)."""
    c = 0.5 if att["error_form"] == AttitudeErrorForm.SQRT.value else 0.25
    return max(att["k4"][i] / (c * att["k3"][i]) for i in (0, 1))


def paper_inner_delay_and_lag_s(att: dict, inertia_kg_m2) -> tuple[float, float]:
    """The paper's attitude law as a delay and a first-order lag with its first two moments (s),
    for the latency-aware law's predictor: each tilt axis J theta'' + K4 theta' + c K3 theta = c K3
    theta_d (paper_inner_lag_s) is 1 / (1 + a1 s + a2 s^2), a1 = K4 / (c K3), a2 = J / (c K3),
    whose impulse response has mean a1 and variance a1^2 - 2 a2; a delay tau and a lag T have
    mean tau + T and variance T^2. With the model's inertia; the slower of roll and pitch (the
    `best` gains: 14 ms and 12.5 ms, against the one 27 ms lag of the margin). A predictor over
    50 ms with the single lag left the figure-eight's x oscillating at 1.8 mm RMS near its bound,
    with these 0.02 mm (tests/hostile/test_latency.py)."""
    c = 0.5 if att["error_form"] == AttitudeErrorForm.SQRT.value else 0.25
    best = (0.0, 0.0)
    for i in (0, 1):
        a1 = att["k4"][i] / (c * att["k3"][i])
        a2 = inertia_kg_m2[i] / (c * att["k3"][i])
        lag = math.sqrt(max(0.0, a1 * a1 - 2.0 * a2))
        if a1 > sum(best):
            best = (a1 - lag, lag)
    return best


def _check_barrier_margin(
    reference: traj.Reference,
    bounds: PositionBounds,
    t: dict,
    given: frozenset[str],
    duration_s: float,
    where: str,
) -> Vec3:
    """The reference stays far enough from each bound for the barrier's sampled loop to keep the
    vehicle inside under the disturbance bound, and asks no more acceleration than the limits
    give (offboard/control/barrier_margin.py states the guarantee: closer, the loop the barrier
    stiffens beyond what the outer rate and the inner loop's lag can hold oscillates through the
    bound). Returns the slack per axis, m: how much closer the nearer bound could come and the
    guarantee still hold (margin_slack_m, the lesser of the two sides)."""
    pos, outer_hz = t["position"], t["rates"]["outer_hz"]
    extent = traj.reference_extent(reference, duration_s)
    lo, hi = extent.position_enu_m
    dt = 1.0 / outer_hz
    inner = _inner_response(t, given)
    d_bar = t["limits"]["disturbance_bound_m_s2"]
    command_gain = [1.0, 1.0, 1.0]
    slack = [math.inf, math.inf, math.inf]
    # the link's worst age and the setpoint's delay: a delay line in the plain law's loop, the
    # prediction's horizon in the latency-aware law's (offboard/control/latency.py)
    link_s = latency_periods(t, given, outer_hz) * dt
    aware = "latency" in given and t["latency"]["aware"]
    for i, axis in enumerate(bounds.axes()):
        lag, delay = inner[1] if i == 2 else inner[0]
        loop = AxisLoop(
            pos["k1"][i],
            pos["k2"][i],
            dt,
            pos["barrier_cross_weight"],
            lag,
            delay + (0.0 if aware else link_s),
            link_s if aware else 0.0,
        )
        for upper, distance in ((True, axis.upper - hi[i]), (False, lo[i] - axis.lower)):
            stable_from = loop.stable_from_m(axis, upper)
            gains = loop.gains(axis, upper, distance) if distance > 0.0 else None
            if gains is not None and distance - d_bar[i] * gains.error_s2 >= stable_from:  # margin_slack_m >= 0
                command_gain[i] = max(command_gain[i], gains.command)
                slack[i] = min(slack[i], distance - d_bar[i] * gains.error_s2 - stable_from)
                continue
            need = least_margin_with_disturbance_m(axis, loop, upper, d_bar[i])
            bound = axis.upper if upper else axis.lower
            lags = f"the inner loop's lag {1e3 * lag:.0f} ms and delay {1e3 * delay:.0f} ms in it"
            if link_s > 0.0:
                lags += f", the link's {1e3 * link_s:.0f} ms (latency.worst_age_s + setpoint_delay_s) " + (
                    "predicted over" if aware else "as a delay: latency.aware = true predicts over it"
                )
            if stable_from >= 0.5 * (axis.upper - axis.lower):
                raise ConfigError(
                    f"{where}trajectory: with k1 = {loop.k1:g}, k2 = {loop.k2:g} /s at {outer_hz:g} Hz and {lags}, "
                    f"the barrier's sampled loop on {'xyz'[i]} is stable nowhere between the bounds "
                    "(offboard/control/barrier_margin.py): lower the gains, raise the rate, or fly [compensation]"
                )
            raise ConfigError(
                f"{where}trajectory: {'xyz'[i]} comes within {1e3 * distance:.0f} mm of its "
                f"{'upper' if upper else 'lower'} bound {bound} m; with k1 = {loop.k1:g}, k2 = {loop.k2:g} /s at "
                f"{outer_hz:g} Hz ({lags}) the barrier's sampled loop is stable only from {1e3 * stable_from:.0f} mm, "
                f"and keeps the bound under limits.disturbance_bound_m_s2 = {d_bar[i]:g} m/s^2 from "
                f"{1e3 * need:.0f} mm (offboard/control/barrier_margin.py): move the reference or the bound, "
                "or raise position.barrier_cross_weight"
                + _on_the_path(reference, i, upper, duration_s, "path within the barrier's margin")
            )
    _check_authority(extent, t, [d_bar[i] * command_gain[i] for i in range(3)], where)
    return (slack[0], slack[1], slack[2])


def _check_authority(extent: traj.ReferenceExtent, t: dict, reserve_m_s2: list, where: str) -> None:
    """The reference's acceleration plus the loop's answer to the disturbance bound (reserve, per
    axis: the bound times the loop's peak command gain where the reference comes nearest a bound)
    stays inside what the tilt and thrust limits give (taken at the reference's extreme vertical
    accelerations, where the horizontal room is least); beyond it the command is limited and the
    margin's linear analysis no longer holds."""
    lim, m = t["limits"], t["model"]
    limits = ThrustLimits(math.radians(lim["max_tilt_deg"]), lim["thrust_min_n"], lim["thrust_max_n"])
    az_lo, az_hi = extent.vertical_acc_m_s2
    h_lo, _, down = acceleration_authority_m_s2(limits, m["mass_kg"], m["gravity_m_s2"], az_lo)
    h_hi, up, _ = acceleration_authority_m_s2(limits, m["mass_kg"], m["gravity_m_s2"], az_hi)
    asks = (
        ("horizontal", extent.horizontal_acc_max_m_s2 + math.hypot(reserve_m_s2[0], reserve_m_s2[1]), min(h_lo, h_hi)),
        ("upward", reserve_m_s2[2], up),
        ("downward", reserve_m_s2[2], down),
    )
    for kind, need, room in asks:
        if need > room:
            raise ConfigError(
                f"{where}trajectory: the loop may need {need:.2f} m/s^2 of {kind} acceleration (the reference's "
                f"own plus its answer to limits.disturbance_bound_m_s2 near the bounds) and limits.max_tilt_deg / "
                f"thrust_min_n / thrust_max_n leave {room:.2f}: the command would be limited and the barrier's "
                "margin would not hold; slow the reference, move it from the bounds, widen the limits or lower "
                "the disturbance bound"
            )


def check_reference(
    cfg: Config, duration_s: float, outer_hz: float | None = None, barrier_law: bool = True, enforce: bool = False
) -> str:
    """The checks of the reference against the bounds for a flight of duration_s at outer_hz (a
    `--duration` longer than the config's flies parts of the reference that load() did not
    check; a `--rate` changes the sampled loop's margin). Returns the margin's warning when the
    config reports rather than enforces it, unless `enforce` (a real flight)."""
    t, where = cfg.tables, f"{Path(cfg.path).name}[{cfg.preset}] "
    sc = {**t["scenario"], "duration_s": duration_s}
    _check_inside_bounds(cfg.reference, cfg.bounds, sc, where)
    rates = {**t["rates"], "outer_hz": outer_hz if outer_hz is not None else t["rates"]["outer_hz"]}
    if cfg.corridor is not None:
        tr = {**t, "rates": rates, "scenario": sc}
        _check_corridor(cfg.reference, cfg.bounds, cfg.corridor, tr, cfg.given_sections, duration_s, where, barrier_law)
        return ""
    if not barrier_law:
        return ""
    at_rate = {**t, "rates": rates}
    return _margin_or_report(
        lambda: _check_barrier_margin(cfg.reference, cfg.bounds, at_rate, cfg.given_sections, duration_s, where),
        "enforce" if enforce else t["scenario"]["barrier_margin"],
    )


def reset_room_m(cfg: Config, duration_s: float, outer_hz: float, barrier_law: bool = True) -> Vec3:
    """How far, per axis (m), the estimate may jump at an estimator reset in flight and the flight's
    guarantee still hold: the barrier's slack (the reference's least distance to its nearer bound
    beyond what the barrier's margin needs, _check_barrier_margin / _check_corridor); without our
    barrier law (the baseline) the reference's least distance to a bound. 0 where the margin does
    not hold (a config loaded with barrier_margin = "report")."""
    t, where = cfg.tables, ""
    rates = {**t["rates"], "outer_hz": outer_hz}
    tr = {**t, "rates": rates, "scenario": {**t["scenario"], "duration_s": duration_s}}
    try:
        if cfg.corridor is not None:
            room = _check_corridor(
                cfg.reference, cfg.bounds, cfg.corridor, tr, cfg.given_sections, duration_s, where, barrier_law
            )
        elif barrier_law:
            room = _check_barrier_margin(cfg.reference, cfg.bounds, tr, cfg.given_sections, duration_s, where)
        else:
            lo, hi = traj.reference_extent(cfg.reference, duration_s).position_enu_m
            b = cfg.bounds
            room = tuple(min(lo[i] - b.lower_m[i], b.upper_m[i] - hi[i]) for i in range(3))  # type: ignore[assignment]
    except ConfigError:
        return (0.0, 0.0, 0.0)
    return (max(0.0, room[0]), max(0.0, room[1]), max(0.0, room[2]))


def _margin_or_report(check: Callable[[], object], mode: str) -> str:
    """Run the margin's check: raise its ConfigError (enforce), or return its message (report)."""
    try:
        check()
    except ConfigError as exc:
        if mode == "enforce":
            raise
        return str(exc)
    return ""


def _corridor(t: dict, reference: traj.Reference, given: frozenset[str], where: str) -> Corridor | None:
    """[corridor] as a Corridor (None for kind = fixed). Refused: the paper's barrier form (its
    moving-bounds law is not derived, offboard/control/barrier.py) and [compensation] (its
    prediction would need the walls ahead of time)."""
    c = t["corridor"]
    kind = CorridorKind(c["kind"])
    if kind is CorridorKind.FIXED:
        return None
    if t["bounds"]["form"] != BarrierForm.CENTERED.value:
        raise ConfigError(
            f"{where}corridor.kind: a moving corridor needs bounds.form = 'centered' (the paper's form is "
            "derived for fixed bounds containing 0 only)"
        )
    if t["compensation"]["enabled"]:
        raise ConfigError(f"{where}corridor.kind: a moving corridor with [compensation] is not supported")
    if c["narrow_factor"] < 1.0 and not c["narrow_duration_s"] > 0.0:
        raise ConfigError(
            f"{where}corridor.narrow_duration_s: a narrowing (narrow_factor < 1) needs a duration > 0 "
            "(a step in the width has no derivative)"
        )
    width = WidthSchedule(c["half_width_m"], c["narrow_factor"], c["narrow_start_s"], c["narrow_duration_s"])
    if kind is CorridorKind.TUBE:
        return Tube(reference, width)
    return MovingBox(c["center_m"], width, c["velocity_m_s"], c["amplitude_m"], c["omega_rad_s"])


CORRIDOR_STEP_S = 0.01  # the config's checks sample the corridor and the reference this often
CORRIDOR_MARGIN_WIDTHS = 32  # the barrier's margin is evaluated at this many half widths per axis


def _check_corridor(
    reference: traj.Reference,
    bounds: PositionBounds,
    corridor: Corridor,
    t: dict,
    given: frozenset[str],
    duration_s: float,
    where: str,
    barrier_law: bool,
) -> Vec3:
    """At every sampled time: the corridor lies inside [bounds], the reference (and the runner's
    blend-in) inside the corridor, farther from each wall than the barrier's sampled loop needs at
    that width (barrier_law), and the initial position inside the corridor at t = 0. The margin
    (offboard/control/barrier_margin.py) depends on the width alone for the centered form and grows
    as the width shrinks, so the one of the nearest narrower evaluated width is taken (on the safe
    side). The walls' motion does not enter it: the law's error dynamics are the fixed ones
    (offboard/control/position.py). Returns the least distance beyond that margin per axis, m."""
    sc = t["scenario"]
    p0 = sc["initial_position_m"]
    if not corridor.bounds_at(0.0).contains(p0):
        raise ConfigError(f"{where}scenario.initial_position_m: {list(p0)} is not inside the corridor at t = 0")
    references = [("reference", reference)]
    if t["runner"]["blend_s"] > 0.0:  # the runner flies the blend from the initial position in this corridor
        hover = traj.Hover(p0, math.radians(sc["initial_yaw_deg"]))
        references.append(("blended reference", traj.Blend(hover, reference, 0.0, t["runner"]["blend_s"])))
    n = int(round(duration_s / CORRIDOR_STEP_S))
    ts = np.arange(n + 1) * CORRIDOR_STEP_S
    positions = [np.array([r.sample(k * CORRIDOR_STEP_S).pos_enu_m for k in range(n + 1)]) for _, r in references]
    lower, upper = corridor.walls_sampled(ts, positions[0])
    half = 0.5 * (upper - lower)
    outside = (lower < np.asarray(bounds.lower_m)) | (upper > np.asarray(bounds.upper_m))
    if outside.any():
        k, i = np.argwhere(outside)[0]
        raise ConfigError(
            f"{where}corridor: at t = {ts[k]:.2f} s its walls on {'xyz'[i]} are [{lower[k, i]:.3f}, "
            f"{upper[k, i]:.3f}] m, not inside bounds ({bounds.lower_m[i]}, {bounds.upper_m[i]})"
        )
    margin = _corridor_margins(corridor, t, given)(half) if barrier_law else np.zeros_like(half)
    narrow = margin >= half * (1.0 - 1e-9)  # least_margin_m gives the half width: unstable even centred
    if narrow.any():
        k, i = np.argwhere(narrow)[0]
        raise ConfigError(
            f"{where}corridor: at t = {ts[k]:.2f} s its half width on {'xyz'[i]} is {1e3 * half[k, i]:.0f} mm, "
            "too narrow for the barrier's sampled loop to be stable anywhere in it at these gains and "
            "this rate (offboard/control/barrier_margin.py): widen it"
        )
    slack = np.full(3, np.inf)
    for (name, _), x in zip(references, positions):
        distance = np.minimum(x - lower, upper - x)
        slack = np.minimum(slack, (distance - margin).min(axis=0))
        close = ~(distance > margin)  # NaN too
        if close.any():
            k, i = np.argwhere(close)[0]
            raise ConfigError(
                f"{where}corridor: at t = {ts[k]:.2f} s the {name}'s {'xyz'[i]} = {x[k, i]:.3f} m is "
                f"{1e3 * distance[k, i]:.0f} mm from a wall of [{lower[k, i]:.3f}, {upper[k, i]:.3f}] m; the "
                f"barrier's sampled loop needs {1e3 * margin[k, i]:.0f} mm there (offboard/control/barrier_margin.py): "
                "widen the corridor, slow its narrowing or move the reference"
            )
    return (float(slack[0]), float(slack[1]), float(slack[2]))


def _corridor_margins(corridor: Corridor, t: dict, given: frozenset[str]) -> Callable[[np.ndarray], np.ndarray]:
    """need(half_widths (n, 3)) -> the barrier's margin per sample and axis, m, from margins
    evaluated at CORRIDOR_MARGIN_WIDTHS half widths between the corridor's narrowest and widest
    (at each, the nearest evaluated width at or below)."""
    pos, dt = t["position"], 1.0 / t["rates"]["outer_hz"]
    inner = _inner_response(t, given)
    least, widest = corridor.width.least_m, corridor.width.initial_m
    widths, margins = [], []
    for i in range(3):
        lag, delay = inner[1] if i == 2 else inner[0]
        n = CORRIDOR_MARGIN_WIDTHS if widest[i] > least[i] else 1
        ws = [least[i] * (widest[i] / least[i]) ** (j / max(1, n - 1)) for j in range(n)]
        k1, k2, c = pos["k1"][i], pos["k2"][i], pos["barrier_cross_weight"]
        widths.append(np.array(ws))
        margins.append(np.array([least_margin_m(AxisBarrier(-w, w), k1, k2, dt, True, c, lag, delay) for w in ws]))

    def need(half: np.ndarray) -> np.ndarray:
        out = np.empty_like(half)
        for i in range(3):
            at = np.searchsorted(widths[i], half[:, i] * (1.0 + 1e-12), side="right") - 1
            out[:, i] = margins[i][np.clip(at, 0, len(widths[i]) - 1)]
        return out

    return need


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


def _latency(t: dict, given: frozenset[str], where: str) -> LatencyParams | None:
    """[latency] when the config gives the table (None: the law and the margin as before). The
    predictor's model of the inner loop is the margin's (_inner_response). Refused with
    [compensation] (whose identified delay already holds the link's latency as identification saw
    it: predicting over both is not derived) and with a moving corridor."""
    if "latency" not in given:
        return None
    c = t["latency"]
    if c["aware"] and t["compensation"]["enabled"]:
        raise ConfigError(
            f"{where}latency.aware: not with [compensation] (its identified delay already includes the link's "
            "latency as identification measured it): choose one"
        )
    if c["aware"] and t["corridor"]["kind"] != CorridorKind.FIXED.value:
        raise ConfigError(f"{where}latency.aware: a moving corridor with the latency-aware law is not supported")
    (h_lag, h_delay), (v_lag, v_delay) = _inner_response(t, given)
    if "inner_loop" not in given:  # the paper's attitude law: its first two moments, not one lag
        h_delay, h_lag = paper_inner_delay_and_lag_s(t["attitude"], t["model"]["inertia_kg_m2"])
    return LatencyParams(
        c["aware"],
        c["worst_age_s"],
        c["setpoint_delay_s"],
        ChannelLag(h_delay, h_lag),
        ChannelLag(v_delay, v_lag),
        c["observer_time_constant_s"],
    )


def latency_periods(t: dict, given: frozenset[str], outer_hz: float) -> int:
    """The worst age plus the setpoint's delay in whole outer periods (rounded up: a sample is used
    at the first tick after it arrives), 0 without a [latency] table."""
    if "latency" not in given:
        return 0
    c = t["latency"]
    return max(0, math.ceil((c["worst_age_s"] + c["setpoint_delay_s"]) * outer_hz - 1e-9))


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
