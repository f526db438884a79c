"""A real client: MAVSDK (v4, the native binding that embeds MAVSDK's C++ core) flies the PX4
personality served by `python -m sim` in a subprocess: connect, wait for health, arm, attitude
setpoint, offboard climb, stop offboard (the vehicle holds), land, disarm; read and set
parameters. Loopback only; the vehicle is stopped by its PID whatever happens."""

from __future__ import annotations

import asyncio
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk.asyncio import Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.component_type import ComponentType  # noqa: E402
from mavsdk.plugins.offboard import Attitude  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

from sim.testing import VehicleProcess, free_port  # noqa: E402

pytestmark = pytest.mark.timeout(120)


async def first(agen, pred, timeout_s: float):
    """The first item of an async generator satisfying pred, within timeout_s."""

    async def scan():
        async for item in agen:
            if pred(item):
                return item

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await agen.aclose()


async def fly(port: int) -> dict:
    out: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        param = ParamAsync(system)

        health = await first(
            telemetry.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            20.0,
        )
        out["health"] = health

        out["thr_hover"] = await param.get_param_float("MPC_THR_HOVER")
        await param.set_param_float("MPC_THR_HOVER", 0.42)
        out["thr_hover_set"] = await param.get_param_float("MPC_THR_HOVER")
        out["obl_rc_act"] = await param.get_param_int("COM_OBL_RC_ACT")
        await param.set_param_int("COM_OBL_RC_ACT", 5)
        out["obl_rc_act_set"] = await param.get_param_int("COM_OBL_RC_ACT")

        await action.arm()
        out["armed"] = await first(telemetry.subscribe_armed(), lambda a: a, 5.0)
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.45))
        await offboard.start()
        out["mode_offboard"] = await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
        pos = await first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 1.5, 15.0)
        out["climbed_m"] = pos.relative_altitude_m
        out["in_air"] = await first(telemetry.subscribe_in_air(), lambda a: a, 5.0)

        await offboard.stop()
        out["mode_hold"] = await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)
        await asyncio.sleep(2.0)
        p1 = await first(telemetry.subscribe_position(), lambda p: True, 2.0)
        await asyncio.sleep(1.0)
        p2 = await first(telemetry.subscribe_position(), lambda p: True, 2.0)
        out["hold_drift_m"] = abs(p2.relative_altitude_m - p1.relative_altitude_m)
        out["hold_alt_m"] = p2.relative_altitude_m

        await action.land()
        out["mode_land"] = await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, 5.0)
        out["landed"] = await first(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 30.0)
        out["disarmed"] = await first(telemetry.subscribe_armed(), lambda a: not a, 10.0)
    return out


def test_mavsdk_arm_offboard_climb_hold_land_disarm_and_params():
    client_port = free_port()
    vehicle_port = free_port()
    args = [
        "--personality",
        "px4",
        "--speed-up",
        "2",
        "--udp-bind",
        f"127.0.0.1:{vehicle_port}",
        "--udp-target",
        f"127.0.0.1:{client_port}",
        "--status-interval",
        "0",
    ]
    with VehicleProcess(args) as vp:
        assert (
            vp.ready_line
            == f"vehicle ready: px4 udp 127.0.0.1:{vehicle_port} -> 127.0.0.1:{client_port}, real time x2, sysid 1"
        )
        t0 = time.monotonic()
        out = asyncio.run(fly(client_port))
        wall = time.monotonic() - t0
        code = vp.stop()
    assert code == 0
    # what the vehicle hovers at (1.6 kg x 9.8 / 39.2 N), then the value set
    assert out["thr_hover"] == pytest.approx(0.4) and out["thr_hover_set"] == pytest.approx(0.42)
    assert out["obl_rc_act"] == 0 and out["obl_rc_act_set"] == 5  # PX4's bytewise int encoding, as MAVSDK expects
    assert out["armed"] and out["in_air"] and out["disarmed"] is False
    assert out["climbed_m"] > 1.5
    assert out["hold_drift_m"] < 0.1 and out["hold_alt_m"] > 1.5
    assert out["landed"] == LandedState.ON_GROUND
    assert wall < 90
