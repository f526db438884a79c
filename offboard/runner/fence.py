"""The fence on the vehicle, a second layer under the barrier (config `[fence]`): before arming,
the bounds of the flight (the scenario's, or the transfer's that contain them), widened by
`margin_m`, become the autopilot's own geofence (offboard.link.fence says what that is per
autopilot), so that if this process or its link dies the autopilot itself keeps the vehicle in the
box. In order:

1. download the vehicle's fence (the MAV_MISSION_TYPE_FENCE items) and read its fence parameters;
2. register the restore (whatever ends the flight: offboard.runner.params.ChangedParams);
3. upload the polygon, set the parameters (each confirmed by its echo);
4. read everything back and compare: a difference is a refusal before arming (exit 4).

After the flight (completed, failsafe, abort, Ctrl-C) the downloaded items are uploaded again and
the changed parameters set back, when the link is still up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config.types import Config
from offboard.link.autopilot import Autopilot
from offboard.link.fence import (
    FENCE_PARAMS,
    FenceAction,
    FenceBox,
    FenceError,
    FenceSetup,
    fence_setup,
    items_differ,
)
from offboard.link.link import Link
from offboard.link.mission import MissionClient, MissionError, MissionItem
from offboard.runner.journal import Journal
from offboard.runner.outcome import Abort, Outcome
from offboard.runner.params import ChangedParams
from offboard.runner.plan import FlightPlan

PARAM_TIMEOUT_S = 3.0
HOME_TIMEOUT_S = 3.0
LINK_UP_HEARTBEAT_S = 3.0  # restore only over a link that heard the vehicle this recently
PARAM_TOLERANCE = 1e-4  # float32 on the wire


@dataclass(frozen=True)
class FenceSettings:
    enabled: bool
    margin_m: float
    action: FenceAction

    @staticmethod
    def from_config(cfg: Config) -> FenceSettings:
        t = cfg.tables["fence"]
        return FenceSettings(bool(t["enabled"]), float(t["margin_m"]), FenceAction(t["action"]))


def flight_box(cfg: Config, plan: FlightPlan) -> FenceBox:
    """Every bound the flight flies inside (the transfer's contain the scenario's), in local ENU."""
    b = plan.transfer.params.bounds if plan.transfer is not None else cfg.bounds
    o = plan.origin_enu_m
    lo = tuple(min(b.lower_m[i], cfg.bounds.lower_m[i]) + o[i] for i in range(3))
    hi = tuple(max(b.upper_m[i], cfg.bounds.upper_m[i]) + o[i] for i in range(3))
    return FenceBox((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]))


class VehicleFence:
    def __init__(self, cfg: Config, link: Link, ap: Autopilot, journal: Journal, changed: ChangedParams):
        self.cfg = cfg
        self.s = FenceSettings.from_config(cfg)
        self.link = link
        self.ap = ap
        self.journal = journal
        self.changed = changed
        self.mission = MissionClient(link, mav.MAV_MISSION_TYPE_FENCE)
        self.param_types = FENCE_PARAMS[ap.kind]

    def install(self, plan: FlightPlan) -> FenceSetup:
        """Put the widened box on the vehicle and verify it; raises Abort (REFUSED) when it cannot."""
        home = self._home()
        box = flight_box(self.cfg, plan).widened(self.s.margin_m)
        try:
            setup = fence_setup(self.ap, box, home, self.s.action, self.s.margin_m)
            old_items = self.mission.download()
        except (FenceError, MissionError) as exc:
            raise Abort(Outcome.REFUSED, f"fence: {exc}") from None
        old_params = {name: self._read(name) for name in self.param_types}
        self._check_horizontal_limit(old_params.get("GF_MAX_HOR_DIST"), box, home)
        self.changed.on_restore(lambda: self._restore_items(old_items))
        try:
            self.mission.upload(list(setup.items))
        except MissionError as exc:
            raise Abort(Outcome.REFUSED, f"fence not installed: {exc}") from None
        for name, value in setup.params.items():
            self._set(name, value, old_params[name])
        self._verify(setup)
        self._log(box, setup, len(old_items))
        return setup

    def _check_horizontal_limit(self, limit_m: float | None, box: FenceBox, home: tuple[float, ...]) -> None:
        """PX4's GF_MAX_HOR_DIST (left as it is) must not cut into the box: a warning when it does."""
        if not limit_m or limit_m <= 0:
            return
        far_m = max(math.hypot(e - home[4], n - home[3]) for e, n in box.corners_enu_m())
        if limit_m < far_m:
            self.journal.log(
                "fence",
                f"warning: GF_MAX_HOR_DIST = {limit_m:g} m is closer to home than the box's far corner "
                f"({far_m:.1f} m): PX4's own limit may act inside the box",
            )

    def _home(self) -> tuple[float, float, float, float, float, float]:
        """HOME_POSITION's global / local pair (requested at set-up; asked again if not there)."""
        truth = self.link.telemetry.truth
        if truth.home is None:
            self.link.commands.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION)
            self.link.wait_for(lambda: truth.home is not None, HOME_TIMEOUT_S)
        if truth.home is None:
            raise Abort(
                Outcome.REFUSED, "fence: the vehicle sent no HOME_POSITION (its global / local pair places the fence)"
            )
        return truth.home

    def _param(self, name: str, value: float | None = None) -> tuple[bool, float | None, int | None]:
        params = self.link.params
        req = params.read(name) if value is None else params.set(name, value, self.param_types[name])
        self.link.wait_for(lambda: req.done, PARAM_TIMEOUT_S)
        r = params.settle(req)
        return r.ok, r.value, r.param_type

    def _read(self, name: str) -> float:
        ok, value, _ = self._param(name)
        if not ok or value is None:
            raise Abort(Outcome.REFUSED, f"fence: {self.ap.name} did not report {name}")
        return value

    def _set(self, name: str, value: float, old: float) -> None:
        if math.isclose(old, value, rel_tol=PARAM_TOLERANCE, abs_tol=PARAM_TOLERANCE):
            return
        self.changed.remember(name, old, self.param_types[name])  # before the set: an echo lost still restores
        ok, echo, _ = self._param(name, value)
        if not ok:
            got = "no echo" if echo is None else f"echo {echo:g}"
            raise Abort(Outcome.REFUSED, f"fence: {self.ap.name} did not confirm {name} = {value:g} ({got})")

    def _verify(self, setup: FenceSetup) -> None:
        """Everything read back as sent, or a named refusal before arming."""
        try:
            got = self.mission.download()
        except MissionError as exc:
            raise Abort(Outcome.REFUSED, f"fence not verified: {exc}") from None
        why = items_differ(setup.items, got)
        if why is not None:
            raise Abort(Outcome.REFUSED, f"fence not verified: {why}")
        for name, want in setup.params.items():
            value = self._read(name)
            if not math.isclose(value, want, rel_tol=PARAM_TOLERANCE, abs_tol=PARAM_TOLERANCE):
                raise Abort(Outcome.REFUSED, f"fence not verified: {name} reads {value:g}, {want:g} was set")

    def _log(self, box: FenceBox, setup: FenceSetup, old_count: int) -> None:
        lo, hi = box.lower_enu_m, box.upper_enu_m
        params = ", ".join(f"{k} = {v:g}" for k, v in setup.params.items())
        self.journal.log(
            "fence",
            f"{self.ap.name} fence: box ({lo[0]:.2f}, {lo[1]:.2f}, {lo[2]:.2f}) .. ({hi[0]:.2f}, {hi[1]:.2f}, "
            f"{hi[2]:.2f}) m local ENU (bounds + {self.s.margin_m:g} m), {len(setup.items)}-vertex inclusion "
            f"polygon, {params}; read back and verified (the vehicle's {old_count} items restored after the flight)",
        )
        for text in setup.not_expressed:
            self.journal.log("fence", f"not expressed: {text}")
        self.journal.info["fence"] = {
            "box_local_enu_m": [list(lo), list(hi)],
            "margin_m": self.s.margin_m,
            "action": self.s.action.value,
            "params": dict(setup.params),
            "vertices": len(setup.items),
            "not_expressed": list(setup.not_expressed),
        }

    def _restore_items(self, items: list[MissionItem]) -> None:
        """The fence found before the flight uploaded again (none: cleared), over a live link."""
        c = self.link.connection
        if not c.is_open or c.dead or c.heartbeat_age_s(c.clock()) > LINK_UP_HEARTBEAT_S:
            self.journal.log("fence", "link down: the vehicle keeps the flight's fence")
            return
        try:
            self.mission.upload(items)
        except MissionError as exc:
            self.journal.log("fence", f"fence not restored: {exc}")
            return
        self.journal.log("fence", f"fence restored ({len(items)} items)")


def install_fence(
    cfg: Config, link: Link, ap: Autopilot, journal: Journal, changed: ChangedParams, plan: FlightPlan
) -> FenceSetup | None:
    """The fence on the vehicle when `[fence] enabled` (see VehicleFence); None when it is not."""
    if not FenceSettings.from_config(cfg).enabled:
        return None
    return VehicleFence(cfg, link, ap, journal, changed).install(plan)
