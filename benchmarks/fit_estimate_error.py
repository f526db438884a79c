"""Fit the simulated estimate's error model to the recorded PX4 SIH flights:
`python benchmarks/fit_estimate_error.py`

Reads every PX4 SIH recording with a ground truth in tests/data (estimate minus truth over
t >= 10 s; the method is sim/estimate_spectrum.py's docstring), prints what each shows, fits the
first- and the second-order model to the pooled autocorrelation over lags 0 to 10 s (least
squares; also per axis group, as a check of the spread), then the statistics of 30 s windows of
each fitted model (seeded, the same methods), and the [vehicle] keys of the fit, which the
`figure-eight-predicted` preset of configs/px4-sih.toml carries (rounded). `--plot FILE.png`
draws the recorded autocorrelations against both fits.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from sim.estimate_error import EstimateErrorParams
from sim.estimate_spectrum import (
    SAMPLE_S,
    ErrorShape,
    WindowStats,
    autocorrelation,
    fit_recordings,
    model_autocorrelation,
    recorded_error_enu_m,
    simulate_error_enu_m,
    window_stats,
)
from sim.estimate_velocity import NOISE_FIT_LAGS_S, fit_coupling, fit_velocity_noise, recorded_velocity_errors

ROOT = Path(__file__).resolve().parent.parent
RECORDINGS = ("runner-figure-eight", "native-figure-eight")
WINDOW_S = 30.0
NO_ERROR_MODEL = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0}  # the replay brings it


def row(name: str, s: WindowStats) -> str:
    def f(values: list[float], scale: float = 1.0, fmt: str = "{:6.2f}") -> str:
        return " ".join(fmt.format(v * scale) for v in values)

    return (
        f"{name:34s} rms {f(s.rms_m, 1e3, '{:4.0f}')} mm | mean {f(s.mean_m, 1e3, '{:4.0f}')} mm | "
        f"acf(1 s) {f(s.acf_1s)} | 1/e at {f(s.lag_1_e_s, 1.0, '{:4.1f}')} s | "
        f"<0.1 Hz {f(s.low_fraction, 100, '{:3.0f}')} %"
    )


def mean_stats(stats: list[WindowStats]) -> WindowStats:
    def m(name: str) -> list[float]:
        return [float(np.nanmean([getattr(s, name)[i] for s in stats])) for i in range(3)]

    rms = [float(np.sqrt(np.mean([s.rms_m[i] ** 2 for s in stats]))) for i in range(3)]  # of the mean square
    return WindowStats(rms, m("mean_m"), m("acf_1s"), m("lag_1_e_s"), m("low_fraction"))


def params_of(shape: ErrorShape, h: float, v: float, seed: int) -> EstimateErrorParams:
    return EstimateErrorParams(
        h, v, shape.time_constant_s, 0.0, seed, shape.filter_kind, shape.corner_hz, shape.damping
    )


def plot(path: Path, errors: list[np.ndarray], fit) -> None:
    """The recorded autocorrelations (each series faint, the pooled one bold) and both fits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lags = np.arange(fit.acf.size) * SAMPLE_S
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for e in errors:
        for i in range(3):
            ax.plot(lags, autocorrelation(e[:, i], lags.size - 1), color="0.75", lw=0.8)
    ax.plot([], [], color="0.75", lw=0.8, label="recorded, each flight and axis")
    ax.plot(lags, fit.acf, "k", lw=2, label="recorded, pooled")
    for m, style in ((fit.first_order, "--"), (fit.second_order, "-")):
        ax.plot(lags, model_autocorrelation(lags, m.shape), style, lw=1.5, label=f"fit: {m.shape.describe()}")
    ax.axhline(0.0, color="0.5", lw=0.5)
    ax.set_xlabel("lag, s")
    ax.set_ylabel("autocorrelation of estimate - truth")
    ax.set_title("PX4 SIH estimate error, t >= 10 s of both recorded figure-eights")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def print_velocity_coupling() -> None:
    """The velocity estimate's error against e_p' + k e_p (sim/estimate_velocity.py), per flight
    and axis, then k pooled (one horizontal, one vertical), the preset's
    estimate_position_correction_per_s."""
    print("\nthe velocity estimate's error, e_v = e_p' + k e_p (ENU x y z, t >= 10 s):")
    errors = [recorded_velocity_errors(ROOT / "tests" / "data" / "px4-sih" / r) for r in RECORDINGS]

    def js(values: list[float], scale: float, fmt: str) -> str:
        return " ".join(fmt.format(v * scale) for v in values)

    for name, e in zip(RECORDINGS, errors):
        f = fit_coupling([e])
        print(
            f"  {name:22s} RMS {js(f.rms_m_s, 1e3, '{:4.0f}')} mm/s | k {js(f.k_per_s, 1.0, '{:5.3f}')} /s | "
            f"left {js(f.residual_rms_m_s, 1e3, '{:3.0f}')} mm/s | explained {js(f.explained, 100, '{:3.0f}')} %"
        )
    f = fit_coupling(errors, ((0, 1), (2,)))
    noise = fit_velocity_noise(errors, f.k_per_s)
    print(
        f"  pooled, k horizontal {f.k_per_s[0]:.3f} /s, vertical {f.k_per_s[2]:.3f} /s: explained "
        f"{' '.join(f'{100 * x:3.0f}' for x in f.explained)} %\n"
        f'[vehicle] keys of the fit: estimate_velocity_error = "coupled", estimate_position_correction_per_s = '
        f"[{f.k_per_s[0]:.2f}, {f.k_per_s[1]:.2f}, {f.k_per_s[2]:.2f}]"
    )
    print(
        f"  the rest, pooled: {noise.rms_m_s * 1e3:.0f} mm/s RMS, a first order of {noise.time_constant_s:.2f} s "
        f"(lags 0 to {NOISE_FIT_LAGS_S:g} s)\n[vehicle] keys: estimate_velocity_noise_m_s = {noise.rms_m_s:.3f}, "
        f"estimate_velocity_noise_time_constant_s = {noise.time_constant_s:.2f}"
    )


