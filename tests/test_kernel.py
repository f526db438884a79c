"""The compiled kernel (sim/kernel) against the readable reference (sim.closed_loop.run): full
records compared value for value (NaN where the reference has NaN), with the same row counts,
end times and reasons, on every preset of the configs and on randomized vehicles, states, options
and link impairments; its fallback path; `offboard compare --engine / --link`.

The kernel compiles once per session (or loads numba's on-disk cache): the `kernel` fixture."""

from __future__ import annotations

import dataclasses as dc
import json
import math
import random

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.control.outer_loop import Method
from offboard.control.types import RobustForm
from offboard_cli import main
from sim.batch import fly_batch
from sim.link_impairment import LinkImpairment

pytest.importorskip("numba")


@pytest.fixture(scope="session")
def kernel():
    from sim import kernel as k

    k.warm_up(stream=None)
    return k


def assert_same_flights(cfgs, method, impairments=None):
    """The kernel's BatchRecord equals the reference's bit for bit (and says the same)."""
    ref = fly_batch(cfgs, method, impairments, engine="reference")
    ker = fly_batch(cfgs, method, impairments, engine="kernel")
    assert ker.engine == "kernel" and ref.engine == "reference"
    for i in range(len(cfgs)):
        where = f"flight {i} ({cfgs[i].preset}, {method.value})"
        assert ker.rows_flown[i] == ref.rows_flown[i], where
        a, b = ker.values[i], ref.values[i]
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        if not same.all():
            k, j = np.argwhere(~same)[0]
            pytest.fail(f"{where}: row {k} column {ref.columns[j]}: kernel {a[k, j]!r}, reference {b[k, j]!r}")
        assert ker.reasons[i] == ref.reasons[i], where
    np.testing.assert_array_equal(ker.diverged, ref.diverged)
    np.testing.assert_array_equal(ker.failsafe, ref.failsafe)
    np.testing.assert_array_equal(ker.diverged_at_s, ref.diverged_at_s)
    return ref


PRESETS = [("configs/paper.toml", name, 2.0) for name in ("paper", "paper-1khz", "retuned", "best")] + [
    (f"configs/{f}", name, 1.5)
    for f in ("px4-sih.toml", "ardupilot-sitl.toml")
    for name in ("figure-eight", "hover", "circle", "figure-eight-predicted")
]


@pytest.mark.parametrize("method", list(Method), ids=lambda m: m.value)
def test_every_preset_flies_the_same(kernel, method):
    cfgs = [config.load(f, name, {"scenario": {"duration_s": d}}) for f, name, d in PRESETS]
    ref = assert_same_flights(cfgs, method)
    assert ref.diverged[0] and not ref.diverged[3]  # the paper's printed step diverges; best does not


@pytest.mark.slow
@pytest.mark.parametrize("method", list(Method), ids=lambda m: m.value)
def test_a_full_paper_flight_is_the_same(kernel, method):
    """The whole 50 s of the best preset (the paper scenario)."""
    assert_same_flights([config.load("configs/paper.toml", "best")], method)


def _edge_cases() -> list:
    """(config, link) pairs that end early in every way sim.closed_loop words (configs past what
    load() accepts are built with dataclasses.replace)."""
    load = config.load
    short = {"scenario": {"duration_s": 1.0}}
    near = {"scenario": {"duration_s": 1.0, "initial_position_m": [2.0, 0.0, 0.0]}}
    best = load("configs/paper.toml", "best", short)
    pushed = load("configs/paper.toml", "best", near | {"plant": {"force_disturbance_bias_n": [40.0, 0, 0]}})
    bs = best.backstepping
    below = dc.replace(best, initial_position_enu_m=(-0.1, 0.0, -0.1))  # an error the PD gain multiplies
    return [
        (load("configs/paper.toml", "paper", short), None),  # lost: a whole bounds width outside
        (pushed, None),  # the barrier's domain left (Methods 1, 2) or lost (PD)
        (best, LinkImpairment(telemetry_latency_s=0.05, stale_telemetry_s=0.03)),  # stale at once
        (best, LinkImpairment(telemetry_loss=0.7, stale_telemetry_s=0.05, seed=3)),  # stale later
        (best, LinkImpairment(setpoint_loss=0.9, setpoint_timeout_s=0.03, seed=3)),  # offboard loss
        (dc.replace(below, pd=dc.replace(best.pd, kp=(math.inf, 1.0, 1.0))), None),  # inf x thrust: NaN
        (dc.replace(below, pd=dc.replace(best.pd, kp=(1.0, 1.0, math.inf))), None),  # inf z thrust
        (dc.replace(best, backstepping=dc.replace(bs, k1=(1e300,) * 3, robust_form=RobustForm.NORM)), None),
    ]


