"""`offboard fleet` on two real SITL instances at once (distinct instance numbers and system ids),
started on the ground: each takes off from its own take-off point to its place in the formation,
3 m apart, holds it, and lands. The config is the shipped one with a small [fleet] table. Each
simulator's home is at the vehicle's place (east-west: the fleet checks the take-off points'
global positions against the formation before arming)."""

from __future__ import annotations

import pytest

from sitl.flights import config_with

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(300)]

FLEET = """
[fleet]                         # two vehicles 3 m apart (east-west), heights above their take-off points
offsets_m = [[-1.5, 0.0, 0.0], [1.5, 0.0, 0.0]]
time_offsets_s = [0.0, 0.0]
min_separation_m = 0.5
margin_m = 0.05
activation_m = 0.7
gain_m2_s2 = 2.0
damping_1_s = 4.0
approach_accel_max_m_s2 = 0.5
"""


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_fleet_of_two(sitl, kind):
    a = sitl.start(kind)
    b = sitl.start(kind, home_east_m=3.0)
    assert a.instance != b.instance and a.sysid != b.sysid
    config = config_with(a.config, FLEET, sitl.tmp / "fleet-sitl.toml")
    args = ["fleet", "--connect", a.connect, "--connect", b.connect, "--config", str(config), "--preset", "hover"]
    run = sitl.run(args, name="fleet", timeout_s=250)
    run.wait()
    fleet = run.summary
    assert fleet is not None, f"no fleet.json: {run.describe()}"
    outcomes = [(v["vehicle"], v["outcome"], v["reason"]) for v in fleet["vehicles"]]
    assert run.rc == 0, f"{run.describe()}\nvehicles: {outcomes}"
    assert all(v["outcome"] == "completed" and v["failsafe"] is None for v in fleet["vehicles"]), outcomes
    assert all(v["bound_violations"] == 0 for v in fleet["vehicles"]), fleet["vehicles"]
    sep = fleet["separation"]
    assert sep["separation_violations"] == 0 and sep["min_separation_m"] > sep["d_min_m"], sep
