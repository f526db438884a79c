"""Several vehicles in-process: references that cross, the paper's disturbances tripled, and the
separation barrier keeping d_min with no bound crossed; the fleet's configs and its board."""

import math
import threading
import time

import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.fleet.formation import FleetBoard, fleet_configs, separation_params, vehicle_config
from sim.fleet_loop import run_fleet

FLEET = DEFAULT_CONFIG.parent / "fleet.toml"
TRIPLED = {
    "plant": {
        "force_disturbance_bias_n": [0.48, 0.48, 0.48],
        "force_disturbance_amplitude_n": [0.24, 0.24, 0.24],
        "torque_disturbance_bias_n_m": [0.003, 0.003, 0.003],
        "torque_disturbance_amplitude_n_m": [0.0015, 0.0015, 0.0015],
    }
}


def _reference_min_distance(configs, duration_s, step_s=0.01):
    best = math.inf
    for k in range(int(duration_s / step_s) + 1):
        ps = [c.reference.sample(k * step_s).pos_enu_m for c in configs]
        for i in range(len(ps)):
            for j in range(i + 1, len(ps)):
                best = min(best, math.dist(ps[i], ps[j]))
    return best


@pytest.mark.parametrize("n", [pytest.param(2, marks=pytest.mark.slow), 3])
def test_crossing_references_keep_separation_and_bounds_with_tripled_disturbances(n):
    cfg = config_mod.load(FLEET, overrides={**TRIPLED, "scenario": {"duration_s": 13.0}})  # one crossing, at 6 s
    configs = fleet_configs([cfg], n)
    sep = separation_params(cfg, 0.2)
    assert _reference_min_distance(configs, cfg.duration_s) < 0.01  # the references collide
    run = run_fleet(configs, sep, peer_delay_steps=2)  # the others' states 20 ms old
    assert run.diverged == ""
    assert len(run.t_s) == int(round(cfg.duration_s * cfg.rates.outer_hz)) + 1
    assert run.bound_violations == []
    assert run.min_separation_m > sep.min_separation_m  # zero separation violations (true distances)
    assert run.min_separation_m < sep.zone_m  # and the barrier was what kept them apart
    assert any(run.active)
    for rec in run.records:  # each vehicle back on its reference after the crossing
        t = rec.column("t")
        err = [math.dist(p, q) for p, q in zip(rec.array()[:, 1:4], rec.array()[:, 7:10])]
        late = [e for tt, e in zip(t, err) if 11.0 <= tt <= 13.0]
        assert max(late) < 0.01


def test_without_the_barrier_the_same_crossing_collides():
    cfg = config_mod.load(FLEET)
    configs = fleet_configs([cfg], 3)
    sep = separation_params(cfg, 0.2)
    off = type(sep)(1e-3, 0.0, 1e-3, 1e-3, 0.0, 100.0, 0.2, 100.0, 0.0)  # a barrier 1 mm wide
    run = run_fleet(configs, off)
    assert min(run.min_distance_m) < 0.05  # the vehicles meet (the run ends there: "separation lost")
    assert "separation lost" in run.diverged


def test_vehicle_configs_move_reference_bounds_and_start():
    cfg = config_mod.load(FLEET)
    v1 = vehicle_config(cfg, 1)
    off = cfg.tables["fleet"]["offsets_m"][1]
    assert v1.initial_position_enu_m == pytest.approx(off)
    assert v1.bounds.lower_m == pytest.approx(tuple(a + b for a, b in zip(cfg.bounds.lower_m, off)))
    t0 = cfg.tables["fleet"]["time_offsets_s"][1]
    base = cfg.reference.sample(3.0 - t0).pos_enu_m
    assert v1.reference.sample(3.0).pos_enu_m == pytest.approx(tuple(a + b for a, b in zip(base, off)))


@pytest.mark.parametrize(
    ("overrides", "n", "message"),
    [
        ({}, 1, "a fleet has 2 to 16 vehicles"),
        ({}, 17, "a fleet has 2 to 16 vehicles"),
        ({"fleet": {"offsets_m": []}}, 2, "vehicles 0 and 1 start 0.00 m apart"),
    ],
)
def test_fleet_configs_refuse_with_a_named_error(overrides, n, message):
    cfg = config_mod.load(FLEET, overrides=overrides)
    with pytest.raises(ConfigError, match=message):
        fleet_configs([cfg], n)