def replay_plot(path: Path) -> None:
    """The runner flight's recorded tracking error (estimate minus reference) against the replay of
    its recorded estimate error into the preset's in-process loop, with the velocity as recorded,
    true, and e_p' + k e_p (sim/estimate_velocity.py)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from offboard.config import loading as config
    from offboard.records.analysis import read_flight_csv
    from sim.estimate_velocity import replay_tracking_error

    run_dir = ROOT / "tests" / "data" / "px4-sih" / "runner-figure-eight"
    cfg = config.load(ROOT / "configs" / "px4-sih.toml", "figure-eight-predicted", {"vehicle": NO_ERROR_MODEL})
    table = read_flight_csv(run_dir / "flight.csv")
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    replays = [(v, *replay_tracking_error(cfg, run_dir, v)) for v in ("recorded", "coupled", "true")]
    labels = {"recorded": "its velocity error as recorded", "coupled": "e_v = e_p' + k e_p", "true": "velocity true"}
    for i, ax in enumerate(axes):
        ax.plot(table.t_s, table.pos_enu_m[:, i] - table.ref_enu_m[:, i], "k", lw=2, label="recorded flight")
        for v, t, e in replays:
            ax.plot(t, e[:, i], lw=1.2, label=f"replayed, {labels[v]}")
        ax.set_ylabel(f"{'xyz'[i]} (ENU), m")
        ax.grid(alpha=0.3)
    axes[0].set_xlim(8.0, float(table.t_s.max()))
    axes[0].legend(fontsize=8, ncol=2)
    axes[0].set_title("PX4 SIH runner figure-eight: estimate minus reference, recorded and replayed")
    axes[-1].set_xlabel("t, s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=100, help="seeded 30 s windows per model (default 100)")
    ap.add_argument("--plot", type=Path, help="write the autocorrelations and the fits to this PNG")
    ap.add_argument(
        "--replay-plot", type=Path, help="write the replay of the runner flight's estimate error to this PNG"
    )
    args = ap.parse_args()
    errors = [recorded_error_enu_m(ROOT / "tests" / "data" / "px4-sih" / r) for r in RECORDINGS]
    print("per axis x y z (ENU), t >= 10 s, the mean kept:")
    for name, e in zip(RECORDINGS, errors):
        print(row(f"recorded {name}", window_stats(e)))
    fit = fit_recordings(errors)
    print(
        f"\nRMS pooled: {fit.horizontal_m * 1e3:.0f} mm per horizontal axis, {fit.vertical_m * 1e3:.0f} mm vertically"
    )
    lags = np.array([0.5, 1.0, 2.0, 3.0, 5.0, 8.0])
    k = np.round(lags / SAMPLE_S).astype(int)
    print(
        "pooled autocorrelation at "
        + ", ".join(f"{x:g}" for x in lags)
        + " s: "
        + " ".join(f"{fit.acf[i]:.3f}" for i in k)
    )
    for label, axes in (("every axis", (0, 1, 2)), ("x, y only", (0, 1)), ("z only", (2,))):
        f = fit if axes == (0, 1, 2) else fit_recordings(errors, axes)
        for m in (f.first_order, f.second_order):
            rho = model_autocorrelation(lags, m.shape)
            print(
                f"  fit on {label:10s}: {m.shape.describe():46s} rms residual {m.rms_residual:.4f}  rho "
                + " ".join(f"{r:.3f}" for r in rho)
            )
    print(
        f"\n{args.windows} seeded {WINDOW_S:g} s windows of each model "
        "(the RMS of the windows' RMS, the mean of the other figures):"
    )
    steps = int(round(WINDOW_S / SAMPLE_S))
    old = ErrorShape("first-order", time_constant_s=3.5)
    for name, shape, h, v in (
        ("first order 3.5 s (0.20 / 0.45 m)", old, 0.20, 0.45),
        ("fitted first order", fit.first_order.shape, fit.horizontal_m, fit.vertical_m),
        ("fitted second order", fit.second_order.shape, fit.horizontal_m, fit.vertical_m),
    ):
        stats = [
            window_stats(simulate_error_enu_m(params_of(shape, h, v, s), SAMPLE_S, steps)) for s in range(args.windows)
        ]
        print(row(name, mean_stats(stats)))
    if args.plot is not None:
        plot(args.plot, errors, fit)
        print(f"\nplot: {args.plot}")
    s2 = fit.second_order.shape
    print(
        f'\n[vehicle] keys of the fit: estimate_error_filter = "second-order", estimate_error_horizontal_m = '
        f"{fit.horizontal_m:.3f}, estimate_error_vertical_m = {fit.vertical_m:.3f}, estimate_error_corner_hz = "
        f"{s2.corner_hz:.4f}, estimate_error_damping = {s2.damping:.3f} (period of the damped oscillation "
        f"{1.0 / (s2.corner_hz * math.sqrt(max(1.0 - s2.damping**2, 1e-12))):.0f} s)"
    )
    print_velocity_coupling()
    if args.replay_plot is not None:
        replay_plot(args.replay_plot)
        print(f"\nreplay plot: {args.replay_plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
