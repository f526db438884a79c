"""The simulated vehicle's airframe on the compiled kernel (sim.airframe.CompiledAirframe) against
the readable Python airframe (sim.airframe.Airframe): the same plant state, law estimates, clock
and last outputs bit for bit (==) after every command of randomized sequences, on the paper's law
(its error and robust forms) and on randomized identified inner loops; the vehicle's option
(--airframe, numba missing -> python in one line); and one loopback lockstep flight over UDP
whose flight.csv is the same with either airframe.

The kernel loads from numba's on-disk cache (a cold compile once per machine, not per test)."""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offboard.config import loading as config
from offboard.control.attitude import AttitudeAdaptiveState, AttitudeErrorForm
from offboard.control.types import AttitudeThrustCommand, RobustForm
from offboard.conversions.frames import matrix_from_euler_zyx
from sim.airframe import AIRFRAMES, Airframe, AirframeRates, make_airframe
from sim.dynamics import PlantState
from sim.inner_loop_model import AxisModel, InnerLoopModelParams
from sim.vehicle import airframe_kind
from tests.runner_support import write_config

pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parents[2]
CFG = config.load(ROOT / "configs/paper.toml", "best", barrier_law=False)

small = st.floats(-0.5, 0.5)
angle = st.floats(-0.7, 0.7)
rate = st.floats(-3.0, 3.0)
vec3 = st.tuples(rate, rate, rate)
zero_or = st.one_of(st.just((0.0, 0.0, 0.0)), vec3)  # feed-forward off (the usual) or on
command = st.tuples(
    st.floats(0.0, 45.0),  # thrust, N
    angle,
    angle,
    st.floats(-math.pi, math.pi),  # R_d as roll, pitch, yaw
    zero_or,  # rate feed-forward
    zero_or,  # its derivative
    st.one_of(st.just(1), st.integers(2, 250)),  # inner periods held (1: Airframe.inner_step)
)
initial = st.tuples(
    st.tuples(small, small, small), st.tuples(small, small, small), angle, angle, st.floats(-3.0, 3.0), vec3
)


def _pair(rates: AirframeRates, start, t0_s: float, inner_model=None, attitude=CFG.attitude):
    pos, vel, roll, pitch, yaw, w = start
    s = PlantState(pos, vel, matrix_from_euler_zyx(roll, pitch, yaw), w)
    py = make_airframe("python", CFG.plant, attitude, rates, s, t0_s, inner_model)
    return py, make_airframe("compiled", CFG.plant, attitude, rates, s, t0_s, inner_model)


def _same(a: Airframe, b: Airframe, where: str) -> None:
    """Every value the same float (compared by repr: exact for finite floats, and a NaN where the
    other has one; == says nan != nan, and a command hypothesis found diverges both to NaN)."""
    for name in ("x", "state", "t_s", "attitude_adaptive", "last_torque_flu_n_m", "last_thrust_n"):
        assert repr(getattr(b, name)) == repr(getattr(a, name)), (name, where)
    assert b.is_finite() == a.is_finite(), where


def _fly_both(a: Airframe, b: Airframe, commands) -> None:
    for i, (thrust, roll, pitch, yaw, ff, ffd, n) in enumerate(commands):
        cmd = AttitudeThrustCommand(thrust, matrix_from_euler_zyx(roll, pitch, yaw), ff, ffd)
        if n == 1:
            a.inner_step(cmd)
            b.inner_step(cmd)
        else:
            a.advance(cmd, n / a.rates.inner_hz)
            b.advance(cmd, n / b.rates.inner_hz)
        _same(a, b, f"after command {i}: {cmd}, {n} inner periods")
        if not a.is_finite():
            return


SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(
    start=initial,
    commands=st.lists(command, min_size=1, max_size=40),
    substeps=st.sampled_from([1, 2]),
    t0_s=st.sampled_from([0.0, 3.25]),
    error_form=st.sampled_from(list(AttitudeErrorForm)),
    robust_form=st.sampled_from(list(RobustForm)),
)
def test_paper_law_the_same_bit_for_bit(start, commands, substeps, t0_s, error_form, robust_form):
    attitude = dataclasses.replace(CFG.attitude, error_form=error_form, robust_form=robust_form)
    a, b = _pair(AirframeRates(1000.0, 1000.0 * substeps), start, t0_s, attitude=attitude)
    _fly_both(a, b, commands)


