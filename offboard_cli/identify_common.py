"""What `offboard identify` prints and writes for a fit, whichever flight it came from (a recorded
tlog, or the excitation flight just flown): the models, the [inner_loop] table, the PNGs."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from offboard.command.output_paths import Outputs, check_output_dir, check_output_file, shown, write_atomic
from offboard.identification import fit as idf
from offboard.identification.series import FlightSeries

GRAVITY_M_S2 = 9.80665


def check_outputs(args: argparse.Namespace) -> None:
    """--out and --plot refused (exit 2) before fitting, let alone flying (--connect), when they
    cannot be written (offboard.command.output_paths); --out may not overwrite the tlog or the config."""
    check_output_file(args.out, "--out", inputs=(args.from_tlog, args.config))
    check_output_dir(args.plot, "--plot")


def write_outputs(
    args: argparse.Namespace,
    series: FlightSeries,
    fit: idf.InnerLoopFit,
    tlog: Path,
    windows: dict[str, tuple[float, float]] | None = None,
    outputs: Outputs | None = None,
) -> None:
    """--out (the [inner_loop] table) and --plot (one PNG per channel), for both sources. One that
    cannot be written (a full disk) does not stop the other: a UserError at the end, exit 7, with
    `outputs`' earlier losses (the flight's records)."""
    outputs = outputs or Outputs()
    if args.out:
        text = inner_loop_toml(fit, source=tlog.name)
        if outputs.attempt("--out", args.out, lambda: write_atomic(args.out, text)):
            print(f"config: {shown(args.out)}")
    if args.plot:
        where = tlog.resolve().parent
        title = f"{where.parent.name}/{where.name}: "
        paths = outputs.attempt("--plot", args.plot, lambda: write_plots(series, fit, Path(args.plot), title, windows))
        if paths is not None:
            print(f"plots:  {shown(args.plot)}/ ({len(paths)} figures)")
    outputs.check("fitted (the models are above)")


def fit_series(
    series: FlightSeries,
    window_s: tuple[float, float] | None = None,
    channel_windows_s: dict[str, tuple[float, float]] | None = None,
    vertical_drag: bool = False,
) -> idf.InnerLoopFit:
    return idf.fit_inner_loop(
        series.t_cmd_s,
        series.q_cmd_wxyz,
        series.thrust_norm,
        series.t_att_s,
        series.q_att_wxyz,
        series.t_pos_s,
        series.vz_ned_m_s,
        window_s or series.window_s,
        channel_windows_s,
        vertical_drag,
    )


def thrust_gain(fit: idf.InnerLoopFit) -> tuple[float, bool]:
    """(m/s^2 per unit thrust, fitted?): the fitted slope, or g / hover thrust (a thrust curve
    through the origin) when the thrust hardly varied or the fit explains too little."""
    if fit.thrust.identified:
        return fit.thrust.model.gain, True
    return GRAVITY_M_S2 / fit.hover_thrust_norm, False


def _lag_text(m: idf.LagModel) -> str:
    if m.order is idf.Order.FIRST:
        return f"first order, tau {1e3 * m.time_constant_s:6.1f} ms"
    return f"second order, wn {m.natural_frequency_rad_s:5.1f} rad/s, zeta {m.damping:4.2f}"


def format_fit(fit: idf.InnerLoopFit) -> str:
    lines = []
    for name, ch in fit.axes.items():
        m = ch.model
        if not ch.identified:
            lines.append(
                f"  {name:6s} NOT IDENTIFIED: {ch.reason} (command std {math.degrees(ch.excitation):.3f} deg; "
                f"best fit VAF {100 * ch.vaf:.1f} %)"
            )
            continue
        lines.append(
            f"  {name:6s} delay {1e3 * m.delay_s:5.1f} ms, {_lag_text(m)} "
            f"(delay + lag {1e3 * m.equivalent_delay_s:.0f} ms), "
            f"gain {m.gain:5.3f}; VAF {100 * ch.vaf:5.1f} % "
            f"(1st {100 * ch.vaf_first:.1f}, 2nd {100 * ch.vaf_second:.1f}), command std "
            f"{math.degrees(ch.excitation):.2f} deg"
        )
    th = fit.thrust
    gain, fitted = thrust_gain(fit)
    drag = f"; vertical drag {fit.vertical_drag_1_s:.2f} 1/s (fitted with it)" if th.model.regressor_gain else ""
    lines.append(
        f"  thrust delay {1e3 * th.model.delay_s:5.1f} ms, {_lag_text(th.model)}; VAF {100 * th.vaf:5.1f} %, "
        f"thrust std {th.excitation:.4f}{drag}"
    )
    lines.append(
        f"  hover thrust {fit.hover_thrust_norm:.3f}; "
        + (
            f"{gain:.2f} m/s^2 per unit thrust (fitted)"
            if fitted
            else f"{gain:.2f} m/s^2 per unit thrust (assumed g / hover: fitted slope {th.model.gain:.2f} "
            f"not identified: {th.reason})"
        )
    )
    return "\n".join(lines)


def _axis_keys(name: str, ch: idf.ChannelFit) -> list[str]:
    m = ch.model
    if not ch.identified:
        return [f"# {name}: not identified ({ch.reason}); the defaults apply"]
    out = [
        f"# {name}: VAF {100 * ch.vaf:.1f} % (first order {100 * ch.vaf_first:.1f} %, second "
        f"{100 * ch.vaf_second:.1f} %), {ch.n_samples} samples",
        f'{name}_order = "{"first" if m.order is idf.Order.FIRST else "second"}"',
        f"{name}_delay_s = {m.delay_s:.4f}",
    ]
    if m.order is idf.Order.FIRST:
        out.append(f"{name}_time_constant_s = {m.time_constant_s:.4f}")
    else:
        out += [
            f"{name}_natural_frequency_rad_s = {m.natural_frequency_rad_s:.3f}",
            f"{name}_damping = {m.damping:.3f}",
        ]
    return [*out, f"{name}_gain = {m.gain:.4f}"]


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def inner_loop_toml(fit: idf.InnerLoopFit, source: str) -> str:
    """The [inner_loop] table (offboard/config/schema.py SCHEMA) of a fit, with its goodness as comments."""
    lines = [
        "# written by `offboard identify` (offboard/identification/fit.py)",
        "[inner_loop]",
        f"source = {_toml_str(source)}",
    ]
    for name, ch in fit.axes.items():
        lines += _axis_keys(name, ch)
    gain, fitted = thrust_gain(fit)
    th = fit.thrust
    lines.append(f"# thrust: VAF {100 * th.vaf:.1f} %, thrust std {th.excitation:.4f}")
    if th.identified:
        lines += [f"thrust_delay_s = {th.model.delay_s:.4f}"]
        if th.model.order is idf.Order.FIRST:
            lines.append(f"thrust_time_constant_s = {th.model.time_constant_s:.4f}")
    else:
        lines.append(f"# thrust dynamics not identified ({th.reason}); slope assumed g / hover_thrust_norm")
    lines += [f"thrust_accel_per_norm_m_s2 = {gain:.3f}", f"hover_thrust_norm = {fit.hover_thrust_norm:.4f}"]
    return "\n".join(lines) + "\n"


def write_plots(
    series: FlightSeries,
    fit: idf.InnerLoopFit,
    out_dir: Path,
    title: str,
    windows: dict[str, tuple[float, float]] | None = None,
) -> list[Path]:
    """One PNG per channel over the window it was fitted on (series.window_s, or its own)."""
    from offboard.identification.plots import write_channel_plot

    windows = windows or {}
    cmd = idf.euler_series(series.q_cmd_wxyz)
    att = idf.euler_series(series.q_att_wxyz)
    cmd[:, 2] += 2 * math.pi * np.round((att[0, 2] - cmd[0, 2]) / (2 * math.pi))
    paths = []
    for i, (name, ch) in enumerate(fit.axes.items()):
        lo, hi = windows.get(name, series.window_s)
        sel = (series.t_att_s >= lo) & (series.t_att_s <= hi)
        trace = _trace(name, "deg", series.t_cmd_s, cmd[:, i], series.t_att_s[sel], att[sel, i], ch, lo, 180 / math.pi)
        paths.append(write_channel_plot(trace, out_dir / f"inner-loop-{name}.png", title))
    tilt_cos = np.cos(att[:, 0]) * np.cos(att[:, 1])
    u = series.thrust_norm * np.interp(series.t_cmd_s, series.t_att_s, tilt_cos)
    t_a, a_up = idf.vertical_acceleration(series.t_pos_s, series.vz_ned_m_s)
    lo, hi = windows.get("thrust", series.window_s)
    sel = (t_a >= lo) & (t_a <= hi)
    trace = _trace("a_up", "m/s^2", series.t_cmd_s, u, t_a[sel], a_up[sel], fit.thrust, lo, 1.0)
    if fit.thrust.model.regressor_gain:  # the drag on the vertical velocity is part of the model
        v_up = -np.interp(t_a[sel], series.t_pos_s, series.vz_ned_m_s)
        trace = replace(trace, y_model=trace.y_model + fit.thrust.model.regressor_gain * v_up)
    paths.append(write_channel_plot(trace, out_dir / "inner-loop-thrust.png", title))
    return paths


def _trace(name, unit, t_in, u, t_out, y, ch: idf.ChannelFit, t0: float, scale: float):
    """A plot trace: the command drawn as the model's steady state (gain * u + offset), scaled."""
    from offboard.identification.plots import ChannelTrace

    m = ch.model
    y_model = idf.predict(m, t_in, u, t_out)
    return ChannelTrace(
        name, unit, t_in - t0, scale * (m.gain * u + m.offset), t_out - t0, scale * y, scale * y_model, ch
    )
