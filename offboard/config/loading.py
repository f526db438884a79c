"""Typed, validated configuration from TOML (`configs/*.toml`), with presets: `load`.

A file holds base tables and a `[presets.NAME]` table per preset whose tables override the base
ones key by key (a preset with `extends = "OTHER"` overrides that preset's tables instead;
`offboard.config.presets` merges them and the `--set` overrides). Every key is declared in
`offboard.config.schema` with its type, unit and range: an unknown key, a missing key, a value of
the wrong type or outside its range, inverted bounds, or a trajectory that leaves the bounds are
rejected at load with the key's dotted path and the reason (`ConfigError`).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from offboard.command.errors import ConfigError
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.config.feasibility import (
    check_barrier_margin,
    check_corridor,
    check_inside_bounds,
    inner_response,
    margin_or_report,
    paper_inner_delay_and_lag_s,
)
from offboard.config.plant_params import PlantParams, SinusoidalDisturbance
from offboard.config.presets import preset_tables
from offboard.config.schema import CorridorKind
from offboard.config.types import Config, Rates
from offboard.config.validation import check_estimate_velocity, check_limits_and_rates, validate_tables
from offboard.control.attitude import AttitudeErrorForm, AttitudeParams
from offboard.control.barrier import BarrierForm, PositionBounds
from offboard.control.compensation import ChannelLag, CompensationParams
from offboard.control.corridor import Corridor, MovingBox, Tube, WidthSchedule
from offboard.control.latency import LatencyParams
from offboard.control.position import BacksteppingParams, NominalModel, PDParams
from offboard.control.thrust_attitude import ThrustLimits
from offboard.control.types import RobustForm
from offboard.reference import path as path_mod
from offboard.reference import trajectory as traj
from offboard.reference.excitation import table_problem as excitation_table_problem
from offboard.reference.path_file import read_waypoints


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
    name, tables = preset_tables(path, _read(path), preset, overrides)
    where = f"{path.name}[{name}] "
    t = validate_tables(tables, where)
    bounds = _bounds(t["bounds"], where)
    check_limits_and_rates(t["limits"], t["rates"], where)
    check_estimate_velocity(t["vehicle"], where)
    identify_problem = excitation_table_problem(t["identify"])  # the excitation of `offboard identify --connect`
    if identify_problem:
        raise ConfigError(f"{where}{identify_problem}")
    reference = _path_reference(t, path, where) if t["scenario"]["trajectory"] == "path" else _reference(t)
    check_inside_bounds(reference, bounds, t["scenario"], where)
    margin_warning = ""
    corridor = _corridor(t, reference, frozenset(tables), where)
    if corridor is not None:
        check_corridor(
            reference, bounds, corridor, t, frozenset(tables), t["scenario"]["duration_s"], where, barrier_law
        )
    elif barrier_law:
        margin_warning = margin_or_report(
            lambda: check_barrier_margin(reference, bounds, t, frozenset(tables), t["scenario"]["duration_s"], where),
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
    predictor's model of the inner loop is the margin's (inner_response). Refused with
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
    (h_lag, h_delay), (v_lag, v_delay) = inner_response(t, given)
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
