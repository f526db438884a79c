"""The compiled outer law (offboard.kernel, `--law compiled`) against the readable one
(offboard.control): every cycle's command, adaptive state, diagnostics and prediction compared
exactly (==; repr for NaN), and the same exception with the same words, for the plain law
(Methods 1 to 3, both barrier forms, both robust forms, moving corridors, the disturbance and
hover-thrust estimates), the compensated loop (predictor, observer, velocity filter, lag
inversion, rate feed-forward) and the latency-aware loop (late, repeated and reordered samples, a
clock that steps back): on the states of real flights (tests/data tlogs) and on randomized
inputs (hypothesis). And a loopback flight whose every cycle is flown by both (TwinProducer)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offboard.config import loading as config
from offboard.control.barrier import BarrierForm, PositionBounds
from offboard.control.compensation import ChannelLag, CompensatedOuterLoop
from offboard.control.corridor import MovingBox, WidthSchedule
from offboard.control.latency import LatencyAwareOuterLoop, LatencyParams
from offboard.control.outer_loop import Method, OuterParams, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import RobustForm, TranslationalState

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
PX4 = ROOT / "configs" / "px4-sih.toml"
ARDUPILOT = ROOT / "configs" / "ardupilot-sitl.toml"
PAPER = ROOT / "configs" / "paper.toml"


@pytest.fixture(scope="session")
def law():
    """offboard.kernel.law, compiled (or loaded from numba's cache) once for the session."""
    from offboard.kernel import law as k

    ok, why = k.available()
    if not ok:
        pytest.skip(why)
    k.warm_up(None)
    return k


def same(a, b, where: str) -> None:
    """a == b, or (NaN, which is never ==) the same repr: every float to the last bit."""
    if not (a == b or repr(a) == repr(b)):
        pytest.fail(f"{where}: python {a!r}\ncompiled {b!r}")


def run(fn, *args):
    """fn(*args), or its exception as (type, words)."""
    try:
        return fn(*args)
    except (ValueError, ArithmeticError) as exc:
        return (type(exc).__name__, str(exc))


def hover(cfg) -> tuple[float, float, float]:
    return (0.0, 0.0, cfg.model.gravity_m_s2)


# ---- the states of real flights -----------------------------------------------------------------


def tlog_states(path: Path, initial_enu_m) -> list[tuple[float, TranslationalState]]:
    """LOCAL_POSITION_NED of a recorded link as (time s, ENU state), moved so that the first
    sample is at the scenario's initial position."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path))
    out = []
    first = None
    while (msg := m.recv_match(type="LOCAL_POSITION_NED")) is not None:
        pos = (msg.y, msg.x, -msg.z)
        first = first or pos
        p = tuple(pos[i] - first[i] + initial_enu_m[i] for i in range(3))
        out.append((msg.time_boot_ms * 1e-3, TranslationalState(p, (msg.vy, msg.vx, -msg.vz))))  # type: ignore[arg-type]
    m.close()
    return out


RECORDED = {
    "px4-sih figure-eight": (DATA / "px4-sih" / "runner-figure-eight" / "second-link.tlog", PX4),
    "ardupilot-sitl compensated": (DATA / "ardupilot-sitl" / "runner-compensated" / "second-link.tlog", ARDUPILOT),
}


@pytest.fixture(scope="module")
def recorded():
    out = {}
    for name, (tlog, cfg_path) in RECORDED.items():
        cfg = config.load(cfg_path, "figure-eight-compensated")
        states = tlog_states(tlog, cfg.initial_position_enu_m)
        assert len(states) > 1000, name
        out[name] = (cfg, states[:1200])
    return out


def fly_plain(law, cfg, params: OuterParams, samples, where: str) -> int:
    """Both laws over the samples; the number of cycles that produced a command."""
    compiled = law.CompiledOuterStep()
    a_py = a_c = PositionAdaptiveState()
    t0 = samples[0][0]
    flown = 0
    for k, (t, s) in enumerate(samples):
        ref = cfg.reference.sample(t - t0)
        dt = 0.01 if k == 0 else min(max(t - samples[k - 1][0], 0.0), 0.2)
        r_py = run(outer_step, s, ref, params, a_py, dt)
        r_c = run(compiled, s, ref, params, a_c, dt)
        same(r_py, r_c, f"{where} cycle {k}")
        if isinstance(r_py[0], str):
            continue
        a_py, a_c = r_py[1], r_c[1]
        flown += 1
    return flown


def fly_compensated(
    law, cfg, comp, params: OuterParams, samples, where: str, active_from: int = 20, reference_at=None
) -> int:
    reference_at = reference_at or cfg.reference.sample
    py = CompensatedOuterLoop(comp, 0.0, hover(cfg))
    co = law.CompiledCompensatedLoop(comp, 0.0, hover(cfg))
    a_py = a_c = PositionAdaptiveState()
    t0 = samples[0][0]
    flown = 0
    for k, (t, s) in enumerate(samples):
        tf = t - t0
        dt = 0.01 if k == 0 else min(max(t - samples[k - 1][0], 0.0), 0.2)
        active = k >= active_from
        r_py = run(py.step, tf, s, reference_at, params, a_py, dt, active)
        r_c = run(co.step, tf, s, reference_at, params, a_c, dt, active)
        same(r_py, r_c, f"{where} cycle {k}")
        same(py.last_prediction, co.last_prediction, f"{where} cycle {k} prediction")
        if isinstance(r_py[0], str):
            continue
        a_py, a_c = r_py[1], r_c[1]
        flown += 1
    return flown


def fly_aware(law, cfg, lat: LatencyParams, params: OuterParams, cycles, where: str, reference_at=None) -> int:
    """cycles: (now s, sampled s, state) each."""
    reference_at = reference_at or cfg.reference.sample
    py = LatencyAwareOuterLoop(lat, hover(cfg))
    co = law.CompiledLatencyAwareLoop(lat, hover(cfg))
    a_py = a_c = PositionAdaptiveState()
    flown = 0
    last_now = None
    for k, (now, sampled, s) in enumerate(cycles):
        dt = 0.01 if last_now is None else min(max(now - last_now, 0.0), 0.2)
        last_now = now
        r_py = run(py.step, now, sampled, s, reference_at, params, a_py, dt)
        r_c = run(co.step, now, sampled, s, reference_at, params, a_c, dt)
        same(r_py, r_c, f"{where} cycle {k}")
        same(py.last_prediction, co.last_prediction, f"{where} cycle {k} prediction")
        same(py.last_horizon_s, co.last_horizon_s, f"{where} cycle {k} horizon")
        same(
            (py.older_samples, py.observed_bias_m_s2, py.thrust_scale_hat),
            (co.older_samples, co.observed_bias_m_s2, co.thrust_scale_hat),
            f"{where} cycle {k} observer",
        )
        if isinstance(r_py[0], str):
            continue
        a_py, a_c = r_py[1], r_c[1]
        flown += 1
    return flown


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_recorded_flights_states_give_the_same_commands(law, recorded, name):
    cfg, samples = recorded[name]
    for method in Method:
        params = cfg.outer_params(method)
        assert fly_plain(law, cfg, params, samples, f"{name} plain {method.value}") > 500
        assert fly_compensated(law, cfg, cfg.compensation, params, samples, f"{name} compensated {method.value}") > 500
    # the recorded states through the latency-aware law: each state 20 ms old, every 7th repeated
    # and every 11th one older than the newest (a reordering link)
    lat = LatencyParams(True, 0.1, 0.01, ChannelLag(0.03, 0.12), ChannelLag(0.01, 0.05))
    t0 = samples[0][0]
    cycles = []
    for k, (t, _) in enumerate(samples):
        j = k - 1 if k % 7 == 0 and k else (k - 3 if k % 11 == 0 and k > 3 else k)
        cycles.append((t - t0 + 0.02, samples[j][0] - t0, samples[j][1]))
    assert fly_aware(law, cfg, lat, cfg.outer_params(Method.ADAPTIVE), cycles, f"{name} aware") > 500


# ---- randomized inputs ---------------------------------------------------------------------------

unit = st.floats(0.0, 1.0)


@st.composite
def outer_params(draw, cfg) -> OuterParams:
    """The config's law with every option drawn: method, barrier form, robust form, gains, the
    estimates, the cross weight, the limits, and (centered) a moving corridor's walls now."""
    params = cfg.outer_params(draw(st.sampled_from(list(Method))))
    bs = replace(
        params.backstepping,
        robust_form=draw(st.sampled_from(list(RobustForm))),
        adapt_lambda=draw(st.sampled_from([0.0, 0.001, 0.5])),
        disturbance_gain=draw(st.sampled_from([(0.0, 0.0, 0.0), (2.0, 2.0, 0.0), (2.0, 3.0, 4.0)])),
        thrust_gain=0.0,
        cross_weight=draw(st.sampled_from([1.0, 3.0])),
    )
    if bs.disturbance_gain[2] == 0.0:
        bs = replace(bs, thrust_gain=draw(st.sampled_from([0.0, 0.05])))
    lim = replace(params.limits, max_tilt_rad=draw(st.sampled_from([0.3, 0.5, 1.0])))
    kind = draw(st.sampled_from(["fixed", "paper", "corridor"]))
    b = params.bounds
    if kind == "paper":
        bounds = PositionBounds((-2.5, -2.0, -0.5), (2.5, 2.0, 4.0), BarrierForm.PAPER)
    elif kind == "corridor":
        box = MovingBox(
            (0.0, 0.0, cfg.initial_position_enu_m[2]),
            WidthSchedule((2.5, 2.0, 1.0), draw(st.sampled_from([1.0, 0.6])), 1.0, 3.0),
            (draw(st.floats(-0.2, 0.2)), 0.0, 0.0),
            (draw(st.floats(0.0, 0.3)), draw(st.floats(0.0, 0.3)), 0.1),
            draw(st.floats(0.0, 2.0)),
        )
        bounds = box.bounds_at(draw(st.floats(0.0, 5.0)))
    else:
        bounds = b
    return replace(params, backstepping=bs, limits=lim, bounds=bounds)


@st.composite
def walk(draw, cfg, n: int):
    """n states around the reference (some far off: out of bounds, limits), times with jitter."""
    seed = draw(st.integers(0, 2**31))
    import random

    rng = random.Random(seed)
    far = draw(st.sampled_from([0.05, 0.5, 3.0]))
    out = []
    t = 0.0
    for _ in range(n):
        t += rng.choice([0.01, 0.01, 0.0, 0.013, 0.02, 0.004])
        r = cfg.reference.sample(t)
        p = tuple(r.pos_enu_m[i] + rng.gauss(0.0, far * 0.3) for i in range(3))
        v = tuple(r.vel_enu_m_s[i] + rng.gauss(0.0, far) for i in range(3))
        out.append((t, TranslationalState(p, v)))  # type: ignore[arg-type]
    return out


@st.composite
def phase_reference(draw, cfg):
    """The reference as the runner hands it to the law, in each form the compiled law meets: the
    config's own `sample` and offboard.runner.flight.PhaseReference of it, of a Blend from a hover
    into it, of a Shifted one (each sampled in the kernel), with a phase start and a yaw offset;
    and a plain function (sampled by the wrapper, in Python)."""
    from offboard.reference.trajectory import Blend, Hover, Shifted
    from offboard.runner.flight import PhaseReference

    ref = cfg.reference
    form = draw(st.sampled_from(["sample", "phase", "blend", "shifted", "function"]))
    if form == "sample":
        return ref.sample
    if form == "function":
        return lambda t: ref.sample(t)
    if form == "blend":
        ref = Blend(
            Hover(cfg.initial_position_enu_m, cfg.initial_yaw_enu_rad), ref, 0.0, draw(st.sampled_from([0.2, 4.0]))
        )
    elif form == "shifted":
        ref = Shifted(ref, (0.1, -0.2, 0.05), draw(st.sampled_from([0.0, 0.3])))
    return PhaseReference(ref, draw(st.sampled_from([0.0, 0.25])), draw(st.sampled_from([0.0, 0.1])))


QUICK = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
CFG_PX4 = config.load(PX4, "figure-eight-compensated")
CFG_AP = config.load(ARDUPILOT, "figure-eight-compensated")
CFG_PAPER = config.load(PAPER, "best")


@QUICK
@given(data=st.data())
def test_randomized_plain_law(law, data):
    cfg = data.draw(st.sampled_from([CFG_PX4, CFG_PAPER]))
    params = data.draw(outer_params(cfg))
    fly_plain(law, cfg, params, data.draw(walk(cfg, 40)), "plain")


@QUICK
@given(data=st.data())
def test_randomized_compensated_loop(law, data):
    cfg = data.draw(st.sampled_from([CFG_PX4, CFG_AP]))
    params = data.draw(outer_params(cfg))
    c = cfg.compensation
    lead = data.draw(st.sampled_from(["invert_lag", "rate_feedforward", "none"]))
    comp = replace(
        c,
        horizontal=ChannelLag(data.draw(st.sampled_from([0.0, 0.03, 0.1015])), data.draw(st.sampled_from([0.0, 0.15]))),
        vertical=ChannelLag(data.draw(st.sampled_from([0.0, 0.02])), data.draw(st.sampled_from([0.0, 0.05]))),
        predict_delay=data.draw(st.booleans()),
        invert_lag=lead == "invert_lag",
        rate_feedforward=lead == "rate_feedforward",
        lag_gain=data.draw(st.sampled_from([1.0, 0.5])),
        velocity_crossover_s=data.draw(st.sampled_from([0.0, 0.05])),
        observer_time_constant_s=data.draw(st.sampled_from([0.5, 0.05])),
    )
    states, active_from = data.draw(walk(cfg, 40)), data.draw(st.integers(0, 10))
    fly_compensated(law, cfg, comp, params, states, "compensated", active_from, data.draw(phase_reference(cfg)))


@QUICK
@given(data=st.data())
def test_randomized_latency_aware_loop(law, data):
    cfg = data.draw(st.sampled_from([CFG_PX4, CFG_PAPER]))
    params = data.draw(outer_params(cfg))
    lat = LatencyParams(
        True,
        0.1,
        data.draw(st.sampled_from([0.0, 0.01, 0.03])),
        ChannelLag(data.draw(st.sampled_from([0.0, 0.03])), data.draw(st.sampled_from([0.0, 0.12]))),
        ChannelLag(data.draw(st.sampled_from([0.0, 0.01])), data.draw(st.sampled_from([0.0, 0.05]))),
        data.draw(st.sampled_from([0.2, 0.02])),
    )
    states = data.draw(walk(cfg, 40))
    cycles = []
    for k, (t, _) in enumerate(states):
        # the sample's age, a repeated or an older sample, and now stepping back a little
        back = data.draw(st.sampled_from([0, 0, 0, 1, 3]))
        j = max(0, k - back)
        now = t + data.draw(st.sampled_from([0.0, 0.015, 0.04, -0.003]))
        cycles.append((now, states[j][0], states[j][1]))
    fly_aware(law, cfg, lat, params, cycles, "aware", data.draw(phase_reference(cfg)))


def test_compiled_law_refuses_what_the_reference_refuses(law):
    """A measured state outside the bounds, a reference outside them, a NaN state: the same
    exception and words (OutOfBoundsError, ValueError, NonFiniteCommandError)."""
    cfg = CFG_PX4
    params = cfg.outer_params(Method.ADAPTIVE)
    ref = cfg.reference.sample(0.0)
    a = PositionAdaptiveState()
    compiled = law.CompiledOuterStep()
    cases = [
        TranslationalState((9.0, 0.0, 2.0), (0.0, 0.0, 0.0)),
        TranslationalState((math.nan, 0.0, 2.0), (0.0, 0.0, 0.0)),
        TranslationalState((0.0, 0.0, 2.0), (math.nan, 0.0, 0.0)),
        TranslationalState((0.0, 0.0, 2.0), (math.inf, 0.0, 0.0)),
    ]
    seen = set()
    for s in cases:
        for m in Method:
            p = cfg.outer_params(m)
            r_py = run(outer_step, s, ref, p, a, 0.01)
            same(r_py, run(compiled, s, ref, p, a, 0.01), f"{s} {m}")
            seen.add(r_py[0] if isinstance(r_py[0], str) else "command")
    assert {"OutOfBoundsError", "command"} <= seen, seen
    far = replace(ref, pos_enu_m=(0.0, 0.0, 9.0))
    r_py = run(outer_step, cases[0], far, params, a, 0.01)
    assert r_py[0] == "OutOfBoundsError"


# ---- a loopback flight flown by both ------------------------------------------------------------


class TwinProducer:
    """Both paths' AttitudeProducer on every cycle's same inputs: the compiled one's setpoint is
    sent, and each cycle's setpoint, adaptive state and record fields must be the Python one's."""

    def __init__(self, cfg, vehicle):
        from offboard.runner import Law
        from offboard.runner.flight import AttitudeProducer

        args = (cfg, vehicle.thrust_model, vehicle.thrust_range, outer_step)
        self.python = AttitudeProducer(*args, Law.PYTHON)
        self.compiled = AttitudeProducer(*args, Law.COMPILED)
        self.cycles = 0

    def safe_setpoint(self, state, plan):
        return self.python.safe_setpoint(state, plan)

    def start(self, t_s):
        self.python.start(t_s)
        self.compiled.start(t_s)

    def produce(self, *args):
        import time

        t0 = time.perf_counter()
        a = run(self.python.produce, *args)
        t1 = time.perf_counter()
        b = run(self.compiled.produce, *args)
        t2 = time.perf_counter()
        # the slowest cycle (python s, compiled s, which): a compile in flight would show here
        self.slowest = max(getattr(self, "slowest", (0.0, 0.0, 0)), (t1 - t0, t2 - t1, self.cycles), key=lambda x: x[1])
        same(a, b, f"cycle {self.cycles}")
        self.cycles += 1
        if isinstance(a, tuple):
            return self.python.produce(*args)  # raises it
        return b

    def estimates(self, adaptive):
        a, b = self.python.estimates(adaptive), self.compiled.estimates(adaptive)
        same(a, b, "estimates")
        return b


@pytest.mark.timeout(120)
@pytest.mark.parametrize("law_section", ["compensated", "aware"])
def test_a_loopback_flight_flies_the_same_commands_on_both_paths(law, tmp_path, law_section):
    """PX4 personality, lockstep, the compensated preset (or the latency-aware law on the plain
    figure-eight): the compiled producer flies, the Python one is asked the same every cycle."""
    from runner_support import write_config

    from offboard.link.endpoint import parse_endpoint
    from offboard.link.link import Link
    from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
    from sim.vehicle_process import SimVehicle

    # each cycle flies both producers (the Python one at ~1 ms): room for a loaded machine
    sections: dict = {"runner": {"heartbeat_timeout_s": 5.0, "telemetry_max_age_s": 1.0}}
    preset = "figure-eight-compensated"
    if law_section == "aware":
        preset = "figure-eight"
        sections["latency"] = {"aware": True, "worst_age_s": 0.05, "setpoint_delay_s": 0.01}
    cfg_path = write_config(tmp_path / "twin.toml", PX4, **sections)
    cfg = config.load(cfg_path, preset)
    twins: list[TwinProducer] = []

    def factory(vehicle, _step_fn, _scenario_s, _log):
        twins.append(TwinProducer(cfg, vehicle))
        return twins[-1]

    with SimVehicle("px4", cfg_path, preset, spawn="hover", lockstep=True) as v:
        link = Link(parse_endpoint(v.connect))
        try:
            settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=4.0)
            result = Runner(cfg, settings, link, producer_factory=factory, handle_signals=False).run()
        finally:
            link.close()
    assert result.outcome is Outcome.COMPLETED, (result.reason, getattr(twins[0], "slowest", None) if twins else None)
    events = "\n".join(f"{e.t_s:.3f} {e.kind} {e.text}" for e in result.events)
    assert twins and twins[0].cycles >= 400, events  # the 4 s scenario (its blend-in included), at 100 Hz


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    angles=st.tuples(st.floats(-3.2, 3.2), st.floats(-1.6, 1.6), st.floats(-7.0, 7.0)),
    thrust=st.one_of(st.floats(-5.0, 80.0), st.sampled_from([math.nan, math.inf, 0.0])),
    rate=st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)),
    hover=st.floats(0.05, 0.95),
    tilt=st.sampled_from([None, 0.3, 0.5236, 1.2]),
    nan_in_r=st.booleans(),
)
def test_the_compiled_setpoint_is_the_links(law, angles, thrust, rate, hover, tilt, nan_in_r):
    """offboard.link.setpoint.setpoint_from_command and the compiled one (CompiledSetpoint): the
    same quaternion, rate and thrust to the last bit, or the same InvalidSetpointError."""
    from offboard.control.types import AttitudeThrustCommand
    from offboard.conversions import frames
    from offboard.conversions.thrust_model import ThrustModel
    from offboard.link.setpoint import setpoint_from_command, thrust_range

    R = frames.matrix_from_euler_zyx(*angles)
    if nan_in_r:
        R = (math.nan, *R[1:])
    cmd = AttitudeThrustCommand(thrust, R, rate)
    model = ThrustModel(1.3, 9.80665, hover)
    rng = thrust_range(model, 0.5, 18.0)
    a = run(setpoint_from_command, cmd, model, rng, True, tilt)
    same(a, run(law.CompiledSetpoint(model, rng, tilt), cmd), f"{cmd}")


