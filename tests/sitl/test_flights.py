"""Real flights of the CLI on a fresh PX4 SITL (SIH) and a fresh ArduCopter SITL: the default
preset from a cold boot, the compensated figure-eight, and the autopilot's own controller."""

from __future__ import annotations

import pytest

from sitl.flights import fly_args

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

KINDS = ["px4", "ardupilot"]
# RMS tracking error vs the vehicle's estimate, figure-eight-compensated (issue 16's targets)
COMPENSATED_RMS_M = {"px4": 0.025, "ardupilot": 0.003}
TRUTH_OVER_ESTIMATE_ERROR = 1.1  # RMS vs truth at most this x the estimator's own error


def assert_completed(run, summary) -> None:
    assert run.rc == 0, run.describe()
    assert summary is not None, f"no summary.json: {run.describe()}"
    assert summary["outcome"] == "completed", run.describe()
    assert summary["exit_code"] == 0
    assert summary["failsafe"] is None, summary["failsafe"]
    assert summary["metrics"] is not None


@pytest.mark.parametrize("kind", KINDS)
def test_cold_boot_default_preset(sitl, kind):
    """The runner started at the same moment as the autopilot, with the config's default preset:
    it waits for the vehicle to be ready, takes off, flies and completes without a failsafe."""
    ap = sitl.start(kind, wait=False)
    run = sitl.run(fly_args(ap))
    run.wait()
    summary = run.summary
    assert_completed(run, summary)
    assert summary["info"]["landed_start"] is True


@pytest.mark.parametrize("kind", KINDS)
def test_compensated_figure_eight(sitl, kind):
    """`figure-eight-compensated` meets its targets: RMS vs the estimate <= 25 mm (PX4 SIH) /
    3 mm (ArduPilot), and vs the simulator's truth within 1.1 x the estimator's own error."""
    ap = sitl.start(kind)
    run = sitl.run(fly_args(ap, "--preset", "figure-eight-compensated"))
    run.wait()
    summary = run.summary
    assert_completed(run, summary)
    rms = summary["metrics"]["rms_position_error_m"]
    truth = summary["truth"]
    assert truth is not None and truth["truth_rows"] > 0, "no ground truth in the summary"
    print(
        f"{kind} compensated: RMS vs estimate {rms * 1e3:.1f} mm, vs truth {truth['rms_vs_truth_m'] * 1e3:.1f} mm, "
        f"estimate's own error {truth['estimate_error_rms_m'] * 1e3:.1f} mm"
    )
    assert rms <= COMPENSATED_RMS_M[kind], f"RMS vs estimate {rms * 1e3:.1f} mm > {COMPENSATED_RMS_M[kind] * 1e3:g} mm"
    assert truth["rms_vs_truth_m"] <= TRUTH_OVER_ESTIMATE_ERROR * truth["estimate_error_rms_m"], truth


@pytest.mark.parametrize("kind", KINDS)
def test_baseline_position(sitl, kind):
    """`--baseline position`: the autopilot's own position controller flies the same reference."""
    ap = sitl.start(kind)
    run = sitl.run(fly_args(ap, "--baseline", "position"))
    run.wait()
    summary = run.summary
    assert_completed(run, summary)
    assert summary["baseline"] == "position"