@pytest.mark.parametrize("method", list(Method), ids=lambda m: m.value)
def test_early_ends_are_the_same(kernel, method):
    cases = _edge_cases()
    ref = assert_same_flights([c for c, _ in cases], method, [lnk or LinkImpairment() for _, lnk in cases])
    assert ref.diverged[0] and ref.failsafe[2:5].all() and ref.diverged[5:].any()
    words = " ".join(ref.reasons)
    assert "whole bounds width" in words and "telemetry" in words and "no setpoint" in words
    if method is Method.PD:
        assert "cannot normalize" in words and "non-finite command" in words
    else:
        assert "bounds' domain" in words and "OverflowError" in words


# ---- randomized vehicles, states, options and links ----------------------------------------


def _random_overrides(rng: random.Random) -> dict:
    """A preset's tables perturbed across what the configs offer (some of it wild on purpose)."""
    u = rng.uniform
    o: dict = {
        "scenario": {"duration_s": u(0.4, 1.2), "initial_yaw_deg": u(-60, 60),
                     "trajectory": rng.choice(["paper", "hover", "circle", "figure_eight"])},
        "plant": {"mass_kg": u(1.1, 2.1), "inertia_kg_m2": [u(0.003, 0.012) for _ in range(3)],
                  "drag_kg_s": [u(0.0, 0.3) for _ in range(3)],
                  "force_disturbance_bias_n": [u(-0.5, 0.5) for _ in range(3)],
                  "force_disturbance_amplitude_n": [u(0, 0.3) for _ in range(3)],
                  "force_disturbance_omega_rad_s": u(0.2, 3.0),
                  "torque_disturbance_omega_rad_s": rng.choice([1.0, u(0.2, 3.0)])},
        "bounds": {"form": rng.choice(["centered", "paper"])},
        "position": {"robust_form": rng.choice(["per_axis", "norm"]), "adapt_lambda": rng.choice([0.0, 0.001, 0.5]),
                     "barrier_cross_weight": rng.choice([1.0, u(1.0, 4.0)])},
        "attitude": {"error_form": rng.choice(["paper", "sqrt"]), "robust_form": rng.choice(["per_axis", "norm"]),
                     "adapt_lambda": rng.choice([0.0, 0.001, 0.1])},
        "rates": rng.choice([{"outer_hz": 100.0, "inner_hz": 1000.0, "plant_hz": 1000.0},
                             {"outer_hz": 50.0, "inner_hz": 500.0, "plant_hz": 1000.0},
                             {"outer_hz": 100.0, "inner_hz": 100.0, "plant_hz": 100.0},
                             {"outer_hz": 200.0, "inner_hz": 400.0, "plant_hz": 1200.0}]),
    }  # fmt: skip
    if rng.random() < 0.5:  # the force estimate with projection, or the hover-thrust estimate
        if rng.random() < 0.5:
            o["position"] |= {"disturbance_gain": [u(0, 300), u(0, 300), u(0, 300)], "disturbance_max_m_s2": u(0.1, 5)}
        else:
            o["position"] |= {"disturbance_gain": [u(0, 50), u(0, 50), 0.0], "thrust_gain": u(0.001, 0.05)}
    if rng.random() < 0.5:  # the torque estimate, with freezing
        o["attitude"] |= {"disturbance_gain": [u(0, 2) for _ in range(3)], "disturbance_cross": u(0, 30),
                          "disturbance_freeze_error": u(0.01, 0.2), "disturbance_max_n_m": u(0.001, 0.05)}  # fmt: skip
    if rng.random() < 0.2:  # a bold vehicle: tight tilt and thrust limits, big gains (limits and divergences)
        o["limits"] = {"max_tilt_deg": u(5, 30), "thrust_max_n": u(18, 30)}
        o["position"] |= {"k1": [u(1, 30) for _ in range(3)], "k2": [u(1, 40) for _ in range(3)]}
    return o


def _random_identified(rng: random.Random) -> dict:
    u = rng.uniform
    t: dict = {"thrust_delay_s": rng.choice([0.0, u(0, 0.05)]), "thrust_time_constant_s": u(0.01, 0.1),
               "hover_thrust_norm": u(0.3, 0.6), "thrust_accel_per_norm_m_s2": u(15, 30)}  # fmt: skip
    for axis in ("roll", "pitch", "yaw"):
        t |= {f"{axis}_order": rng.choice(["first", "second"]), f"{axis}_delay_s": rng.choice([0.0, u(0, 0.08)]),
              f"{axis}_time_constant_s": u(0.03, 0.2), f"{axis}_natural_frequency_rad_s": u(10, 40),
              f"{axis}_damping": u(0.4, 1.2), f"{axis}_gain": u(0.9, 1.1)}  # fmt: skip
    return t