@QUICK
@given(data=st.data())
def test_the_compiled_reference_is_the_phase_references(law, data):
    """FlightControl's reference at the state's time (law.CompiledReference, what --law compiled
    samples it with) against the reference's own call, in each form and at times across a
    blend-in (before, through, after) and a phase's start."""
    cfg = data.draw(st.sampled_from([CFG_PX4, CFG_PAPER, CFG_AP]))
    reference_at = data.draw(phase_reference(cfg))
    sampler = law.CompiledReference()
    for t in data.draw(st.lists(st.floats(-1.0, 60.0), min_size=5, max_size=20)):
        same(reference_at(t), sampler(reference_at, t), f"{reference_at} at {t!r}")


def test_the_warm_up_leaves_nothing_to_compile_in_flight(law):
    """Every entry point of the compiled law has its one compiled form once warm_up has run (a
    compile in flight took 1 to 2 s: the vehicle's offboard-loss failsafe)."""
    from offboard.kernel import setpoint, steps

    entries = [getattr(steps, n) for n in dir(steps) if hasattr(getattr(steps, n), "signatures")]
    entries.append(setpoint.setpoint_of)
    public = [e for e in entries if e.py_func.__module__ in (steps.__name__, setpoint.__name__)]
    public = [e for e in public if not e.__name__.startswith("_") and e.__name__ != "quat_wxyz_from_matrix"]
    assert len(public) >= 7
    for e in public:
        assert len(e.signatures) == 1, (e.__name__, e.signatures)