axis = st.builds(
    AxisModel,
    st.sampled_from(["first", "second"]),
    st.sampled_from([0.0, 0.001, 0.004, 0.0175, 0.03]),  # delay, s
    st.floats(0.02, 0.3),  # time constant, s
    st.floats(5.0, 40.0),  # natural frequency, rad/s
    st.floats(0.3, 1.2),  # damping
    st.floats(0.8, 1.2),  # gain
)


@SETTINGS
@given(
    start=initial,
    commands=st.lists(command, min_size=1, max_size=40),
    roll=axis,
    pitch=axis,
    yaw=axis,
    thrust_delay_s=st.sampled_from([0.0, 0.002, 0.02]),
    thrust_tau_s=st.floats(0.01, 0.2),
    hover=st.floats(0.3, 0.7),
)
def test_identified_inner_loop_the_same_bit_for_bit(
    start, commands, roll, pitch, yaw, thrust_delay_s, thrust_tau_s, hover
):
    il = InnerLoopModelParams(
        roll, pitch, yaw, thrust_delay_s, thrust_tau_s, 9.81 / hover, hover, 40.0, CFG.plant.mass_kg, 9.81
    )
    a, b = _pair(AirframeRates(1000.0, 1000.0), start, 0.0, il)
    _fly_both(a, b, commands)
    # put down (sim.flight_control.put_down): the state set, the channels at rest at its attitude
    s = PlantState((0.1, 0.2, 0.0), (0.0, 0.0, 0.0), matrix_from_euler_zyx(0.0, 0.0, 0.4), (0.0, 0.0, 0.0))
    for af in (a, b):
        af.state = s
        af.attitude_adaptive = AttitudeAdaptiveState()
    _same(a, b, "after put down")
    _fly_both(a, b, commands)


def test_the_configs_identified_loop_and_a_ground_contact_the_same():
    """The predicted vehicle's identified loop (configs/px4-sih.toml), landing on the ground as
    sim.flight_control steps it: inner period by inner period, x written back by the ground."""
    from sim.closed_loop import identified_inner_loop
    from sim.ground import Ground, GroundParams

    cfg = config.load(ROOT / "configs/px4-sih.toml", "figure-eight-predicted", barrier_law=False)
    il = identified_inner_loop(cfg)
    assert il is not None
    s = PlantState((0.0, 0.0, 0.3), (0.2, 0.0, -0.5), matrix_from_euler_zyx(0.05, -0.02, 1.0), (0.0, 0.0, 0.0))
    pair = [make_airframe(k, cfg.plant, cfg.attitude, AirframeRates(1000.0, 1000.0), s, 0.0, il) for k in AIRFRAMES]
    grounds = [Ground(GroundParams(0.0), cfg.plant.mass_kg, cfg.plant.gravity_m_s2) for _ in pair]
    cmd = AttitudeThrustCommand(0.7 * cfg.plant.mass_kg * 9.81, matrix_from_euler_zyx(0.0, 0.0, 1.0))
    for k in range(1500):
        for af, g in zip(pair, grounds):
            af.inner_step(cmd)
            af.x, _ = g.constrain(af.x, cmd.thrust_n)
        _same(pair[0], pair[1], f"inner period {k}")
    assert grounds[0].touchdowns == grounds[1].touchdowns >= 1


def test_without_numba_the_python_airframe_flies_with_one_note(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)  # `import numba` raises ImportError
    kind, note = airframe_kind("compiled")
    assert kind == "python"
    assert note.startswith("the compiled airframe is not available (numba is not importable")
    assert "\n" not in note
    assert airframe_kind("python") == ("python", "")