def test_fleet_keys_are_validated():
    with pytest.raises(ConfigError, match=r"fleet.offsets_m\[1\]: expected a list of 3 numbers"):
        config_mod.load(FLEET, overrides={"fleet": {"offsets_m": [[0, 0, 0], 5]}})
    with pytest.raises(ConfigError, match="fleet.min_separation_m: must be > 0"):
        config_mod.load(FLEET, overrides={"fleet": {"min_separation_m": 0}})
    with pytest.raises(ConfigError, match="configs for 3 vehicles"):
        cfg = config_mod.load(FLEET)
        fleet_configs([cfg, cfg], 3)


def test_board_peers_halt_and_lockstep_wait():
    clock = [0.0]
    board = FleetBoard(2, lockstep=True, clock=lambda: clock[0])
    board.publish(0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1.0)
    clock[0] = 0.01
    board.note_distance(1, 2.5, None)
    assert board.samples[0][:3] == (0.01, 1, 2.5) and math.isnan(board.samples[0][3])
    (peer,) = board.peers(1)
    assert peer.age_s == pytest.approx(0.01) and peer.vel_enu_m_s == (1.0, 0.0, 0.0)
    board.stop(0)
    (peer,) = board.peers(1)
    assert peer.age_s == 0.0 and peer.vel_enu_m_s == (0.0, 0.0, 0.0)  # holding where it ended
    assert board.halted is None
    board.halt("vehicle 0: failsafe")
    board.halt("vehicle 1: later")
    assert board.halted == "vehicle 0: failsafe"  # the first fault is the reason


def test_lockstep_wait_releases_when_the_other_catches_up():
    board = FleetBoard(2, lockstep=True)
    board.publish(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)
    done = []

    def ahead():
        board.wait_for_others(0, 2.0, 0.01)
        done.append(time.monotonic())

    th = threading.Thread(target=ahead)
    th.start()
    time.sleep(0.1)
    assert not done  # vehicle 1 is behind: vehicle 0 waits
    t_pub = time.monotonic()
    board.publish(1, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2.0)
    th.join(1.0)
    assert done and done[0] - t_pub < 0.1 and board.waits == 0


def test_aligned_min_distance_compares_vehicles_not_samples_of_one():
    from offboard.records.fleet_record import aligned_min_distance
    from offboard.records.record import Record

    a, b = Record(("t", "x", "y", "z")), Record(("t", "x", "y", "z"))
    a.append((0.000, 0.0, 0.0, 0.0))
    a.append((0.004, 0.0, 0.001, 0.0))  # the same 10 ms slot twice (real-time jitter): not a distance
    b.append((0.001, 3.0, 4.0, 0.0))
    b.append((0.010, 1.0, 0.0, 0.0))
    assert aligned_min_distance([a, b]) == pytest.approx(5.0, abs=1e-3)
    assert aligned_min_distance([a]) is None


def test_one_config_per_vehicle_keeps_each_ones_reference(tmp_path):
    from runner_support import write_config

    a = write_config(tmp_path / "a.toml", FLEET, fleet={"offsets_m": [], "time_offsets_s": []})
    b = write_config(
        tmp_path / "b.toml",
        FLEET,
        fleet={"offsets_m": [], "time_offsets_s": []},
        scenario={"initial_position_m": [2.0, 0.0, 0.0]},
        trajectory={"center_m": [2.0, 0.0, 0.0]},
        bounds={"lower_m": [-0.2, -2.2, -1.0], "upper_m": [4.2, 2.2, 1.0]},
    )
    ca, cb = fleet_configs([config_mod.load(a), config_mod.load(b)], 2)
    assert ca.initial_position_enu_m == (0.0, 0.0, 0.0) and cb.initial_position_enu_m == (2.0, 0.0, 0.0)
    assert cb.reference.sample(0.0).pos_enu_m == pytest.approx((3.0, 0.0, 0.0))
    assert cb.bounds.lower_m[0] == pytest.approx(-0.2)
