"""The fence on the vehicle, a second layer (issue 11, item 3): the local <-> geodetic conversions,
the simulated vehicle's fence protocol and breach rules, the runner's upload / verify / restore
against both personalities, a mismatch found before arming, and the runner killed (SIGKILL) while
the vehicle flies toward a bound: the vehicle's own fence stops it.

Measured overshoot (the simulated vehicle's own hold after a breach, both personalities): the
vehicle stops 0.43 to 0.44 s x its speed at the breach beyond the fence (0.50 m at 1.15 m/s, 0.85 m
at 1.96 m/s, 1.18 m at 2.77 m/s; 1.5 m at 3.6 m/s in the kill test); the tests hold it to 0.5 s x
that speed.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import replace

import pytest
from fence_support import KILL, fly_and_kill
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import ROOT

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.conversions import frames
from offboard.link.autopilot import ARDUPILOT, PX4
from offboard.link.endpoint import parse_endpoint
from offboard.link.fence import (
    FenceAction,
    FenceBox,
    FenceError,
    fence_setup,
    items_differ,
    polygon_enu_m,
    polygon_items,
)
from offboard.link.link import Link
from offboard.link.mission import MissionClient, MissionItem
from offboard.link.modes import PX4_HOLD, CopterMode, px4_mode_name
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from sim import fence as gf
from sim.home import Home
from sim.server_socket import SocketSpec, Transport
from sim.testing import free_port, q_of_euler_ned
from sim.vehicle import Vehicle, VehicleOptions
from sim.vehicle_process import SimVehicle

pytestmark = pytest.mark.timeout(120)
LOOPBACK = "127.0.0.1"
FENCE = mav.MAV_MISSION_TYPE_FENCE
OVERSHOOT_S = 0.5  # the stop beyond the fence, per m/s of speed at the breach (measured 0.43 to 0.44 s)
HOME = Home(47.397742, 8.545594, 488.0, (0.0, 0.0, 5.0))
HOME_PAIR = (HOME.lat_deg, HOME.lon_deg, HOME.alt_m, *HOME.pos_ned_m)


# ---- conversions -----------------------------------------------------------------------------
@pytest.mark.parametrize("pos_ned_m", [(0.0, 0.0, 0.0), (12.5, -30.25, -4.0), (-250.0, 400.0, 20.0)])
@pytest.mark.parametrize("ref_ned_m", [(0.0, 0.0, 0.0), (1.5, -2.0, 5.0)])
def test_geodetic_from_local_ned_round_trips(pos_ned_m, ref_ned_m):
    ref = (47.397742, 8.545594, 488.0)
    geo = frames.geodetic_from_local_ned(pos_ned_m, ref, ref_ned_m)
    assert frames.local_ned_from_geodetic(geo, ref, ref_ned_m) == pytest.approx(pos_ned_m, abs=1e-9)
    # the reference itself is where it says it is
    assert frames.geodetic_from_local_ned(ref_ned_m, ref, ref_ned_m) == pytest.approx(ref, abs=1e-12)
    # a metre north is 1 / R rad of latitude
    north = frames.geodetic_from_local_ned((ref_ned_m[0] + 1.0, ref_ned_m[1], ref_ned_m[2]), ref, ref_ned_m)
    assert north[0] - ref[0] == pytest.approx(math.degrees(1.0 / frames.EARTH_RADIUS_M), rel=1e-9)


def test_the_box_corners_round_trip_through_the_fence_items_to_a_centimetre():
    box = FenceBox((-3.2, -2.7, -1.0), (3.25, 2.5, 4.0))
    items = polygon_items(box, HOME_PAIR)
    assert [it.command for it in items] == [mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4
    assert all(it.param1 == 4 and it.frame == mav.MAV_FRAME_GLOBAL for it in items)
    back = polygon_enu_m(items, HOME_PAIR)
    for (x, y), (bx, by) in zip(box.corners_enu_m(), back, strict=True):
        assert math.hypot(x - bx, y - by) < 0.012  # 1e-7 deg is 1.1 cm
    # the vehicle's geometry (sim.fence) reads the same polygon at the same place
    regions = gf.regions_of([gf.Item(it.command, it.frame, it.param1, 0, 0, 0, it.x, it.y, 0.0) for it in items], HOME)
    assert isinstance(regions, list) and len(regions) == 1
    assert not gf.outside(regions, (3.2, 2.45, 0.0)) and gf.outside(regions, (3.3, 0.0, 0.0))
    assert gf.outside(regions, (0.0, -2.8, 0.0)) and not gf.outside(regions, (-3.1, -2.6, 0.0))


# ---- what each autopilot is sent (offboard.link.fence) and the config -------------------------------
def test_each_autopilot_gets_its_own_parameters_and_is_told_what_it_cannot_express():
    box = FenceBox((-2.7, -2.7, -7.0), (2.7, 2.7, 3.0))  # home 5 m below the local origin: z -5
    px4 = fence_setup(PX4, box, HOME_PAIR, FenceAction.HOLD, 0.5)
    assert px4.params == {"GF_ACTION": 2.0, "GF_MAX_VER_DIST": pytest.approx(8.0)}
    assert "no minimum altitude" in px4.not_expressed[0]
    assert fence_setup(PX4, box, HOME_PAIR, FenceAction.LAND, 0.5).params["GF_ACTION"] == 5.0
    ap = fence_setup(ARDUPILOT, box, HOME_PAIR, FenceAction.HOLD, 0.5).params
    assert ap["FENCE_TYPE"] == mav.FENCE_TYPE_ALT_MAX | mav.FENCE_TYPE_POLYGON | mav.FENCE_TYPE_ALT_MIN
    assert (ap["FENCE_ALT_MAX"], ap["FENCE_ALT_MIN"]) == (pytest.approx(8.0), pytest.approx(-2.0))
    assert ap["FENCE_ACTION"] == 4 and ap["FENCE_MARGIN"] == 0.5 and list(ap)[-1] == "FENCE_ENABLE"
    assert fence_setup(ARDUPILOT, box, HOME_PAIR, FenceAction.LAND, 0.5).params["FENCE_ACTION"] == 2
    with pytest.raises(FenceError, match="above home"):
        fence_setup(PX4, FenceBox((-1, -1, -9), (1, 1, -6)), HOME_PAIR, FenceAction.HOLD, 0.5)


def test_a_different_vertex_read_back_is_named():
    items = _square()
    assert items_differ(items, list(items)) is None
    assert items_differ(items, list(items[:3])) == "3 items read back, 4 sent"
    moved = [items[0], replace(items[1], y=items[1].y + 2), *items[2:]]
    assert items_differ(items, moved).startswith("item 1 read back as")
    other = [items[0], replace(items[1], command=mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION), *items[2:]]
    assert items_differ(items, other).startswith("item 1 read back as")


def test_a_fence_is_compared_as_the_autopilot_stores_it():
    """PX4 reads MAV_FRAME_GLOBAL back as MAV_FRAME_GLOBAL_INT (the same datum) and keeps vertices
    as doubles in degrees (one unit of 1e-7 deg either way is its rounding, ~1 cm)."""
    items = _square()
    stored = [
        replace(it, frame=mav.MAV_FRAME_GLOBAL_INT, x=it.x + (i % 2), y=it.y - (i % 2)) for i, it in enumerate(items)
    ]
    assert items_differ(items, stored) is None
    relative = [replace(it, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT) for it in items]
    assert items_differ(items, relative).startswith("item 0 read back as")


def _recorded_exchange(flight: str) -> tuple[list[MissionItem], list[MissionItem], list]:
    """The fence items we sent and the vehicle read back in a recorded flight, and how they came back."""
    m = mavutil.mavlink_connection(str(ROOT / "tests" / "data" / flight / "flight.tlog"))
    sent, got, raw = [], [], []
    while (msg := m.recv_match(type="MISSION_ITEM_INT")) is not None:
        it = MissionItem(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        ours = msg.get_srcSystem() == 245  # the runner's MAVLink system id
        (sent if ours else got).append(it)
        if not ours:
            raw.append(gf.ReadBack(msg.frame, msg.current, msg.autocontinue))
    return sent, got, raw


def _stored(items: list[MissionItem]) -> list[gf.Item]:
    return [gf.Item(it.command, it.frame, it.param1, 0.0, 0.0, 0.0, it.x, it.y, 0.0) for it in items]


def test_the_fence_real_px4_read_back_verifies():
    """The exchange recorded on PX4 SIH (tests/data/px4-sih/runner-fence-refused: refused before the
    fix with "item 0 read back as command 5001 frame 5 ..., sent ... frame 0"); the simulated PX4
    reads its fence back the same way."""
    sent, got, raw = _recorded_exchange("px4-sih/runner-fence-refused")
    assert len(sent) == len(got) == 4
    assert {it.frame for it in sent} == {mav.MAV_FRAME_GLOBAL}
    assert {it.frame for it in got} == {mav.MAV_FRAME_GLOBAL_INT}
    assert items_differ(sent, got) is None
    assert [gf.as_px4_stores(it, i) for i, it in enumerate(_stored(sent))] == raw


def test_the_fence_real_ardupilot_read_back_verifies():
    """Recorded on ArduCopter SITL (tests/data/ardupilot-sitl/runner-fence-hover): the frame as sent,
    no item current or autocontinue; the simulated ArduPilot the same."""
    sent, got, raw = _recorded_exchange("ardupilot-sitl/runner-fence-hover")
    assert len(sent) == len(got) == 4 and items_differ(sent, got) is None
    assert [gf.as_ardupilot_stores(it, i) for i, it in enumerate(_stored(sent))] == raw


@pytest.mark.parametrize(("key", "value"), [("margin_m", -0.1), ("margin_m", 51.0), ("action", "rtl")])
def test_the_fence_config_refuses_values_out_of_range(key, value):
    with pytest.raises(ConfigError, match=f"fence.{key}"):
        config.load(ROOT / "configs" / "paper.toml", "best", overrides={"fence": {key: value}})


# ---- the vehicle's fence protocol (sim.fence), message by message ----------------------------------
def _vehicle_fence() -> tuple[gf.Fence, list]:
    sent: list = []
    return gf.Fence(sent.append, lambda: HOME, Counter()), sent


def _count(n: int, mtype: int = FENCE):
    return mav.MAVLink_mission_count_message(1, 1, n, mtype)


def _item(seq: int, it: MissionItem):
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, it.frame, it.command, 0, 1, it.param1, 0, 0, 0, it.x, it.y, it.z, FENCE
    )


def _square(half_m: float = 2.0) -> tuple[MissionItem, ...]:
    return polygon_items(FenceBox((-half_m, -half_m, 0.0), (half_m, half_m, 1.0)), HOME_PAIR)


def _acks(sent) -> list[int]:
    return [m.type for m in sent if m.get_type() == "MISSION_ACK"]


def test_the_vehicle_asks_for_each_item_and_accepts_a_valid_fence():
    fence, sent = _vehicle_fence()
    items = _square()
    fence.handle(_count(len(items)))
    for seq, it in enumerate(items):
        assert sent[-1].get_type() == "MISSION_REQUEST_INT" and sent[-1].seq == seq
        assert sent[-1].mission_type == FENCE
        fence.handle(_item(seq, it))
    assert _acks(sent) == [mav.MAV_MISSION_ACCEPTED] and len(fence.items) == 4 and len(fence.regions) == 1
    sent.clear()
    fence.handle(mav.MAVLink_mission_request_list_message(1, 1, FENCE))
    assert sent[-1].get_type() == "MISSION_COUNT" and sent[-1].count == 4
    fence.handle(mav.MAVLink_mission_request_int_message(1, 1, 2, FENCE))
    assert (sent[-1].x, sent[-1].y, sent[-1].command) == (items[2].x, items[2].y, items[2].command)
    fence.handle(mav.MAVLink_mission_request_int_message(1, 1, 4, FENCE))
    assert _acks(sent) == [mav.MAV_MISSION_INVALID_SEQUENCE]
    fence.handle(mav.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert _acks(sent)[-1] == mav.MAV_MISSION_ACCEPTED and fence.items == [] and fence.regions == []


def test_an_item_out_of_sequence_is_asked_for_again():
    fence, sent = _vehicle_fence()
    items = _square()
    fence.handle(_count(4))
    fence.handle(_item(0, items[0]))
    fence.handle(_item(2, items[2]))  # item 1 lost
    assert sent[-1].get_type() == "MISSION_REQUEST_INT" and sent[-1].seq == 1
    assert fence.counters["mission_item_out_of_sequence"] == 1 and not _acks(sent)


@pytest.mark.parametrize(
    ("change", "result"),
    [
        ({"command": mav.MAV_CMD_NAV_WAYPOINT}, mav.MAV_MISSION_UNSUPPORTED),
        ({"frame": mav.MAV_FRAME_LOCAL_NED}, mav.MAV_MISSION_UNSUPPORTED_FRAME),
        ({"x": 95 * 10**7}, mav.MAV_MISSION_INVALID_PARAM5_X),
        ({"param1": 5.0}, mav.MAV_MISSION_INVALID_PARAM1),  # says 5 vertices, 4 follow
    ],
    ids=["command", "frame", "latitude", "vertex-count"],
)
def test_a_refused_upload_gets_the_autopilots_error_and_keeps_the_stored_fence(change, result):
    fence, sent = _vehicle_fence()
    old = _square(1.0)
    fence.handle(_count(4))
    for seq, it in enumerate(old):
        fence.handle(_item(seq, it))
    stored = list(fence.items)
    sent.clear()
    new = list(_square(3.0))
    new = [replace(it, **change) for it in new] if "param1" in change else [replace(new[0], **change), *new[1:]]
    fence.handle(_count(4))
    for seq, it in enumerate(new):
        fence.handle(_item(seq, it))
        if _acks(sent):
            break
    assert _acks(sent) == [result]
    assert fence.items == stored  # both autopilots keep the old fence until a whole upload is valid


def test_too_many_items_is_no_space_and_other_mission_types_are_not_flown():
    fence, sent = _vehicle_fence()
    fence.handle(_count(gf.MAX_ITEMS + 1))
    assert _acks(sent) == [mav.MAV_MISSION_NO_SPACE]
    fence.handle(_count(3, mav.MAV_MISSION_TYPE_MISSION))
    assert _acks(sent)[-1] == mav.MAV_MISSION_UNSUPPORTED
    fence.handle(mav.MAVLink_mission_request_list_message(1, 1, mav.MAV_MISSION_TYPE_MISSION))
    assert sent[-1].get_type() == "MISSION_COUNT" and sent[-1].count == 0


# ---- the breach action, the vehicle stepped in this process ----------------------------------------
def _stepped_vehicle(personality: str) -> Vehicle:
    opts = VehicleOptions(
        personality=personality,
        spawn="hover",
        server_socket=SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, free_port())),
    )
    return Vehicle(config.load(), opts).start()


def _upload_in_process(v: Vehicle, items) -> None:
    v.handle(_count(len(items)))
    for seq, it in enumerate(items):
        v.handle(_item(seq, it))


@pytest.mark.parametrize(
    ("personality", "params", "mode"),
    [
        ("px4", {}, PX4_HOLD),  # GF_ACTION's default: Hold
        ("px4", {"GF_ACTION": 5}, None),  # Land
        ("ardupilot", {"FENCE_ENABLE": 1, "FENCE_TYPE": 4, "FENCE_ACTION": 4}, int(CopterMode.BRAKE)),
        ("ardupilot", {"FENCE_ENABLE": 1, "FENCE_TYPE": 4, "FENCE_ACTION": 2}, int(CopterMode.LAND)),
    ],
    ids=["px4-hold", "px4-land", "ardupilot-brake", "ardupilot-land"],
)
def test_the_vehicles_fence_acts_on_a_breach_and_stops_it_within_the_overshoot(personality, params, mode):
    v = _stepped_vehicle(personality)
    try:
        h = v.home
        edge_m = 1.0
        _upload_in_process(
            v,
            polygon_items(
                FenceBox((-edge_m, -edge_m, -9), (edge_m, edge_m, 9)), (h.lat_deg, h.lon_deg, h.alt_m, *h.pos_ned_m)
            ),
        )
        for name, value in {**params, "GUID_OPTIONS": 8}.items():
            if name in v.params:
                v.params.set(name, value)
        tilt = math.radians(10.0)  # east, at the vehicle's heading (ENU yaw 0: NED yaw 90 deg)
        q, thrust = q_of_euler_ned(0.0, -tilt, math.pi / 2), 0.4 / math.cos(tilt)

        def setpoint():
            v.handle(mav.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, list(q), 0, 0, 0, thrust))

        setpoint()
        if personality == "px4":
            v.handle(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
        else:
            v.handle(mav.MAVLink_set_mode_message(1, 1, int(CopterMode.GUIDED_NOGPS)))
        flying = v.custom_mode
        breach = None
        x_max = -math.inf
        for _ in range(800):
            if breach is None:
                setpoint()  # the offboard stream, until the fence acts
            v.step()
            x, vx = v.airframe.pos_enu_m[0], v.airframe.vel_enu_m_s[0]
            x_max = max(x_max, x)
            if breach is None and v.custom_mode != flying:
                breach = (x, vx)
            if breach is not None and abs(vx) < 0.02:
                break
        assert breach is not None, "the fence never acted"
        assert v.counters["fence_breach"] == 1
        # seen within a period of crossing (the check runs before the step; the vertices are 1.1 cm apart)
        assert breach[0] - edge_m < 2 * 0.01 * breach[1] + 0.012
        if mode is None:  # PX4 Land
            assert px4_mode_name(v.custom_mode) == "AUTO.LAND"
        else:
            assert v.custom_mode == mode
        assert x_max - edge_m < OVERSHOOT_S * breach[1], (x_max, breach)
        assert x_max - edge_m > 0.35 * breach[1]  # the measured 0.43 s: a hold that stopped at once is wrong too
    finally:
        v.close()


def test_ardupilots_floor_is_enabled_once_above_it_and_lands_the_vehicle_below_it():
    v = _stepped_vehicle("ardupilot")
    try:
        for name, value in {"FENCE_ENABLE": 1, "FENCE_TYPE": 8, "FENCE_ALT_MIN": 4.0, "FENCE_MARGIN": 0.5}.items():
            v.params.set(name, value)
        v.step()  # 5 m above home: above the floor + margin, so the floor is on
        assert v.handlers.fence.rule_state["floor_enabled"]
        v.params.set("FENCE_ALT_MIN", 5.5)  # now the vehicle is below it
        v.step()
        assert v.custom_mode == CopterMode.LAND and v.counters["fence_breach"] == 1
        v.step()
        assert not v.handlers.fence.rule_state["floor_enabled"]  # off while landing, as AC_Fence
    finally:
        v.close()


# ---- the runner against both personalities ---------------------------------------------------------
def _fly(cfg, connect: str, duration_s: float = 1.0):
    link = Link(parse_endpoint(connect))
    try:
        return Runner(cfg, RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=duration_s), link).run()
    finally:
        link.close()


def _with_link(connect: str, personality: str, fn):
    """fn(link, mission client) over a fresh link to the vehicle (the runner's is closed)."""
    link = Link(parse_endpoint(connect))
    try:
        link.open(5.0)
        assert link.wait_for(lambda: link.connection.counters.received > 0, 5.0)  # any message: a peer to answer
        link.autopilot = PX4 if personality == "px4" else ARDUPILOT
        return fn(link, MissionClient(link, FENCE))
    finally:
        link.close()


def _param(link: Link, name: str, value: float | None = None, param_type: int = mav.MAV_PARAM_TYPE_REAL32):
    req = link.params.read(name) if value is None else link.params.set(name, value, param_type)
    link.wait_for(lambda: req.done, 3.0)
    return link.params.settle(req).value


OLD_PARAM = {
    "px4": ("GF_ACTION", 1.0, mav.MAV_PARAM_TYPE_INT32),
    "ardupilot": ("FENCE_ACTION", 0.0, mav.MAV_PARAM_TYPE_INT8),
}


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_the_runner_uploads_verifies_and_restores_the_fence(personality):
    cfg = config.load(ROOT / "configs" / "paper.toml", "best", overrides={"fence": {"enabled": True, "margin_m": 0.5}})
    triangle = list(_square(40.0)[:3])
    triangle = [replace(it, param1=3.0) for it in triangle]
    name, old_value, ptype = OLD_PARAM[personality]
    with SimVehicle(personality, cfg.path, "best", spawn="hover", lockstep=True) as v:

        def preload(link, mc):
            mc.upload(triangle)
            assert _param(link, name, old_value, ptype) == old_value

        _with_link(v.connect, personality, preload)
        result = _fly(cfg, v.connect)
        after = _with_link(v.connect, personality, lambda link, mc: (mc.download(), _param(link, name)))
    assert result.outcome is Outcome.COMPLETED, result.reason
    texts = " | ".join(e.text for e in result.events if e.kind == "fence")
    assert "read back and verified" in texts and "the vehicle's 3 items restored" in texts, texts
    assert "fence restored (3 items)" in texts
    info = result.info["fence"]
    lo, hi = info["box_local_enu_m"]
    assert hi[0] - lo[0] == pytest.approx(4.4 + 2 * 0.5, abs=1e-9)  # the bounds +- 2.2 m, widened by 0.5 m
    assert hi[2] - lo[2] == pytest.approx(4.4 + 2 * 0.5, abs=1e-9)
    if personality == "px4":
        assert info["params"]["GF_ACTION"] == 2 and "no minimum altitude" in info["not_expressed"][0]
        assert info["params"]["GF_MAX_VER_DIST"] == pytest.approx(hi[2] + 5.0, abs=0.05)  # home 5 m below
    else:
        assert info["params"]["FENCE_ENABLE"] == 1 and info["params"]["FENCE_TYPE"] == 13
        assert info["params"]["FENCE_ALT_MIN"] == pytest.approx(lo[2] + 5.0, abs=0.05)
    items, value = after
    assert items_differ(triangle, items) is None  # what the vehicle had before the flight
    assert value == old_value


def _served_vehicle(cfg) -> tuple[Vehicle, threading.Thread, str]:
    """A PX4 vehicle on the ground served by a thread of this process (so a test can change its
    fence), and the runner's connection string."""
    port = free_port()
    opts = VehicleOptions(
        personality="px4",
        spawn="ground",
        lockstep=True,
        server_socket=SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, port)),
    )
    v = Vehicle(cfg, opts).start()
    thread = threading.Thread(target=v.serve, daemon=True)
    thread.start()
    return v, thread, f"udpin:{LOOPBACK}:{port}"