def test_a_vehicle_without_numba_flies_the_python_airframe_and_says_so_in_one_line(tmp_path, monkeypatch):
    """The vehicle process with a numba that cannot be imported: one line on stderr, then the
    ready line and the vehicle serving (sim.vehicle_process.SimVehicle keeps the note)."""
    from sim.vehicle_process import SimVehicle

    fake = tmp_path / "no-numba" / "numba"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('numba hidden by the test')\n")
    monkeypatch.setenv("PYTHONPATH", f"{fake.parent}{os.pathsep}{ROOT}")
    with SimVehicle("px4", None, None, spawn="hover", lockstep=True) as v:
        out = v.output()
        note = v.airframe_note
    assert note == (
        "the compiled airframe is not available (numba is not importable (numba hidden by the test)): "
        "the Python airframe flies"
    )
    lines = [ln for ln in out.splitlines() if "airframe" in ln]
    assert lines == [f"vehicle: {note}"], out
    assert "Traceback" not in out and v.ready_line.startswith("vehicle ready:")


def test_airframe_option_in_help_and_a_wrong_one_refused():
    for cmd in (["vehicle"], ["sim"]):
        out = subprocess.run(
            [sys.executable, "-m", "offboard_cli", *cmd, "--help"], cwd=ROOT, capture_output=True, text=True
        )
        assert out.returncode == 0 and "--airframe {compiled,python}" in out.stdout, out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "sim", "--personality", "px4", "--airframe", "fortran"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "--airframe" in bad.stderr and "invalid choice" in bad.stderr


# the flight.csv columns that hold wall-clock measurements, the vehicle's clock (when the runner
# connected: the start-up race) or the ground truth (HIL_STATE_QUATERNION carries no timestamp, as
# PX4 SIH's: the runner pairs it with a row by its arrival), not the flight
_WALL_COLUMNS = {"t_vehicle", "age_position_s", "age_attitude_s", "compute_s", "age_s", "x_true", "y_true", "z_true"}


def _fly_loopback(tmp_path: Path, airframe: str, cfg_path: Path) -> list[dict]:
    from sim.vehicle_process import SimVehicle

    log = tmp_path / airframe
    # a slow client's pause must not let simulated time run on its own (that would make the
    # flight depend on the wall clock): the vehicle waits 10 s for each setpoint
    extra = ["--lockstep-idle", "10"]
    with SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=True, airframe=airframe, extra_args=extra) as v:
        out = subprocess.run(
            [sys.executable, "-m", "offboard_cli", "fly", "--connect", v.connect, "--config", str(cfg_path),
             "--lockstep", "--log-dir", str(log), "--quiet", "--no-report"],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    with open(log / "flight.csv") as fh:
        return list(csv.DictReader(fh))


def test_a_loopback_flight_is_the_same_with_either_airframe(tmp_path):
    """The paper's scenario (4 s) over real UDP in lockstep, without the plant's disturbances (so
    that the vehicle's hold before the flight starts, as long as the start-up race makes it, is
    an exact fixed point): every recorded value of the flight the same."""
    zero = [0.0, 0.0, 0.0]
    cfg_path = write_config(
        tmp_path / "c.toml",
        scenario={"duration_s": 4.0},
        plant={"force_disturbance_bias_n": zero, "force_disturbance_amplitude_n": zero,
               "torque_disturbance_bias_n_m": zero, "torque_disturbance_amplitude_n_m": zero},
    )  # fmt: skip
    compiled = _fly_loopback(tmp_path, "compiled", cfg_path)
    python = _fly_loopback(tmp_path, "python", cfg_path)
    assert len(compiled) == len(python) >= 400
    flown = [k for k in compiled[0] if k not in _WALL_COLUMNS]
    assert {"x", "y", "z", "vx", "roll", "q_ned_frd_w", "rate_frd_x", "U1", "eta_a_x"} <= set(flown)
    for i, (a, b) in enumerate(zip(compiled, python)):
        for k in flown:
            assert a[k] == b[k], f"row {i} column {k}: compiled {a[k]}, python {b[k]}"
    moved = {round(float(r["x"]), 3) for r in compiled}
    assert len(moved) > 100  # it flew the scenario, not a hold
