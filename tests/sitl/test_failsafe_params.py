"""The autopilot's own offboard-loss failsafe, checked before arming, on a real autopilot: a
stranger on the second link sets a loss timeout that the autopilot accepts (PX4 COM_OF_LOSS_T =
100 s: once the runner dies, PX4 would fly its last setpoint for 100 s; ArduPilot GUID_TIMEOUT =
100 s likewise) and `offboard fly` refuses the vehicle in set-up: exit 4, the reason in one line,
the values in summary.json, and the vehicle never armed."""

from __future__ import annotations

import pytest

from sitl.flights import fly_args

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(240)]

UNSAFE = {"px4": ("COM_OF_LOSS_T", 100.0), "ardupilot": ("GUID_TIMEOUT", 100.0)}


@pytest.mark.parametrize("kind", ["px4", "ardupilot"])
def test_an_offboard_loss_timeout_set_by_a_stranger_is_refused_before_arming(sitl, kind):
    name, value = UNSAFE[kind]
    ap = sitl.start(kind)
    link = sitl.link(ap)
    default = link.param(name)
    assert link.set_param(name, value) == value  # the autopilot takes it: its ranges are not enforced
    run = sitl.run(fly_args(ap, "--preset", "hover"), timeout_s=120.0)
    rc = run.wait(link)
    assert rc == 4, run.describe()
    last = run.stderr.strip().splitlines()[-1]
    assert f"{name} = {value:g} s: if this runner dies" in last and "Traceback" not in run.stderr, run.tail()
    summary = run.summary
    assert summary is not None and summary["outcome"] == "refused", run.describe()
    got = summary["info"]["offboard_loss_failsafe"]
    assert got[name] == value and got["refused"] == summary["reason"]
    assert summary["info"]["phase_at_end"] == "setup"
    assert link.beats and not any(b.armed for b in link.beats), link.modes_seen()
    assert link.set_param(name, default) == default
