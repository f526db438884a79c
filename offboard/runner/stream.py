"""The setpoint stream: SET_ATTITUDE_TARGET (ours) or SET_POSITION_TARGET_LOCAL_NED (the
position baseline) encoded, packed and written, with the loop's timing
(period between flying sends, compute, the send itself, the telemetry age of the state used)."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.link import position_target, setpoint
from offboard.link.link import Link
from offboard.link.position_target import PositionTargetSetpoint
from offboard.link.setpoint import AttitudeSetpoint


def _stats(xs: list[float]) -> dict[str, float] | None:
    if not xs:
        return None
    a = np.asarray(xs)
    return {"mean": float(a.mean()), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _age_stats(xs: list[float]) -> dict[str, float] | None:
    s = _stats(xs)
    if s is None:
        return None
    return {**s, "p50": float(np.percentile(np.asarray(xs), 50))}


@dataclass
class Timing:
    periods_s: list[float] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)  # state in -> setpoint message encoded (wall)
    compute_cpu_s: list[float] = field(default_factory=list)  # the same in this thread's CPU time
    send_s: list[float] = field(default_factory=list)  # the send itself (socket syscall, tlog write)
    telemetry_age_s: list[float] = field(default_factory=list)
    # the state's age on the vehicle's clock (offboard.runner.Runner._sample_age), and its sources
    sample_age_s: list[float] = field(default_factory=list)
    age_sources: Counter = field(default_factory=Counter)
    overruns: int = 0

    def summary(self, nominal_period_s: float) -> dict[str, Any]:
        jitter = [abs(p - nominal_period_s) for p in self.periods_s]
        per, jit = _stats(self.periods_s), _stats(jitter)
        return {
            "cycles": len(self.compute_s),
            "period_nominal_s": nominal_period_s,
            "period_mean_s": per["mean"] if per else None,
            "period_jitter_p99_s": jit["p99"] if jit else None,
            "period_jitter_max_s": jit["max"] if jit else None,
            "compute_s": _stats(self.compute_s),
            "compute_cpu_s": _stats(self.compute_cpu_s),
            "send_s": _stats(self.send_s),
            "telemetry_age_s": _stats(self.telemetry_age_s),
            "sample_age_s": _age_stats(self.sample_age_s),
            "sample_age_source": dict(self.age_sources),
            "overruns": self.overruns,
        }


@dataclass(frozen=True)
class Sent:
    """perf_counter() / thread_time() once the message was encoded, perf_counter() after the send."""

    encoded_s: float
    encoded_cpu_s: float
    sent_s: float


class SetpointStream:
    def __init__(self, link: Link, timing: Timing):
        self.link = link
        self.timing = timing
        self._last_send_s: float | None = None

    def pause(self) -> None:
        """Nothing is sent for a while (the autopilot's own take-off): the next flying send's period
        is not measured from the last send before it."""
        self._last_send_s = None

    def send(self, sp: AttitudeSetpoint | PositionTargetSetpoint, now: float, flying: bool) -> Sent:
        """Encode and send; a flying send's period (from the previous send) goes into the timing."""
        c = self.link.connection
        if isinstance(sp, PositionTargetSetpoint):
            msg = position_target.encode(c.mav, sp, c.target_system, c.target_component, c.time_boot_ms())
        else:
            msg = setpoint.encode(c.mav, sp, c.target_system, c.target_component, c.time_boot_ms())
        buf = c.pack(msg)
        encoded_s, encoded_cpu_s = time.perf_counter(), time.thread_time()
        c.write(buf)
        sent_s = time.perf_counter()
        c.counters.setpoints_sent += 1
        if flying and self._last_send_s is not None:
            self.timing.periods_s.append(now - self._last_send_s)
        self._last_send_s = now
        return Sent(encoded_s, encoded_cpu_s, sent_s)
