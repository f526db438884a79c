"""The configuration's schema: every table and key a config may hold, with its kind, unit, default,
check and physical range (SCHEMA, RANGES); docs/reference/config.md is generated from it.

A key's `check` (positive, nonnegative, unit) and its range (RANGES, folded into SCHEMA's minimum,
maximum and doc at import) are applied at load (`offboard.config.loading`). No I/O, no numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

from offboard.control.attitude import AttitudeErrorForm
from offboard.control.barrier import BarrierForm
from offboard.control.types import RobustForm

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
