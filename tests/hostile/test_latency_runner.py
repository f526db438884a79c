"""A link that delivers old samples, over MAVLink in real time (issue 18): the runner learns the
vehicle's clock with TIMESYNC (the simulated vehicle's clock offset by 1000 s and 300 ppm fast),
records each state's true age, the latency-aware law flies on it, and a state older than
[latency] worst_age_s is the failsafe. The link is a UDP proxy on 127.0.0.1 between the runner and
the simulated vehicle (its own process), which delays or swaps the datagrams that carry ODOMETRY."""

from __future__ import annotations

import heapq
import math
import select
import socket
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
from runner_support import LOOPBACK, MSG_ODOMETRY, PAPER, frames_of

from offboard.config import loading as config
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.timesync import ClockSync
from offboard.records.flight_log import metrics_of
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from sim.vehicle_process import SimVehicle, free_port

CLOCK = ["--clock-offset", "1000", "--clock-drift", "300"]


class OdometryProxy:
    """runner <-> proxy <-> vehicle over UDP. The vehicle's datagrams that carry ODOMETRY are
    delayed by delay_s ("delay"), or every two are swapped (the first held until the second has
    gone, "swap"); everything else (TIMESYNC answers included) passes at once."""

    def __init__(self, runner_port: int, mode: str, delay_s: float = 0.0):
        self.runner_port, self.mode, self.delay_s = runner_port, mode, delay_s
        self.to_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_vehicle.bind((LOOPBACK, 0))
        self.to_runner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_runner.bind((LOOPBACK, 0))
        self.vehicle_side_port = self.to_vehicle.getsockname()[1]
        self.vehicle_addr = None
        self.swapped = 0
        self._due: list[tuple[float, int, bytes]] = []  # (when, order, datagram)
        self._held: bytes | None = None
        self._order = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="odometry-proxy", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        self.to_vehicle.close()
        self.to_runner.close()

    def _send(self, data: bytes) -> None:
        self.to_runner.sendto(data, (LOOPBACK, self.runner_port))

    def _from_vehicle(self, data: bytes, now: float) -> None:
        if not any(msgid == MSG_ODOMETRY for msgid, *_ in frames_of(data)):
            self._send(data)
        elif self.mode == "delay":
            self._order += 1
            heapq.heappush(self._due, (now + self.delay_s, self._order, data))
        elif self.mode == "swap":
            if self._held is None:
                self._held = data
            else:
                self._send(data)
                self._send(self._held)
                self._held = None
                self.swapped += 1
        else:
            self._send(data)

    def _run(self) -> None:
        socks = [self.to_vehicle, self.to_runner]
        while not self._stop.is_set():
            r, _, _ = select.select(socks, [], [], 0.001)
            now = time.monotonic()
            for s in r:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.to_vehicle:
                    self.vehicle_addr = addr
                    self._from_vehicle(data, now)
                elif self.vehicle_addr is not None:
                    self.to_vehicle.sendto(data, self.vehicle_addr)
            while self._due and self._due[0][0] <= time.monotonic():
                self._send(heapq.heappop(self._due)[2])


def fly(mode: str, overrides: dict | None, duration_s: float, delay_s: float = 0.0, preset: str = "best"):
    cfg = config.load(PAPER, preset, overrides)
    port = free_port()
    with (
        OdometryProxy(port, mode, delay_s) as proxy,
        SimVehicle(
            "px4",
            PAPER,
            preset,
            spawn="hover",
            lockstep=False,
            udp_target_port=proxy.vehicle_side_port,
            extra_args=CLOCK,
        ),  # fmt: skip
    ):
        link = Link(parse_endpoint(f"udpin:{LOOPBACK}:{port}"))
        try:
            settings = RunnerSettings.from_config(cfg, pacing=Pacing.REALTIME, duration_s=duration_s)
            result = Runner(cfg, settings, link).run()
        finally:
            link.close()
    flown = [r for r in result.rows if math.isfinite(r.age_s)]
    return SimpleNamespace(result=result, cfg=cfg, ages=np.array([r.age_s for r in flown]), swapped=proxy.swapped,
                           received=np.array([r.age_position_s for r in flown]), link=link)  # fmt: skip


