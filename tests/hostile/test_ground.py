"""Bad input (issue 17, item 3): a plan below the ground.

A landed start with runner.origin_altitude_m = 0.5 and a hover at z = -1 was accepted, armed and
flown into the ground. A flight's plan must stay above the ground, the scenario frame's
z = -runner.origin_altitude_m (the take-off point's altitude for a landed start; the config's
statement of the same frame for a vehicle already flying: offboard.config.feasibility.check_above_ground):
its reference over the flight's duration, its initial position (where the take-off / transfer
ends) and its lower z bound. Refused as a config error (one line, exit 2) before anything
connects: the check is in RunnerSettings.from_config, which every flying command runs first.
In-process studies (no ground) load such configs as before. Every shipped preset flies above its
ground: test_bad_input.test_no_range_refuses_a_shipped_preset.
"""

from __future__ import annotations

import socket

import pytest
from runner_support import LOOPBACK, PAPER, write_config

import offboard_cli
from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.runner import RunnerSettings

pytestmark = pytest.mark.timeout(60)

INTO_THE_GROUND = dict(
    runner={"origin_altitude_m": 0.5},
    scenario={"trajectory": "hover", "initial_position_m": [0.0, 0.0, -1.0]},
    trajectory={"center_m": [0.0, 0.0, -1.0]},
)


def run_cli(capsys, *args: str) -> str:
    """offboard_cli.main(args) in-process: exit 2 and one line on stderr, no traceback; the line."""
    code = offboard_cli.main(list(args))
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in lines[0], lines
    return lines[0]


def test_a_hover_below_the_take_off_point_is_refused_before_the_vehicle_starts(capsys, tmp_path):
    cfg = write_config(tmp_path / "low.toml", **INTO_THE_GROUND)
    config.load(cfg)  # an in-process study has no ground: loaded as before
    log_dir = tmp_path / "log"
    line = run_cli(capsys, "sim", "--config", str(cfg), "--spawn", "ground", "--lockstep", "--log-dir", str(log_dir))
    assert line == (
        "offboard sim: config error: low.toml[best] trajectory: the reference goes 0.500 m below the ground: its "
        "lowest point is z = -1.000 m at t = 0.00 s, and the ground (the take-off point, runner.origin_altitude_m "
        "= 0.5 m below the scenario's origin) is at z = -0.5 m"
    )
    assert not (log_dir / "vehicle.log").exists()  # the vehicle was never started


def test_fly_refuses_before_connecting(capsys, tmp_path):
    """`offboard fly --connect udpout:...` sends its heartbeat as soon as the link is open: the
    socket it would reach hears nothing."""
    cfg = write_config(tmp_path / "low.toml", **INTO_THE_GROUND)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind((LOOPBACK, 0))
    listener.settimeout(0.3)
    try:
        url = f"udpout:{LOOPBACK}:{listener.getsockname()[1]}"
        assert "below the ground" in run_cli(capsys, "fly", "--connect", url, "--config", str(cfg))
        with pytest.raises(TimeoutError):
            listener.recv(4096)
    finally:
        listener.close()


def test_where_a_path_dips_below_the_ground_and_when():
    """The square tour goes down to z = -0.5 m; with the origin 0.3 m above the take-off point the
    reference is 0.2 m under the ground: the message names the lowest point, its time and the
    file's row."""
    cfg = config.load(PAPER, "path-square", {"runner": {"origin_altitude_m": 0.3}})
    with pytest.raises(ConfigError) as exc:
        RunnerSettings.from_config(cfg)
    text = str(exc.value)
    t_s = float(text.split(" at t = ")[1].split(" s")[0])
    assert cfg.reference.sample(t_s).pos_enu_m[2] == pytest.approx(-0.5, abs=0.01)  # the lowest, at that time
    assert "0.200 m below the ground" in text and "lowest point is z = -0.500 m" in text
    assert "is at z = -0.3 m" in text and "below the ground: " in text and "row" in text


def test_a_lower_bound_below_the_ground_is_refused():
    """The reference must lie inside the bounds, so with the bounds above the ground it is too: the
    reference is checked first for the message that says where and when."""
    low_bound = config.load(PAPER, "best", {"runner": {"origin_altitude_m": 2.0}})  # bounds to -2.2 m
    with pytest.raises(ConfigError, match=r"bounds.lower_m\[2\]: -2.2 m is below the ground.* is at z = -2 m"):
        RunnerSettings.from_config(low_bound)
    touching = config.load(PAPER, "best", {"runner": {"origin_altitude_m": 2.2}})  # on the ground: flown
    assert RunnerSettings.from_config(touching).origin_altitude_m == 2.2