def test_without_numba_the_runner_says_so_in_one_line_and_flies_the_python_law(monkeypatch):
    """--law compiled where numba is not importable: one setup line, the readable law, and
    summary.json's info says which law flew (no numba needed for this test)."""
    import time

    from offboard.kernel import law as k
    from offboard.runner import Law, RunnerSettings
    from offboard.runner.journal import Journal
    from offboard.runner.runner import ready_law

    monkeypatch.setattr(k, "available", lambda: (False, "numba is not importable (No module named 'numba')"))
    journal = Journal(time.monotonic)
    s = ready_law(RunnerSettings.from_config(CFG_PX4, law=Law.COMPILED), journal)
    assert s.law is Law.PYTHON and journal.info["law"] == "python"
    lines = [e.text for e in journal.events]
    assert lines == ["numba is not importable (No module named 'numba'): flying the readable Python law (--law python)"]


def test_with_numba_the_law_is_ready_before_the_flight_and_recorded(law):
    import time

    from offboard.runner import Baseline, Law, RunnerSettings
    from offboard.runner.journal import Journal
    from offboard.runner.runner import ready_law

    journal = Journal(time.monotonic)
    s = ready_law(RunnerSettings.from_config(CFG_PX4, law=Law.COMPILED), journal)
    assert s.law is Law.COMPILED and journal.info["law"] == "compiled" and journal.info["law_ready_s"] >= 0.0
    s = ready_law(RunnerSettings.from_config(CFG_PX4, law=Law.PYTHON), journal)
    assert s.law is Law.PYTHON and journal.info["law"] == "python"
    # the baseline flies no law of ours: nothing compiled is loaded mid-flight for its reference
    s = ready_law(RunnerSettings.from_config(CFG_PX4, law=Law.COMPILED, baseline=Baseline.POSITION), journal)
    assert s.law is Law.PYTHON and journal.info["law"] == "python"