def test_the_clock_sync_follows_an_offset_and_a_drift_and_ignores_what_it_did_not_ask():
    """Answers from a vehicle clock 1000 s ahead and 300 ppm fast over a link of 1 to 4 ms each way,
    20 s of them: the vehicle's clock to within half the quickest round trip (the first answer's
    offset alone would be 6 ms off by then); a made-up answer and the vehicle's own requests
    (tc1 = 0) change nothing."""
    rng = np.random.default_rng(3)
    sync = ClockSync()
    t = 100.0
    assert sync.vehicle_time_s(t) is None
    first = None
    while t < 120.0:
        ts1 = sync.request_due(t)
        if ts1 is not None:
            up, down = rng.uniform(0.001, 0.004, 2)
            vehicle = 1000.0 + (t + up) * (1.0 + 300e-6)
            assert sync.handle(int(vehicle * 1e9), ts1, t + up + down)
            first = sync.offset_s(t) if first is None else first
        t += 0.01
    before = sync.vehicle_time_s(t)
    assert not sync.handle(int(5e18), 12345, t) and not sync.handle(0, ts1 or 0, t)
    assert sync.vehicle_time_s(t) == before and sync.ignored == 1
    truth = 1000.0 + t * (1.0 + 300e-6)
    assert abs(before - truth) < sync.uncertainty_s + 2e-4
    assert abs(t + first - truth) > 0.005


def test_the_runner_records_the_true_age_of_a_late_sample_and_fails_safe_beyond_the_worst_age():
    """ODOMETRY 40 ms late through the proxy (TIMESYNC on time), the vehicle's clock 1000 s off and
    300 ppm fast. The received-side age stays near a period; the recorded age (TIMESYNC) is the
    40 ms plus the cycle's phase, and the latency-aware law flies the paper's scenario on it. With
    latency.worst_age_s = 0.03 the same link is the stale-telemetry failsafe, named, at once."""
    aware = {"latency": {"aware": True, "worst_age_s": 0.1}}
    ok = fly("delay", aware, 3.0, delay_s=0.04)
    assert ok.result.outcome is Outcome.COMPLETED, ok.result.reason
    assert ok.link.clock_sync.answers >= 5 and ok.result.timing["sample_age_source"].get("timesync", 0) > 100
    assert 0.035 < np.median(ok.ages) < 0.06 and np.median(ok.received) < 0.015
    assert ok.result.timing["sample_age_s"]["p50"] == pytest.approx(np.median(ok.ages), abs=0.005)
    horizons = [r.horizon_s for r in ok.result.rows if math.isfinite(r.horizon_s)]
    assert horizons and np.median(horizons) > 0.035  # the law predicted over the age it was told
    bad = fly("delay", {"latency": {"aware": True, "worst_age_s": 0.03}}, 3.0, delay_s=0.04)
    assert bad.result.outcome is Outcome.FAILSAFE
    assert "beyond latency.worst_age_s 30 ms" in bad.result.reason and "TIMESYNC" in bad.result.reason


@pytest.mark.slow  # three 25 s real-time flights
def test_with_the_aware_law_a_link_that_swaps_telemetry_costs_no_more_than_a_clean_one():
    """Real time, PX4 personality, the paper's scenario for 25 s (the RMS is over t >= 10 s: 12 s
    flights leave 2 s of it, and the clean link alone then spreads by +-13 % from run to run), the
    latency-aware law: every second ODOMETRY datagram arriving after the next costs the RMS error
    at most 10 % over the clean link's (measured +1 and +6 %); the plain law on the same swapping
    link pays the figure of a link that loses those samples (docs/howto/robustness.md, "What it survives")."""
    aware = {"latency": {"aware": True, "worst_age_s": 0.1}}
    clean = fly("pass", aware, 25.0)
    late = fly("swap", aware, 25.0)
    plain = fly("swap", None, 25.0)
    rms = {}
    for name, f in (("clean", clean), ("late", late), ("plain", plain)):
        assert f.result.outcome is Outcome.COMPLETED, f.result.reason
        rms[name] = metrics_of(f.result, f.cfg)[0]["rms_position_error_m"]
    assert late.swapped > 1000 and late.link.telemetry.stale > 0.9 * late.swapped
    assert rms["late"] <= 1.1 * rms["clean"], rms
    assert rms["plain"] > 3 * rms["late"], rms


@pytest.mark.parametrize("args", [["--clock-offset", "-1"], ["--clock-drift", "1e6"], ["--clock-offset", "nan"]])
def test_a_bad_vehicle_clock_is_one_line_and_exit_2(args):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "sim", "--personality", "px4", *args], capture_output=True, text=True,
                       timeout=30)  # fmt: skip
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
