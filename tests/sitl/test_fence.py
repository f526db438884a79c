"""`[fence] enabled = true` on a real autopilot: the box goes up as the vehicle's own geofence
before arming, is read back and verified, is on the vehicle while it flies, and the vehicle's own
fence and parameters are back after the flight; all seen on a second link of our own."""

from __future__ import annotations

import pytest

from sitl.flights import config_with, fly_args, in_flight
from sitl.peer import M

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

FENCE_PARAMS = {
    "px4": ["GF_ACTION", "GF_MAX_VER_DIST", "GF_MAX_HOR_DIST"],
    "ardupilot": ["FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_ALT_MAX", "FENCE_ALT_MIN", "FENCE_MARGIN"],
}
VERTEX = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION


def item_key(item) -> tuple:
    return (item.command, item.frame, item.param1, item.x, item.y)


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_fence_uploaded_flown_restored(sitl, kind):
    ap = sitl.start(kind)
    link = sitl.link(ap)
    names = FENCE_PARAMS[kind]
    before = {n: link.param(n) for n in names}
    assert None not in before.values(), f"the vehicle did not report its fence parameters: {before}"
    items_before = link.fence_items()
    assert items_before is not None, "fence download before the flight did not complete"

    config = config_with(ap.config, "[fence]\nenabled = true", sitl.tmp / "fence.toml")
    run = sitl.run(fly_args(ap, "--preset", "hover", config=config))
    in_air: dict = {}

    def look_in_flight() -> None:
        if not in_air and in_flight(link, kind, 1.0):
            in_air["items"] = link.fence_items()
            in_air["params"] = {n: link.param(n) for n in names}

    run.wait(link, tick=look_in_flight)
    summary = run.summary
    assert run.rc == 0, run.describe()
    assert summary["outcome"] == "completed" and summary["failsafe"] is None, run.describe()
    fence = summary["info"].get("fence")
    assert fence is not None and fence["vertices"] == 4, f"no fence in the summary: {fence}"

    # on the vehicle while it flew: the inclusion polygon and the flight's parameters
    assert in_air, "the second link never saw the vehicle in flight"
    flown = in_air["items"]
    assert flown is not None and len(flown) == 4, f"fence in flight: {flown}"
    assert all(i.command == VERTEX and i.param1 == 4 for i in flown), [item_key(i) for i in flown]
    for name, value in fence["params"].items():
        assert in_air["params"][name] == pytest.approx(value, abs=1e-3), (name, in_air["params"][name], value)

    # and back afterwards: the same items (a fresh SITL has none) and every parameter as before
    after_params = {n: link.param(n) for n in names}
    assert after_params == pytest.approx(before, abs=1e-4), f"parameters not restored: {before} -> {after_params}"
    items_after = link.fence_items()
    assert items_after is not None, "fence download after the flight did not complete"
    assert [item_key(i) for i in items_after] == [item_key(i) for i in items_before]
