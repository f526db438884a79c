"""PNG figures of an inner-loop fit against the recorded data (Agg backend: no display): one per
channel, the whole fitted stretch above and a few seconds of it below."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from offboard.command.output_paths import save_figure
from offboard.identification.fit import ChannelFit

ZOOM_S = 4.0


@dataclass(frozen=True)
class ChannelTrace:
    """One channel's data and model on the fitted stretch (times from the stretch's start)."""

    name: str
    unit: str
    t_in_s: np.ndarray
    u: np.ndarray
    t_out_s: np.ndarray
    y: np.ndarray
    y_model: np.ndarray
    fit: ChannelFit


def _describe(fit: ChannelFit) -> str:
    m = fit.model
    lag = (
        f"tau {1e3 * m.time_constant_s:.0f} ms"
        if m.order == 1
        else f"wn {m.natural_frequency_rad_s:.1f} rad/s, zeta {m.damping:.2f}"
    )
    state = "" if fit.identified else f"  NOT IDENTIFIED: {fit.reason}"
    return f"delay {1e3 * m.delay_s:.0f} ms, {lag}, gain {m.gain:.3g}, VAF {100 * fit.vaf:.1f} %{state}"


def write_channel_plot(trace: ChannelTrace, path: Path, title: str) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5))
    t_end = trace.t_out_s[-1]
    zoom_start = max(0.0, 0.5 * t_end - 0.5 * ZOOM_S)
    for ax, (lo, hi) in zip(axes, ((trace.t_out_s[0], t_end), (zoom_start, zoom_start + ZOOM_S))):
        sel_in = (trace.t_in_s >= lo) & (trace.t_in_s <= hi)
        sel = (trace.t_out_s >= lo) & (trace.t_out_s <= hi)
        ax.step(
            trace.t_in_s[sel_in], trace.u[sel_in], where="post", color="0.6", lw=1, label="command (gain u + offset)"
        )
        ax.plot(trace.t_out_s[sel], trace.y[sel], "C0", lw=1.2, label="measured")
        ax.plot(trace.t_out_s[sel], trace.y_model[sel], "C3--", lw=1.2, label="model")
        ax.set_xlim(lo, hi)
        ax.set_ylabel(f"{trace.name} [{trace.unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("t [s] from the start of the fitted stretch")
    axes[0].set_title(f"{title}{trace.name}: {_describe(trace.fit)}", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=90)


def degrees(x: np.ndarray) -> np.ndarray:
    return np.asarray(x) * (180.0 / math.pi)
