"""The latency-aware law in the compiled kernel (bit for bit the reference loop's, as
tests/test_kernel.py holds the plain law), and a small campaign of issue 10's envelope at the
edge of its telemetry age, where the plain law crosses bounds and the aware one does not."""

from __future__ import annotations

import dataclasses as dc
import random

import numpy as np
import pytest

from offboard.config import loading as config
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.control.outer_loop import Method
from sim.batch import fly_batch
from sim.link_impairment import LinkImpairment

pytest.importorskip("numba")

PAPER = DEFAULT_CONFIG
PX4 = PAPER.parent / "px4-sih.toml"


@pytest.fixture(scope="module")
def kernel():
    from sim import kernel as k

    k.warm_up(stream=None)
    return k


def assert_same_flights(cfgs, method, impairments):
    ref = fly_batch(cfgs, method, impairments, engine="reference")
    ker = fly_batch(cfgs, method, impairments, engine="kernel")
    assert ker.engine == "kernel"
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


def _aware(path, preset, duration_s, **latency):
    over = {"latency": {"aware": True, "worst_age_s": 0.1, **latency}, "scenario": {"barrier_margin": "report"}}
    return dc.replace(config.load(path, preset, over), duration_s=duration_s)


def _randomized(rng: random.Random, i: int):
    """A vehicle and a link drawn like tests/test_kernel.py's (mass, inertia, disturbances, start),
    with the telemetry late, jittered and lost, setpoints late and lost, a setpoint delay the law
    predicts over."""
    cfg = _aware(PAPER, "best", 2.0, setpoint_delay_s=rng.choice([0.0, 0.01, 0.02]))
    plant = cfg.plant
    cfg = cfg.with_plant(
        mass_kg=plant.mass_kg * rng.uniform(0.7, 1.3),
        inertia_kg_m2=tuple(j * rng.uniform(0.7, 1.3) for j in plant.inertia_kg_m2),
    )
    cfg = dc.replace(cfg, initial_position_enu_m=tuple(rng.uniform(-0.4, 0.4) for _ in range(3)))
    imp = LinkImpairment(
        telemetry_latency_s=rng.uniform(0.0, 0.06),
        telemetry_jitter_s=rng.choice([0.0, 0.015]),
        telemetry_loss=rng.choice([0.0, 0.1]),
        setpoint_latency_s=rng.choice([0.0, 0.01]),
        setpoint_loss=rng.choice([0.0, 0.2]),
        seed=i,
    )
    return cfg, imp


@pytest.mark.parametrize("method", list(Method))
def test_the_kernel_flies_the_aware_law_bit_for_bit(kernel, method):
    """Randomized vehicles and links, the paper's law through the identified PX4 SIH inner loop
    (its delays in the predictor's channels), a direct wire, and flights that end: the worst-age
    failsafe and the divergence of the paper's printed gains."""
    rng = random.Random(18)
    cfgs, imps = [], []
    for i in range(6):
        cfg, imp = _randomized(rng, i)
        cfgs.append(cfg)
        imps.append(imp)
    cfgs.append(_aware(PX4, "figure-eight-predicted", 1.5))
    imps.append(LinkImpairment(telemetry_latency_s=0.03, setpoint_loss=0.2, seed=3))
    cfgs.append(_aware(PAPER, "best", 1.0))
    imps.append(LinkImpairment())
    cfgs.append(_aware(PAPER, "best", 1.0, worst_age_s=0.03))
    imps.append(LinkImpairment(telemetry_latency_s=0.02, telemetry_jitter_s=0.03, seed=4))
    cfgs.append(_aware(PAPER, "paper", 2.0))
    imps.append(LinkImpairment(telemetry_latency_s=0.02, seed=5))
    ref = assert_same_flights(cfgs, method, imps)
    assert any("beyond latency.worst_age_s" in r for r in ref.reasons)  # the worst age, reached
    assert ref.failsafe.any() and len(set(ref.rows_flown)) > 2


ENVELOPE_EDGE = [
    "--vary", "plant.mass_kg=scale:0.7:1.3",
    *(a for i in range(3) for a in ("--vary", f"plant.inertia_kg_m2[{i}]=scale:0.7:1.3")),
    "--vary", "plant.force_disturbance_bias_n=scale:0:3", "--vary", "plant.force_disturbance_amplitude_n=scale:0:3",
    "--vary", "plant.force_disturbance_phase_rad=uniform:0:6.283185307179586",
    *(a for i in range(3) for a in ("--vary", f"scenario.initial_position_m[{i}]=uniform:-0.5:0.5")),
    "--vary", "link.telemetry_latency_s=uniform:0.04:0.05", "--link", "setpoint_loss=0.2",
]  # fmt: skip


def _campaign(tmp_path, capsys, name: str, *extra: str) -> tuple[dict, str]:
    from offboard_cli import main

    argv = ["campaign", str(PAPER), "--preset", "best", "-n", "24", "--seed", "2026", *ENVELOPE_EDGE]
    argv += ["--set", "scenario.duration_s=12", "--engine", "kernel", "--workers", "1", "--worst", "1"]
    argv += ["--no-plots", "--no-report", "--out", str(tmp_path / name), *extra]
    assert main(argv) == 0
    import json

    return json.loads((tmp_path / name / "summary.json").read_text()), capsys.readouterr().out


def test_at_the_envelopes_edge_the_plain_law_crosses_bounds_and_the_aware_law_does_not(kernel, tmp_path, capsys):
    """Issue 10's envelope with the telemetry 40 to 50 ms old, 24 flights of 12 s on the same
    draws: the plain law crosses a bound in most of them (78 % of this bin over the 1,000 flights
    of the README), the latency-aware one in none, at sub-millimetre RMS; the campaign prints the
    violations per latency bin (one outer period: 40 to 50 ms)."""
    plain, out_plain = _campaign(tmp_path, capsys, "plain")
    aware, out_aware = _campaign(tmp_path, capsys, "aware", "--set", "latency.aware=true", "--set",
                                 "latency.worst_age_s=0.05")  # fmt: skip
    p, a = plain["groups"][0], aware["groups"][0]
    assert p["counts"]["bound_violations"] >= 8
    assert a["counts"] == {"bound_violations": 0, "divergences": 0, "failsafes": 0}
    assert a["table2"]["rms_m"]["mean"] < 1e-3
    for out, doc in ((out_plain, p), (out_aware, a)):
        assert "per bin of the telemetry latency" in out
        (row,) = doc["by_age"]["bins"][-1:]
        assert (row["from_s"], row["to_s"]) == pytest.approx((0.04, 0.05))
        line = next(x for x in out.splitlines() if x.startswith("  | 40 to 50"))
        assert f"| {row['flights']} " in line and f"| {row['bound_violations']} " in line
    assert p["by_age"]["bins"][-1]["bound_violations"] == p["counts"]["bound_violations"]
