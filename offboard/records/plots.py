"""PNG figures of flights, as a reader of the paper expects them: the 3-D path, each axis against
its reference with the bounds drawn, position and yaw errors, attitude, U1..U4, the adaptive
estimates. Several runs (the three methods) overlay in one set of figures. Agg backend: no display.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from offboard.command.output_paths import save_figure
from offboard.control.barrier import PositionBounds
from offboard.control.corridor import Corridor
from offboard.records.metrics import walls_of

_STYLES = ("-", "--", ":", "-.")


def _runs(records) -> dict:
    return records if isinstance(records, dict) else {"flight": records}


def write_plots(
    records, bounds: PositionBounds, out_dir: str | Path, title: str = "", corridor: Corridor | None = None
) -> list[Path]:
    """Write the figures for one record or a {label: record} dict; returns the PNG paths. With a
    moving corridor the position figure draws its walls over time ([bounds] stays the 3-D box)."""
    runs = _runs(records)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        _path3d(runs, bounds, out / "path_3d.png", title),
        _axes(runs, bounds, out / "position.png", title, corridor),
        _errors(runs, out / "errors.png", title),
        _attitude(runs, out / "attitude.png", title),
        _inputs(runs, out / "inputs.png", title),
        _adaptive(runs, out / "adaptive.png", title),
    ]
    return [p for p in paths if p is not None]


def _save(fig, axs, path):
    """Time axis label on the bottom plot, grid on all, write the PNG, free the figure."""
    for ax in axs:
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def _col(rec, name):
    return rec.column(name)


def _path3d(runs, bounds, path, title):
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    first = next(iter(runs.values()))
    ax.plot(_col(first, "x_d"), _col(first, "y_d"), _col(first, "z_d"), "k", lw=1, label="reference")
    for (label, rec), ls in zip(runs.items(), _STYLES):
        ax.plot(_col(rec, "x"), _col(rec, "y"), _col(rec, "z"), ls, lw=1.2, label=label)
    lo, hi = bounds.lower_m, bounds.upper_m
    # the bounds box, as its 12 edges
    for a in (lo[0], hi[0]):
        for b in (lo[1], hi[1]):
            ax.plot([a, a], [b, b], [lo[2], hi[2]], color="r", lw=0.5, alpha=0.5)
    for a in (lo[0], hi[0]):
        for c in (lo[2], hi[2]):
            ax.plot([a, a], [lo[1], hi[1]], [c, c], color="r", lw=0.5, alpha=0.5)
    for b in (lo[1], hi[1]):
        for c in (lo[2], hi[2]):
            ax.plot([lo[0], hi[0]], [b, b], [c, c], color="r", lw=0.5, alpha=0.5)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_zlabel("z up [m]")
    ax.set_title(f"{title} 3-D path (bounds in red)".strip())
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def _axes(runs, bounds, path, title, corridor=None):
    fig, axs = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    first = next(iter(runs.values()))
    t = _col(first, "t")
    if corridor is not None:
        lower, upper = walls_of(t, bounds, corridor)
    for i, (name, axis) in enumerate((("x", "east"), ("y", "north"), ("z", "up"))):
        ax = axs[i]
        ax.plot(t, _col(first, f"{name}_d"), "k", lw=1, label="reference")
        for (label, rec), ls in zip(runs.items(), _STYLES):
            ax.plot(_col(rec, "t"), _col(rec, name), ls, lw=1.2, label=label)
        if corridor is not None:  # the moving walls at each row's time
            ax.plot(t, lower[:, i], color="r", lw=0.8, ls="--")
            ax.plot(t, upper[:, i], color="r", lw=0.8, ls="--", label="corridor")
        else:
            ax.axhline(bounds.lower_m[i], color="r", lw=0.8, ls="--")
            ax.axhline(bounds.upper_m[i], color="r", lw=0.8, ls="--", label="bounds")
        ax.set_ylabel(f"{name} ({axis}) [m]")
    axs[0].legend(fontsize=8, ncol=5, loc="upper right")
    axs[0].set_title(f"{title} position against reference, bounds dashed".strip())
    return _save(fig, axs, path)


def _errors(runs, path, title):
    fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for (label, rec), ls in zip(runs.items(), _STYLES):
        t = _col(rec, "t")
        for i, name in enumerate("xyz"):
            axs[i].plot(t, _col(rec, name) - _col(rec, f"{name}_d"), ls, lw=1, label=label)
        e_yaw = (_col(rec, "psi") - _col(rec, "psi_d") + np.pi) % (2 * np.pi) - np.pi
        axs[3].plot(t, e_yaw, ls, lw=1, label=label)
    for i, name in enumerate(("e_x [m]", "e_y [m]", "e_z [m]", "e_yaw [rad]")):
        axs[i].set_ylabel(name)
        axs[i].set_yscale("symlog", linthresh=1e-3 if i < 3 else 1e-5)
    axs[0].legend(fontsize=8, ncol=4)
    axs[0].set_title(f"{title} tracking errors e = actual - desired (symlog)".strip())
    return _save(fig, axs, path)


def _attitude(runs, path, title):
    fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    first = next(iter(runs.values()))
    axs[2].plot(_col(first, "t"), _col(first, "psi_d"), "k", lw=1, label="psi_d")
    for (label, rec), ls in zip(runs.items(), _STYLES):
        t = _col(rec, "t")
        axs[0].plot(t, np.degrees(_col(rec, "roll")), ls, lw=1, label=label)
        axs[1].plot(t, np.degrees(_col(rec, "pitch")), ls, lw=1, label=label)
        axs[2].plot(t, _col(rec, "psi"), ls, lw=1, label=label)
    axs[0].set_ylabel("roll [deg]")
    axs[1].set_ylabel("pitch [deg]")
    axs[2].set_ylabel("yaw ENU [rad]")
    axs[0].legend(fontsize=8, ncol=4)
    axs[0].set_title(f"{title} attitude (ZYX, body FLU in ENU)".strip())
    return _save(fig, axs, path)


def _inputs(runs, path, title):
    fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for (label, rec), ls in zip(runs.items(), _STYLES):
        t = _col(rec, "t")
        for i, name in enumerate(("U1", "U2", "U3", "U4")):
            axs[i].plot(t, _col(rec, name), ls, lw=1, label=label)
    for ax, name in zip(axs, ("U1 thrust [N]", "U2 roll torque [N m]", "U3 pitch torque [N m]", "U4 yaw torque [N m]")):
        ax.set_ylabel(name)
    axs[0].legend(fontsize=8, ncol=4)
    axs[0].set_title(f"{title} control inputs".strip())
    return _save(fig, axs, path)


def _adaptive(runs, path, title):
    groups = (
        ("eta_p", "bound estimate eta_p [m/s^2]"),
        ("d_hat_p", "disturbance estimate d_p [m/s^2]"),
        ("eta_a", "bound estimate eta_a [N m]"),
        ("tau_hat", "torque-disturbance estimate [N m]"),
    )
    fig, axs = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for (label, rec), ls in zip(runs.items(), _STYLES):
        t = _col(rec, "t")
        for ax, (prefix, _) in zip(axs, groups):
            for axis in "xyz":
                ax.plot(t, _col(rec, f"{prefix}_{axis}"), ls, lw=1, label=f"{label} {axis}")
    for ax, (_, name) in zip(axs, groups):
        ax.set_ylabel(name, fontsize=8)
    axs[0].legend(fontsize=7, ncol=3)
    axs[0].set_title(f"{title} adaptive estimates".strip())
    return _save(fig, axs, path)
