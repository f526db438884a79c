"""A campaign's figures (Agg backend): the distributions of its metrics, one histogram per metric
with every (gain set, method) overlaid, and the worst flights' tracks against the bounds."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from offboard.command.output_paths import save_figure
from offboard.records.record import COLUMNS as RECORD_COLUMNS
from sim.campaign.run import CampaignResult, Group

HISTOGRAMS = (
    ("rms_m", 1e3, "RMS position error, t >= 10 s [mm]"),
    ("sse_norm_m", 1e3, "steady-state error norm, last 10 s [mm]"),
    ("settling_time_s", 1.0, "settling time [s]"),
    ("least_wall_distance_m", 1.0, "least distance to any wall [m] (< 0: violated)"),
    ("max_tilt_deg", 1.0, "largest tilt [deg]"),
    ("bound_violation_m", 1e3, "deepest bound violation [mm]"),
)


def _label(g: Group) -> str:
    return g.method.value + (f" set {g.gain_set.index}" if g.gain_set.values else "")


def _values(g: Group, column: str) -> np.ndarray:
    m = g.metrics
    if column == "least_wall_distance_m":
        return np.min(np.stack([m[k] for k in m if k.startswith("wall_distance_")]), axis=0)
    return m[column]


def histograms(result: CampaignResult, path: Path, max_groups: int = 6) -> Path:
    groups = result.groups[:max_groups]
    fig, axs = plt.subplots(3, 2, figsize=(11, 10))
    for ax, (column, k, title) in zip(axs.flat, HISTOGRAMS):
        data = [k * _values(g, column) for g in groups]
        finite = [d[np.isfinite(d)] for d in data]
        if any(d.size for d in finite):
            lo = min(d.min() for d in finite if d.size)
            hi = max(d.max() for d in finite if d.size)
            bins = np.linspace(lo, hi if hi > lo else lo + 1e-9, 40)
            for g, d in zip(groups, finite):
                ax.hist(d, bins=bins, histtype="step", lw=1.3, label=f"{_label(g)} (n={d.size})")
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("flights")
        ax.grid(alpha=0.3)
    for ax in axs.flat:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
            break
    fig.suptitle(f"[{result.base.preset}] {len(result.groups[0].flights)} flights, seed {result.spec.seed}")
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.05, top=0.93, hspace=0.35, wspace=0.22)
    return save_figure(fig, path, dpi=100)


def worst_tracks(result: CampaignResult, worst: dict[int, list[dict]], path: Path) -> Path:
    """The worst flights of each group: x-y path and each axis against time, bounds in red."""
    fig, axs = plt.subplots(2, 2, figsize=(11, 9))
    ax_xy, ax_t = axs[0, 0], (axs[0, 1], axs[1, 0], axs[1, 1])
    ti, xi = RECORD_COLUMNS.index("t"), [RECORD_COLUMNS.index(a) for a in "xyz"]
    di = [RECORD_COLUMNS.index(f"{a}_d") for a in "xyz"]
    lo, hi = result.base.bounds.lower_m, result.base.bounds.upper_m
    first = next((g.worst[ws[0]["flight"]] for g in result.groups if (ws := worst.get(g.index))), None)
    if first is not None:  # the reference (the same for every flight unless the trajectory is drawn)
        ax_xy.plot(first[:, di[0]], first[:, di[1]], "k--", lw=0.8, label="reference")
        for i, ax in enumerate(ax_t):
            ax.plot(first[:, ti], first[:, di[i]], "k--", lw=0.8)
    for g in result.groups[:3]:
        for w in worst.get(g.index, []):
            v = g.worst[w["flight"]]
            lbl = f"{_label(g)} #{w['flight']} {w['category']}"
            ax_xy.plot(v[:, xi[0]], v[:, xi[1]], lw=0.9, label=lbl)
            for i, ax in enumerate(ax_t):
                ax.plot(v[:, ti], v[:, xi[i]], lw=0.9)
    ax_xy.add_patch(plt.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, color="r", lw=1))
    ax_xy.set_xlabel("x east [m]")
    ax_xy.set_ylabel("y north [m]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    if ax_xy.get_legend_handles_labels()[0]:
        ax_xy.legend(fontsize=6)
    for i, ax in enumerate(ax_t):
        ax.axhline(lo[i], color="r", lw=0.8, ls="--")
        ax.axhline(hi[i], color="r", lw=0.8, ls="--")
        ax.set_ylabel(f"{'xyz'[i]} [m]")
        ax.set_xlabel("t [s]")
    for ax in axs.flat:
        ax.grid(alpha=0.3)
    fig.suptitle(f"[{result.base.preset}] the worst flights (bounds in red)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.06, top=0.93, hspace=0.25, wspace=0.25)
    return save_figure(fig, path, dpi=100)


def flight_figure(values: np.ndarray, bounds, path: Path, title: str) -> Path:
    """One kept flight: each axis against its reference with the bounds, and the error norm."""
    col = {c: RECORD_COLUMNS.index(c) for c in ("t", "x", "y", "z", "x_d", "y_d", "z_d")}
    t = values[:, col["t"]]
    fig, axs = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for i, a in enumerate("xyz"):
        axs[i].plot(t, values[:, col[f"{a}_d"]], "k--", lw=0.8, label="reference")
        axs[i].plot(t, values[:, col[a]], lw=1.1, label="flown")
        axs[i].axhline(bounds.lower_m[i], color="r", lw=0.8, ls="--")
        axs[i].axhline(bounds.upper_m[i], color="r", lw=0.8, ls="--")
        axs[i].set_ylabel(f"{a} [m]")
    err = np.linalg.norm(
        values[:, [col["x"], col["y"], col["z"]]] - values[:, [col["x_d"], col["y_d"], col["z_d"]]], axis=1
    )
    axs[3].semilogy(t, np.maximum(err, 1e-6), lw=1.0)
    axs[3].set_ylabel("||e|| [m]")
    axs[3].set_xlabel("t [s]")
    axs[0].legend(fontsize=7, loc="upper right")
    axs[0].set_title(title, fontsize=9)
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.13, right=0.98, bottom=0.07, top=0.95, hspace=0.15)
    return save_figure(fig, path, dpi=90)
