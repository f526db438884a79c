"""Fault detection, every cycle once setpoints stream: a fault found, or None. Pure: it reads the
values it is given (the cycle's state, the newest heartbeat), never the link itself.

    fault                                   found when
    lost heartbeat / link closed            the link failed or was closed, or no HEARTBEAT for
                                            heartbeat_timeout_s (0.5 s at most with 10 Hz heartbeats)
    stale telemetry                         no fresh state, a state older than telemetry_max_age_s,
                                            or the vehicle's clock going back; with [latency], a
                                            state older than its worst_age_s by the vehicle's clock
    left offboard / disarmed                a heartbeat newer than MODE_GRACE_S after the engage
                                            confirmation shows another mode, or disarmed
    interrupted                             SIGINT / SIGTERM received
    fleet                                   another vehicle of the fleet failed (peer_fault, given
                                            by offboard.fleet: a fault on one makes the others hold)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from offboard.link.autopilot import Autopilot, HeartbeatInfo
from offboard.link.telemetry import VehicleState
from offboard.runner.outcome import Fault

MODE_GRACE_S = 0.3  # heartbeats this soon after the confirming ACK may predate the switch
CLOCK_BACK_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class FaultFound:
    fault: Fault
    detail: str
    last_good_mono_s: float | None = None  # when the thing that went missing was last seen (monotonic)


@dataclass(frozen=True)
class Tick:
    """One cycle's inputs: the monotonic time, the newest state, whether it is new since the last
    cycle, the newest heartbeat, whether the vehicle closed the link, and the link's failure (one
    line) when waiting for the cycle failed."""

    now_s: float
    state: VehicleState | None
    fresh: bool
    heartbeat: HeartbeatInfo | None
    link_closed: bool = False
    link_error: str | None = None


class Monitor:
    def __init__(
        self,
        autopilot: Autopilot,
        telemetry_max_age_s: float,
        heartbeat_timeout_s: float,
        peer_fault: Callable[[], str | None] | None = None,
    ):
        """peer_fault: another vehicle's fault (one line) or None (Runner(peer_fault=...))."""
        self.peer_fault = peer_fault
        self.autopilot = autopilot
        self.telemetry_max_age_s = telemetry_max_age_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._switch_seen_for: float | None = None  # the engage whose switch a heartbeat has shown

    def check(self, tick: Tick, engaged_since_s: float | None, signal_name: str | None = None) -> FaultFound | None:
        """engaged_since_s: when the vehicle confirmed the last engage step (monotonic), or None."""
        heartbeat = tick.heartbeat
        hb_rx = heartbeat.rx_s if heartbeat is not None else None
        if tick.link_error is not None:
            return FaultFound(Fault.LOST_HEARTBEAT, tick.link_error, hb_rx)
        if signal_name is not None:
            return FaultFound(Fault.INTERRUPTED, f"{signal_name} received")
        if tick.link_closed:
            return FaultFound(Fault.LOST_HEARTBEAT, "the vehicle closed the connection", hb_rx)
        if heartbeat is None or tick.now_s - heartbeat.rx_s > self.heartbeat_timeout_s:
            age = tick.now_s - heartbeat.rx_s if heartbeat is not None else float("inf")
            detail = f"no HEARTBEAT for {age:.2f} s (limit {self.heartbeat_timeout_s:g} s)"
            return FaultFound(Fault.LOST_HEARTBEAT, detail, hb_rx)
        return self._stale(tick) or self._left_offboard(heartbeat, engaged_since_s) or self._peer()

    def _peer(self) -> FaultFound | None:
        detail = self.peer_fault() if self.peer_fault is not None else None
        return FaultFound(Fault.FLEET, detail) if detail else None

    def _stale(self, tick: Tick) -> FaultFound | None:
        state, limit = tick.state, self.telemetry_max_age_s
        if state is None or not tick.fresh:
            last = state.position.rx_s if state is not None else None
            return FaultFound(Fault.STALE_TELEMETRY, f"no fresh state for {limit:g} s", last)
        age = max(state.ages_s(tick.now_s))
        if age > limit:
            rx = min(state.position.rx_s, state.attitude.rx_s)
            return FaultFound(Fault.STALE_TELEMETRY, f"newest state is {age:.3f} s old (limit {limit:g} s)", rx)
        return None

    def _left_offboard(self, hb: HeartbeatInfo, engaged_since_s: float | None) -> FaultFound | None:
        """A heartbeat in another mode, or disarmed. Within MODE_GRACE_S of the engage a heartbeat
        may predate the switch, unless one after the engage has already shown it: then any mode
        change is real (a ground station taking the vehicle back at once, seen in lockstep, where
        0.3 s of wall clock is seconds of flight)."""
        if engaged_since_s is None:
            return None
        ap = self.autopilot
        if ap.is_offboard(hb.custom_mode) and hb.rx_s > engaged_since_s:
            self._switch_seen_for = engaged_since_s
        if hb.rx_s <= engaged_since_s + MODE_GRACE_S and self._switch_seen_for != engaged_since_s:
            return None
        if not ap.is_offboard(hb.custom_mode):
            return FaultFound(Fault.LEFT_OFFBOARD, f"vehicle switched to {ap.mode_name(hb.custom_mode)}", hb.rx_s)
        if not hb.armed:
            return FaultFound(Fault.LEFT_OFFBOARD, "vehicle disarmed", hb.rx_s)
        return None

    @staticmethod
    def sample_age(age_s: float, source: str, worst_age_s: float) -> FaultFound | None:
        """[latency] worst_age_s: the barrier's margin holds for samples up to that age; an older
        one is the stale-telemetry failsafe (its configured safe action), not a silent crossing."""
        if age_s > worst_age_s + CLOCK_BACK_TOLERANCE_S:
            how = "by the vehicle's clock (TIMESYNC)" if source == "timesync" else f"({source} age)"
            return FaultFound(
                Fault.STALE_TELEMETRY,
                f"the state is {1e3 * age_s:.0f} ms old {how}, beyond latency.worst_age_s {1e3 * worst_age_s:.0f} ms",
            )
        return None

    @staticmethod
    def vehicle_clock(previous_t_s: float | None, t_s: float) -> FaultFound | None:
        """The vehicle's timestamp of the state used must not go back within a flight."""
        if previous_t_s is not None and t_s - previous_t_s < -CLOCK_BACK_TOLERANCE_S:
            return FaultFound(Fault.STALE_TELEMETRY, f"the vehicle's clock went back by {previous_t_s - t_s:.3f} s")
        return None
