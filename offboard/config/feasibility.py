"""Whether a loaded configuration can be flown as it promises: the reference against the bounds,
the ground and the barrier's margin (offboard/control/barrier_margin.py states the guarantee).

- `check_inside_bounds`: the reference over the flight and the initial position inside the bounds;
- `check_barrier_margin`: the reference far enough from each bound for the barrier's sampled loop
  (gains, outer rate, the inner loop's lag and delay, the link's latency) to keep the vehicle
  inside under the disturbance bound, and no more acceleration asked than the limits give;
- `check_corridor`: the same at every sampled time for a moving corridor;
- `check_reference` / `check_above_ground`: those checks again for a flight's own `--duration` and
  `--rate`, and its plan against the ground; `reset_room_m`: how far an estimator reset may jump
  the estimate with the guarantee kept;
- `inner_response`, `paper_inner_lag_s`, `paper_inner_delay_and_lag_s`, `latency_periods`: the
  inner loop and the link as the margin (and the latency-aware law's predictor) see them.

Every refusal is a ConfigError naming the key and, for a path from a file, where along it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from offboard.command.errors import ConfigError
from offboard.config.types import Config
from offboard.control.attitude import AttitudeErrorForm
from offboard.control.barrier import AxisBarrier, PositionBounds
from offboard.control.barrier_margin import (
    AxisLoop,
    acceleration_authority_m_s2,
    least_margin_m,
    least_margin_with_disturbance_m,
)
from offboard.control.corridor import Corridor
from offboard.control.linalg import Vec3
from offboard.control.thrust_attitude import ThrustLimits
from offboard.reference import path as path_mod
from offboard.reference import trajectory as traj


def check_inside_bounds(reference: traj.Reference, bounds: PositionBounds, sc: dict, where: str) -> None:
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


def inner_response(t: dict, given: frozenset[str]) -> tuple[tuple[float, float], tuple[float, float]]:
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


def check_barrier_margin(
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
    inner = inner_response(t, given)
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
    check_inside_bounds(cfg.reference, cfg.bounds, sc, where)
    rates = {**t["rates"], "outer_hz": outer_hz if outer_hz is not None else t["rates"]["outer_hz"]}
    if cfg.corridor is not None:
        tr = {**t, "rates": rates, "scenario": sc}
        check_corridor(cfg.reference, cfg.bounds, cfg.corridor, tr, cfg.given_sections, duration_s, where, barrier_law)
        return ""
    if not barrier_law:
        return ""
    at_rate = {**t, "rates": rates}
    return margin_or_report(
        lambda: check_barrier_margin(cfg.reference, cfg.bounds, at_rate, cfg.given_sections, duration_s, where),
        "enforce" if enforce else t["scenario"]["barrier_margin"],
    )


def reset_room_m(cfg: Config, duration_s: float, outer_hz: float, barrier_law: bool = True) -> Vec3:
    """How far, per axis (m), the estimate may jump at an estimator reset in flight and the flight's
    guarantee still hold: the barrier's slack (the reference's least distance to its nearer bound
    beyond what the barrier's margin needs, check_barrier_margin / check_corridor); without our
    barrier law (the baseline) the reference's least distance to a bound. 0 where the margin does
    not hold (a config loaded with barrier_margin = "report")."""
    t, where = cfg.tables, ""
    rates = {**t["rates"], "outer_hz": outer_hz}
    tr = {**t, "rates": rates, "scenario": {**t["scenario"], "duration_s": duration_s}}
    try:
        if cfg.corridor is not None:
            room = check_corridor(
                cfg.reference, cfg.bounds, cfg.corridor, tr, cfg.given_sections, duration_s, where, barrier_law
            )
        elif barrier_law:
            room = check_barrier_margin(cfg.reference, cfg.bounds, tr, cfg.given_sections, duration_s, where)
        else:
            lo, hi = traj.reference_extent(cfg.reference, duration_s).position_enu_m
            b = cfg.bounds
            room = tuple(min(lo[i] - b.lower_m[i], b.upper_m[i] - hi[i]) for i in range(3))  # type: ignore[assignment]
    except ConfigError:
        return (0.0, 0.0, 0.0)
    return (max(0.0, room[0]), max(0.0, room[1]), max(0.0, room[2]))


def margin_or_report(check: Callable[[], object], mode: str) -> str:
    """Run the margin's check: raise its ConfigError (enforce), or return its message (report)."""
    try:
        check()
    except ConfigError as exc:
        if mode == "enforce":
            raise
        return str(exc)
    return ""


CORRIDOR_STEP_S = 0.01  # the config's checks sample the corridor and the reference this often


CORRIDOR_MARGIN_WIDTHS = 32  # the barrier's margin is evaluated at this many half widths per axis


def check_corridor(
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
    inner = inner_response(t, given)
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


def latency_periods(t: dict, given: frozenset[str], outer_hz: float) -> int:
    """The worst age plus the setpoint's delay in whole outer periods (rounded up: a sample is used
    at the first tick after it arrives), 0 without a [latency] table."""
    if "latency" not in given:
        return 0
    c = t["latency"]
    return max(0, math.ceil((c["worst_age_s"] + c["setpoint_delay_s"]) * outer_hz - 1e-9))
