"""`offboard identify --connect URL`: the excitation flight, then the fit (offboard_cli.identify).

The runner's whole sequence (offboard.runner: readiness, arming, take-off / transfer to the
config's initial position, settle, hand-over with runner.end_action, every failsafe) with the
scenario replaced by the excitation phase: the scenario becomes a hover at the initial position for
the excitation's length (offboard.reference.excitation), and the producer (offboard.runner.excitation) adds
the excitation to our law's setpoint. After the flight the recorded flight.tlog is fitted, each
channel on the part of the phase that excited it (on the vehicle's clock in lockstep, on the tlog's
otherwise), and the models, the [inner_loop] table and the PNGs are written as for --from-tlog.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

from offboard.command.errors import UserError
from offboard.config import loading as config_mod
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.config.types import Config
from offboard.identification import fit as idf
from offboard.identification.series import Clock, LogError, read_tlog
from offboard.reference.excitation import Channel, ExcitationRun, ExcitationSettings
from offboard_cli.fly import fly, link_arguments, records_outputs, report
from offboard_cli.identify_common import check_outputs, fit_series, format_fit, write_outputs


def excitation_config(path: str, preset: str | None) -> tuple[Config, ExcitationSettings]:
    """The config with its scenario replaced by a hover at its initial position for the
    excitation's length, and the excitation's settings ([identify])."""
    cfg = config_mod.load(path, preset)
    try:
        ex = ExcitationSettings.from_table(cfg.tables["identify"])
    except ValueError as exc:
        raise UserError(f"{Path(path).name}[{cfg.preset}] {exc}") from None
    p, b = cfg.initial_position_enu_m, cfg.bounds
    margin_m = min(min(p[i] - b.lower_m[i], b.upper_m[i] - p[i]) for i in range(3))
    if not ex.stop_radius_m < margin_m:
        raise UserError(
            f"{Path(path).name}[{cfg.preset}] identify.stop_radius_m ({ex.stop_radius_m:g} m) must be below the "
            f"hover point's distance to the nearest bound ({margin_m:.2f} m)"
        )
    duration = ExcitationRun(ex).duration_s
    hover = {
        "scenario": {"trajectory": "hover", "duration_s": duration},
        "trajectory": {
            "center_m": list(cfg.initial_position_enu_m),
            "yaw_deg": math.degrees(cfg.initial_yaw_enu_rad),
        },
    }
    return config_mod.load(path, preset, overrides=hover), ex


def _factory(cfg: Config, run: ExcitationRun):
    def make(vehicle, step_fn, scenario_time, log):
        from offboard.runner.excitation import ExcitationProducer
        from offboard.runner.flight import AttitudeProducer

        law = AttitudeProducer(cfg, vehicle.thrust_model, vehicle.thrust_range, step_fn)
        return ExcitationProducer(law, run, scenario_time, log)

    return make


def _scenario_vehicle_t0_s(result) -> float:
    """The vehicle's timestamp at the start of the excitation phase (from the records)."""
    from offboard.runner import Phase

    for row in result.rows:
        if row.phase is Phase.SCENARIO:
            return row.t_vehicle_s - (row.t_flight_s - result.scenario_t0_flight_s)
    raise UserError("the flight recorded no excitation phase: nothing to fit")


def not_excited_marked(fit: idf.InnerLoopFit, run: ExcitationRun) -> idf.InnerLoopFit:
    """A channel the excitation never completed (the radius stop) is not identified, whatever its
    fit over the whole phase says: hover alone is not an identification. The hover thrust stays
    (the thrust at which the vehicle neither climbs nor sinks needs no excitation)."""
    windows = run.windows()
    reason = f"not excited (the excitation stopped: {run.stop_reason})"

    def marked(name: str, ch: idf.ChannelFit) -> idf.ChannelFit:
        return ch if Channel(name) in windows else replace(ch, identified=False, reason=reason)

    axes = {name: marked(name, ch) for name, ch in fit.axes.items()}
    return idf.InnerLoopFit(axes, marked("thrust", fit.thrust))


def excited_text(run: ExcitationRun) -> str:
    """Which channels were excited (and fitted on their own window), which not and why."""
    windows = run.windows()
    done = [c.value for c in Channel if c in windows]
    missing = [c.value for c in Channel if c not in windows]
    text = f"excited: {', '.join(done) or 'none'}"
    if missing:
        why = run.stop_reason or "not reached"
        text += f"; not excited: {', '.join(missing)} (stopped: {why})"
    elif run.stopped_at_s is not None:
        text += f" (stopped after the last segment: {run.stop_reason})"
    return text


def run_live(args: argparse.Namespace) -> int:
    from offboard.runner import Pacing, RunnerSettings

    endpoint, key = link_arguments(args)
    cfg, ex = excitation_config(args.config or str(DEFAULT_CONFIG), args.preset)
    pacing = Pacing.LOCKSTEP if args.lockstep else Pacing.REALTIME
    settings = RunnerSettings.from_config(cfg, pacing=pacing, autopilot=args.autopilot)
    run = ExcitationRun(ex)
    check_outputs(args)  # --out, --plot: before connecting (fly checks --log-dir)
    log_dir = args.log_dir or str(_default_log_dir())
    result, summary, where = fly(
        cfg, settings, endpoint, key, log_dir, None, "identify", args.quiet, producer_factory=_factory(cfg, run)
    )
    report(result, summary, where, settings)
    if result.exit_code != 0:
        raise UserError(result.reason, result.exit_code)
    assert where is not None
    outputs = records_outputs(summary)  # a record lost (a full disk) is said with the fit's outputs
    return _fit_flight(
        args, where / "flight.tlog", result, run, Clock.VEHICLE if args.lockstep else Clock.TLOG, outputs
    )


def _default_log_dir() -> Path:
    from offboard.records.flight_log import default_log_dir

    return default_log_dir("identify")


def _fit_flight(args: argparse.Namespace, tlog: Path, result, run: ExcitationRun, clock: Clock, outputs=None) -> int:
    """Fit the excitation phase of the flight just flown; print and write as --from-tlog does."""
    try:
        series = read_tlog(tlog, clock)
    except LogError as exc:
        raise UserError(str(exc)) from None
    t0 = _scenario_vehicle_t0_s(result)
    on_series = lambda t: series.series_time_of(t0 + t)  # noqa: E731
    window = (on_series(0.0), on_series(run.duration_s))
    windows = {c.value: (on_series(lo), on_series(hi)) for c, (lo, hi) in run.windows().items()}
    try:
        fit = not_excited_marked(fit_series(series, window, windows, vertical_drag=True), run)
    except ValueError as exc:
        raise UserError(f"{tlog}: cannot fit: {exc}") from None
    print(
        f"{tlog}: {series.t_cmd_s.size} SET_ATTITUDE_TARGET, {series.t_att_s.size} {series.attitude_source}; "
        f"fitted the excitation phase, {run.duration_s:.1f} s ({clock.value} clock)"
    )
    print(excited_text(run))
    print(format_fit(fit))
    write_outputs(args, series, fit, tlog, windows, outputs)
    return 0