def _random_link(rng: random.Random) -> LinkImpairment | None:
    if rng.random() < 0.35:
        return None
    u = rng.uniform
    return LinkImpairment(
        telemetry_latency_s=rng.choice([0.0, u(0, 0.06)]),
        telemetry_jitter_s=rng.choice([0.0, u(0, 0.03)]),
        telemetry_loss=rng.choice([0.0, u(0, 0.5)]),
        setpoint_latency_s=rng.choice([0.0, u(0, 0.06)]),
        setpoint_jitter_s=rng.choice([0.0, u(0, 0.03)]),
        setpoint_loss=rng.choice([0.0, u(0, 0.6)]),
        stale_telemetry_s=rng.choice([0.2, u(0.02, 0.1)]),  # short ones end flights as failsafes
        setpoint_timeout_s=rng.choice([0.5, u(0.02, 0.1)]),
        seed=rng.randrange(1000),
    )


def _random_flights(seed: int, n: int) -> tuple[list, list]:
    rng = random.Random(seed)
    cfgs, links = [], []
    while len(cfgs) < n:
        o = _random_overrides(rng)
        if rng.random() < 0.3:
            o["inner_loop"] = _random_identified(rng)
        preset = rng.choice(["best", "retuned", "paper-1khz"])
        o.setdefault("scenario", {})["initial_position_m"] = [rng.uniform(-0.5, 0.5) for _ in range(3)]
        try:
            cfgs.append(config.load("configs/paper.toml", preset, o))
        except ConfigError:  # a draw the config refuses (the barrier's margin, the paper form's bounds)
            continue
        links.append(_random_link(rng))
    return cfgs, links


@pytest.mark.parametrize("method", list(Method), ids=lambda m: m.value)
def test_randomized_flights_are_the_same(kernel, method):
    cfgs, links = _random_flights(10 + list(Method).index(method), 14)
    impairments = [lnk or LinkImpairment() for lnk in links]
    ref = assert_same_flights(cfgs, method, impairments)
    assert any(lnk is not None for lnk in links) and any("inner_loop" in c.given_sections for c in cfgs)
    assert (~ref.diverged & ~ref.failsafe).any()  # not every flight ended early


def test_hypot_is_cpythons(kernel):
    """The kernel's hypot is CPython's (numba's math.hypot is the C library's: ~0.6 % differ)."""
    from numba import njit

    from sim.kernel.pymath import hypot

    @njit
    def both(a, b, out):
        for i in range(a.size):
            out[i] = hypot(a[i], b[i])

    rng = np.random.default_rng(5)
    a = rng.standard_normal(20000) * rng.choice([1e-3, 1.0, 1e3, 1e200], 20000)
    b = a * rng.choice([1e-6, 0.3, 1.0, 7.0], 20000) + rng.standard_normal(20000)
    a[:4], b[:4] = (math.inf, math.nan, 0.0, 3.0), (math.nan, 1.0, -0.0, 4.0)
    out = np.empty_like(a)
    both(a, b, out)
    expected = [math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())]
    np.testing.assert_array_equal(out, expected)


# ---- what the kernel does not fly --------------------------------------------------------------


def test_unsupported_flights_fall_back_with_their_reason(kernel):
    compensated = config.load("configs/px4-sih.toml", "figure-eight-compensated", {"scenario": {"duration_s": 0.5}})
    plain = config.load("configs/px4-sih.toml", "figure-eight", {"scenario": {"duration_s": 0.5}})
    assert "compensation" in kernel.unsupported_reason(compensated, Method.ADAPTIVE)
    assert kernel.unsupported_reason(plain, Method.ADAPTIVE) is None
    shifted = dc.replace(
        plain, reference=__import__("offboard.reference.trajectory").reference.trajectory.Shifted(plain.reference)
    )
    assert "Shifted" in kernel.unsupported_reason(shifted, Method.ADAPTIVE)
    notices: list[str] = []
    mixed = fly_batch([plain, compensated, plain], Method.ADAPTIVE, engine="auto", notice=notices.append)
    assert mixed.engine == "mixed" and notices == [
        "1 flight by the reference loop: [compensation] (the compensated outer loop) is not compiled"
    ]
    ref = fly_batch([plain, compensated, plain], Method.ADAPTIVE, engine="reference")
    np.testing.assert_array_equal(mixed.values, ref.values)
    assert mixed.reasons == ref.reasons
    assert fly_batch([plain], Method.ADAPTIVE, engine="auto", notice=notices.append).engine == "kernel"
    with pytest.raises(ValueError, match="compensation"):
        fly_batch([compensated], Method.ADAPTIVE, engine="kernel")