def test_a_vehicle_that_denies_the_fence_is_refused_before_arming():
    cfg = config.load(ROOT / "configs" / "paper.toml", "best", overrides={"fence": {"enabled": True}})
    v, thread, connect = _served_vehicle(cfg)
    fence = v.handlers.fence
    try:
        fence._count = lambda count, src: fence._ack(src, mav.MAV_MISSION_DENIED)
        result = _fly(cfg, connect)
        assert result.outcome is Outcome.REFUSED and result.exit_code == 4
        assert (
            result.reason
            == "fence not installed: MAV_MISSION_TYPE_FENCE upload: the vehicle answered MAV_MISSION_DENIED"
        )
        assert v.counters["armed"] == 0
        assert any(e.text.startswith("fence not restored: ") for e in result.events)  # denied again: said so
    finally:
        v.stop()
        thread.join(5.0)
        v.close()


def test_a_fence_read_back_wrong_is_refused_before_arming_and_the_old_one_restored():
    cfg = config.load(ROOT / "configs" / "paper.toml", "best", overrides={"fence": {"enabled": True}})
    v, thread, connect = _served_vehicle(cfg)
    fence = v.handlers.fence
    true_request = fence._request

    def shifted(seq, src):  # a vehicle that stores the first vertex 11 cm further north
        if fence.items and seq == 0:
            fence.items[0] = replace(fence.items[0], x=fence.items[0].x + 1000)
        true_request(seq, src)

    try:
        fence._request = shifted
        result = _fly(cfg, connect)
        fence._request = true_request
        assert result.outcome is Outcome.REFUSED and result.exit_code == 4
        assert result.reason.startswith("fence not verified: item 0 read back as"), result.reason
        assert v.counters["armed"] == 0  # refused before arming
        assert fence.items == [] and v.params.get("GF_MAX_VER_DIST") == 0.0  # restored: none before
        assert any("fence restored (0 items)" in e.text for e in result.events)
    finally:
        v.stop()
        thread.join(5.0)
        v.close()


