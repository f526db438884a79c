"""The fence on the vehicle as a second layer, as a picture: `python benchmarks/plot_fence_kill.py
[--out docs/fence-kill.png]`

The slow test's flight (tests/fence_support.fly_and_kill, both personalities): the runner flies the
figure at twice the paper's speed with `[fence] enabled`, margin 0.3 m, and is killed by SIGKILL
while the vehicle heads east at > 1 m/s; the vehicle flies its last setpoint on (ArduPilot for its
default GUID_TIMEOUT, PX4 for COM_OF_LOSS_T = 3 s) until its own fence switches it to its hold
(AUTO.LOITER, BRAKE). East position and speed from the vehicle's LOCAL_POSITION_NED as the link
carried it, from the kill on; the bounds, the fence, and the mode change.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # fence_support, runner_support

from fence_support import KILL, MARGIN_M, fly_and_kill  # noqa: E402

HOLD_NAME = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "fence-kill.png"))
    args = ap.parse_args()
    fig, (ax_pos, ax_vel) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for personality, colour in (("px4", "tab:blue"), ("ardupilot", "tab:orange")):
        with tempfile.TemporaryDirectory() as work:
            run = fly_and_kill(personality, Path(work))
        flying = KILL[personality][0]
        changed_s = next(t for t, m in run.modes if t > run.killed_s and m != flying)
        # on the vehicle's clock (lockstep before the kill runs faster than the wall clock)
        kill_v = run.at_kill[3]
        changed_v = next(tv for t, e, ve, tv in run.positions if t >= changed_s) - kill_v
        rows = [(tv - kill_v, e, ve) for t, e, ve, tv in run.positions if tv > kill_v - 3.0]
        t, east, vel = zip(*rows, strict=True)
        fence = run.fence_east_m
        stop = max(e for tv, e, _ in rows if tv > 0) - fence
        label = f"{personality}: {HOLD_NAME[personality]} at {changed_v:.2f} s, stops {stop:.2f} m beyond the fence"
        ax_pos.plot(t, east, color=colour, label=label)
        ax_vel.plot(t, vel, color=colour)
        for ax in (ax_pos, ax_vel):
            ax.axvline(changed_v, color=colour, linestyle=":")
        print(label)
    ax_pos.axhline(fence, color="black", linestyle="--", label=f"the vehicle's fence (bounds + {MARGIN_M:g} m)")
    ax_pos.axhline(fence - MARGIN_M, color="grey", linestyle="-.", label="the bounds (the barrier's)")
    for ax in (ax_pos, ax_vel):
        ax.axvline(0.0, color="red", label="runner killed (SIGKILL)" if ax is ax_pos else None)
        ax.grid(alpha=0.3)
    ax_pos.set_ylabel("east [m], local frame")
    ax_vel.set_ylabel("east speed [m/s]")
    ax_vel.set_xlabel("the vehicle's time since the kill [s] (dotted: the fence's mode change, as seen)")
    ax_pos.legend(fontsize=8, loc="upper center")
    ax_pos.set_title("The runner killed near a bound: the vehicle's own fence stops it")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
