"""The vehicle's clock against ours, from MAVLink TIMESYNC, so that each sample's true age is known.

A sample's timestamp (ODOMETRY.time_usec, LOCAL_POSITION_NED.time_boot_ms) is on the vehicle's
clock; what we can measure with ours is only how long ago it was received. The true age, the
vehicle's clock now minus the timestamp, also holds the link's latency. TIMESYNC gives it: we send
tc1 = 0, ts1 = our monotonic clock (ns); PX4 and ArduPilot answer tc1 = their clock (ns, the same
boot clock their samples are stamped on), ts1 echoed (PX4 mavlink_timesync.cpp, ArduPilot
GCS_MAVLINK::handle_timesync; the simulated vehicle likewise, sim/message_handlers.py). With the
answer received at r, the vehicle's clock read tc1 at about the middle of [ts1, r]:

    offset = tc1 - (ts1 + r) / 2,  error at most (r - ts1) / 2 (the round trip's asymmetry).

The estimate keeps the answers of the last WINDOW_S, uses those within RTT_SLACK of the quickest
round trip (a queue on the way makes a round trip long and its midpoint wrong), and fits
offset = a + b t to them once they span MIN_FIT_SPAN_S (b: the vehicle's clock rate against
ours, parts per million: a crystal's tens, a simulated vehicle's speed-up, a SITL's simulated
time falling behind a loaded host); before that, the quickest answer's offset. An answer to no
request of ours (another client's, or made up) is ignored and counted; so is one with a round
trip over MAX_RTT_S. Pure: the link sends the requests (`request_due`) and hands over the
answers (`handle`).

Seen on the real SITLs (this machine, loopback, 20 s): PX4 SIH answers every request, round trip
0.14 to 0.17 ms at the quickest, its clock 0.47 % slow against ours and wandering by ms within
seconds (simulated time on a loaded host); ODOMETRY 0.1 ms (p1) to 6.2 ms (median) to 13 ms
(p99) old on arrival. ArduPilot SITL answers every request (0.45 to 0.57 ms), but its ATTITUDE
stamps come out 2.6 ms (median; 6 ms at most) ahead of the clock its answers give, so those
samples read younger than their arrival: the runner then takes the receive-side age
(offboard.runner.Runner._sample_age).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

REQUEST_PERIOD_S = 0.1  # PX4 asks its own at 10 Hz too
FIRST_REQUESTS, FIRST_PERIOD_S = 10, 0.02  # a quick first estimate
# a short window: a SITL's clock is simulated time, which on a loaded host wanders from ours by
# milliseconds within seconds (PX4 SIH here: -0.5 to -1 % over 20 s, 9 ms RMS off any one line);
# a real autopilot's crystal is tens of ppm, for which any window is straight
WINDOW_S = 3.0
MAX_RTT_S = 1.0
RTT_SLACK_S = 0.002  # answers this close to the quickest round trip (or a quarter of it) are good ones
MIN_FIT_SPAN_S = 1.0  # fit a drift only over this much time
MAX_PENDING = 64


@dataclass(frozen=True, slots=True)
class SyncSample:
    """One answer: our clock at its round trip's middle, the offset (vehicle - ours) and the round trip, s."""

    t_local_s: float
    offset_s: float
    rtt_s: float


class ClockSync:
    def __init__(self) -> None:
        self.samples: deque[SyncSample] = deque()
        self._pending: dict[int, float] = {}  # ts1 (ns) of our requests -> sent at (s)
        self._next_s: float | None = None
        self.requests = 0
        self.answers = 0
        self.ignored = 0  # answers to no request of ours, or too slow
        self._fit: tuple[float, float, float] | None = None  # (t_ref, a, b), refitted on each answer

    def request_due(self, now_s: float) -> int | None:
        """ts1 (ns) of a request to send now, or None: every REQUEST_PERIOD_S (the first few
        faster)."""
        if self._next_s is not None and now_s < self._next_s:
            return None
        self.requests += 1
        period = FIRST_PERIOD_S if self.requests <= FIRST_REQUESTS else REQUEST_PERIOD_S
        self._next_s = now_s + period
        ts1 = int(now_s * 1e9)
        self._pending[ts1] = now_s
        if len(self._pending) > MAX_PENDING:
            self._pending.pop(next(iter(self._pending)))
        return ts1

    def handle(self, tc1_ns: int, ts1_ns: int, rx_s: float) -> bool:
        """A TIMESYNC from the vehicle; True when it was an answer to one of ours (tc1 = 0 is the
        vehicle's own request, not ours to learn from)."""
        if tc1_ns == 0:
            return False
        sent = self._pending.pop(ts1_ns, None)
        if sent is None or not 0.0 <= rx_s - sent <= MAX_RTT_S:
            self.ignored += 1
            return False
        self.answers += 1
        mid = 0.5 * (sent + rx_s)
        self.samples.append(SyncSample(mid, tc1_ns * 1e-9 - mid, rx_s - sent))
        while self.samples and self.samples[0].t_local_s < mid - WINDOW_S:
            self.samples.popleft()
        self._fit = self._fit_now()
        return True

    def _good(self) -> list[SyncSample]:
        quickest = min(s.rtt_s for s in self.samples)
        slack = max(RTT_SLACK_S, 0.25 * quickest)
        return [s for s in self.samples if s.rtt_s <= quickest + slack]

    def _fit_now(self) -> tuple[float, float, float] | None:
        good = self._good()
        span = good[-1].t_local_s - good[0].t_local_s
        t_ref = sum(s.t_local_s for s in good) / len(good)
        a = sum(s.offset_s for s in good) / len(good)
        if len(good) < 3 or span < MIN_FIT_SPAN_S:
            best = min(good, key=lambda s: s.rtt_s)
            return best.t_local_s, best.offset_s, 0.0
        stt = sum((s.t_local_s - t_ref) ** 2 for s in good)
        b = sum((s.t_local_s - t_ref) * (s.offset_s - a) for s in good) / stt
        return t_ref, a, b

    @property
    def synced(self) -> bool:
        return self._fit is not None

    def offset_s(self, at_local_s: float) -> float | None:
        """The vehicle's clock minus ours at our time at_local_s, s (None before any answer)."""
        if self._fit is None:
            return None
        t_ref, a, b = self._fit
        return a + b * (at_local_s - t_ref)

    def vehicle_time_s(self, at_local_s: float) -> float | None:
        off = self.offset_s(at_local_s)
        return None if off is None else at_local_s + off

    @property
    def uncertainty_s(self) -> float | None:
        """Half the quickest round trip: the bound on the offset's error (an asymmetric link)."""
        return None if not self.samples else 0.5 * min(s.rtt_s for s in self.samples)

    def summary(self) -> dict:
        fit = self._fit
        return {
            "requests": self.requests,
            "answers": self.answers,
            "ignored": self.ignored,
            "offset_s": None if fit is None else fit[1],
            "drift_ppm": None if fit is None else fit[2] * 1e6,
            "rtt_min_s": None if not self.samples else min(s.rtt_s for s in self.samples),
        }