def test_without_numba_auto_falls_back_and_kernel_is_an_error(kernel, monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(kernel, "available", lambda: (False, "numba is not importable (test)"))
    monkeypatch.setattr("sim.kernel.batch.available", lambda: (False, "numba is not importable (test)"))
    cfg = config.load("configs/paper.toml", "best", {"scenario": {"duration_s": 0.3}})
    notices: list[str] = []
    batch = fly_batch([cfg], Method.PD, engine="auto", notice=notices.append)
    assert batch.engine == "reference" and len(notices) == 1 and "numba is not importable (test)" in notices[0]
    with pytest.raises(kernel.KernelUnavailableError):
        fly_batch([cfg], Method.PD, engine="kernel")
    assert main(["compare", "--engine", "kernel", "--methods", "pd", "--set", "scenario.duration_s=0.3"]) == 2
    assert "numba is not importable (test)" in capsys.readouterr().err
    assert main(["compare", "--methods", "pd,adaptive", "--set", "scenario.duration_s=0.3"]) == 0
    err = capsys.readouterr().err
    assert err.count("the reference loop flies this (numba is not importable (test))") == 1, err


# ---- offboard compare ----------------------------------------------------------------------


def _compare_json(tmp_path, name: str, *extra: str, code: int = 0) -> dict:
    path = tmp_path / f"{name}.json"
    argv = ["compare", "--preset", "best", "--set", "scenario.duration_s=1.5", "--json", str(path), *extra]
    assert main(argv) == code
    doc = json.loads(path.read_text())
    for run in doc["runs"].values():
        assert run.pop("wall_time_s") >= 0.0  # the only thing allowed to differ
    return doc


def test_compare_engines_write_the_same_json(kernel, tmp_path, capsys):
    kernel_doc = _compare_json(tmp_path, "k", "--engine", "kernel")
    assert "compiled kernel" in capsys.readouterr().err
    assert kernel_doc == _compare_json(tmp_path, "r", "--engine", "reference")
    assert kernel_doc == _compare_json(tmp_path, "a")  # auto is the default


def test_compare_link_reflies_an_impaired_flight(kernel, tmp_path, capsys):
    link = "telemetry_latency_s=0.03,setpoint_loss=0.6,setpoint_timeout_s=0.04,seed=11"
    doc = _compare_json(tmp_path, "k", "--link", link, code=5)  # a failsafe ended a run: exit 5
    assert doc == _compare_json(tmp_path, "r", "--link", link, "--engine", "reference", code=5)
    assert doc != _compare_json(tmp_path, "ideal")
    ends = {run["divergence_reason"] for run in doc["runs"].values()}
    assert any(e and e.startswith("failsafe: no setpoint") for e in ends)
    capsys.readouterr()
    for bad in ("telemetry_latency=0.03", "seed=1.5", "setpoint_loss=2", "setpoint_loss"):
        assert main(["compare", "--link", bad]) == 2
        assert "--link" in capsys.readouterr().err


def test_a_changed_kernel_source_drops_the_whole_cache(tmp_path):
    """numba checks only a function's own file; the kernel's cache goes when any source changes."""
    from types import SimpleNamespace

    from sim.kernel.batch import _drop_stale_cache

    fake = SimpleNamespace(_cache=SimpleNamespace(_cache_path=str(tmp_path)))
    ours, theirs = tmp_path / "flight.fly_one-200.py311.nbi", tmp_path / "campaign.stats-3.py311.nbi"
    for f in (ours, theirs):
        f.write_text("x")
    _drop_stale_cache(fake)  # no stamp yet: ours goes, theirs stays, the stamp is written
    assert not ours.exists() and theirs.exists() and (tmp_path / "sim-kernel-sources.sha256").exists()
    ours.write_text("x")
    _drop_stale_cache(fake)  # the sources are as stamped: nothing goes
    assert ours.exists()
    (tmp_path / "sim-kernel-sources.sha256").write_text("an older kernel")
    _drop_stale_cache(fake)
    assert not ours.exists() and theirs.exists()