@pytest.mark.slow  # about 8 s each (two processes, real time after the kill); the fast path: the breach tests
@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_the_runner_killed_near_a_bound_leaves_the_vehicle_to_its_own_fence(tmp_path, personality):
    """tests/fence_support.fly_and_kill: the vehicle flies its last setpoint on, and its fence (not
    the stream loss) switches it to its hold (PX4 AUTO.LOITER, ArduPilot BRAKE), where it stops
    within OVERSHOOT_S x its speed beyond the fence."""
    flying, hold, breach_text, failsafe_text = KILL[personality]
    run = fly_and_kill(personality, tmp_path)
    changed_s, changed_to = next((t, m) for t, m in run.modes if t > run.killed_s and m != flying)
    assert changed_to == hold
    # before the stream-loss timeout (3 s of the vehicle's time, which a loaded machine runs slower
    # than the wall clock): the fence acted, not the failsafe
    changed_vehicle_s = next(tv for t, e, ve, tv in run.positions if t >= changed_s)
    assert changed_vehicle_s - run.at_kill[3] < 3.0
    assert any(breach_text in text for t, text in run.texts if t > run.killed_s)
    early = [text for t, text in run.texts if run.killed_s < t < changed_s]
    assert failsafe_text is None or not any(failsafe_text in text for text in early)
    fence_east_m = run.fence_east_m
    east_after = [(t, e, ve) for t, e, ve, _ in run.positions if t > run.killed_s]
    # the speed at the breach: the fastest sample (it accelerates until the fence acts, then brakes;
    # the mode is seen a heartbeat period after the switch)
    v_breach = max(ve for t, e, ve in east_after if t <= changed_s + 0.1)
    east_max = max(e for _, e, _ in east_after)
    assert run.at_kill[1] < fence_east_m - 2.0 < east_max  # killed well inside; the vehicle flew on out
    assert east_max - fence_east_m < OVERSHOOT_S * v_breach, (east_max, fence_east_m, v_breach)
    assert abs(east_after[-1][2]) < 0.1  # it stopped
    print(  # the figures README quotes (pytest -s)
        f"{personality}: fence acted {changed_vehicle_s - run.at_kill[3]:.2f} s after the kill at {v_breach:.2f} m/s, "
        f"stopped {east_max - fence_east_m:.2f} m beyond the fence"
    )
