"""The vehicle's serving loop: read the server socket, step simulated time, keep the heartbeat.

In real-time mode the control periods are paced to the wall clock times `speed_up`
(sim.clock.RealTimePacer). In lockstep mode each setpoint message received (SET_ATTITUDE_TARGET
addressed to this vehicle, whether or not the current mode applies it) advances exactly one
period, then the telemetry due in simulated time is sent; when no setpoint has arrived for
`lockstep_idle_s` of wall time the vehicle runs in real time, so heartbeats, connection and
failsafes (COM_OF_LOSS_T, GUID_TIMEOUT) keep working while the client is quiet. A HEARTBEAT also
goes out at least once per wall second.
"""

from __future__ import annotations

import select
import sys
import threading
import time
from collections import Counter
from typing import Protocol

from sim.clock import Clock, RealTimePacer
from sim.gcs_link import GcsLink, replying_on
from sim.server_socket import ServerSocket
from sim.streams import Streams


class ServedVehicle(Protocol):
    """What the loop drives."""

    counters: Counter[str]
    clock: Clock
    server_socket: ServerSocket
    period_s: float
    streams: Streams
    gcs: GcsLink | None  # the second link (sim.gcs_link)

    @property
    def options(self): ...  # sim.vehicle.VehicleOptions
    @property
    def sim_time_s(self) -> float: ...
    def start(self): ...
    def step(self) -> None: ...
    def handle(self, m) -> bool: ...
    def heartbeat_message(self): ...
    def status_line(self) -> str: ...


class ServeLoop:
    """Runs one vehicle until stop() (see module docstring)."""

    def __init__(self, v: ServedVehicle):
        self.v = v
        o = v.options
        self._stop = threading.Event()
        self._last_heartbeat_wall = -1e9
        self._last_status_wall = -1e9
        self._last_setpoint_wall = -1e9
        self._pacer = RealTimePacer(v.clock, 1.0 if o.lockstep else o.speed_up)
        self._realtime_active = False
        self._started = False

    def started(self) -> None:
        """The server socket is open: simulated time starts now."""
        self._pacer.anchor(self.v.sim_time_s)
        self._started = True

    def stop(self) -> None:
        self._stop.set()

    def heartbeat_sent(self) -> None:
        self._last_heartbeat_wall = self.v.clock.monotonic()

    def serve(self) -> None:
        """Run until stop() (from another thread or a signal handler)."""
        v = self.v
        if not self._started:
            v.start()
        while not self._stop.is_set():
            try:
                self.poll()
            except Exception as exc:  # a bug must not silence the vehicle: count, say it once, go on
                v.counters["loop_error"] += 1
                if v.counters["loop_error"] == 1:
                    print(
                        f"vehicle: internal error ({type(exc).__name__}: {exc}); continuing",
                        file=sys.stderr,
                        flush=True,
                    )
                time.sleep(0.001)

    def _wait_s(self, now: float, max_wait_s: float) -> float:
        """How long to wait for input: until the next paced period, the lockstep idle timeout or
        the next wall-clock heartbeat, at most max_wait_s."""
        v, o = self.v, self.v.options
        realtime = (not o.lockstep) or (now - self._last_setpoint_wall) > o.lockstep_idle_s
        if realtime and not self._realtime_active:
            self._pacer.anchor(v.sim_time_s)
        self._realtime_active = realtime
        if realtime:
            wait = self._pacer.seconds_until(v.sim_time_s + v.period_s)
        else:
            wait = o.lockstep_idle_s - (now - self._last_setpoint_wall)
        return max(0.0, min(wait, max_wait_s, 1.0 - (now - self._last_heartbeat_wall)))

    def _serve_gcs(self) -> None:
        """What arrived on the second link, handled and answered on it (sim.gcs_link); its
        setpoints do not advance lockstep."""
        v = self.v
        assert v.gcs is not None
        link = v.gcs
        link.socket.pump()
        for m in link.socket.receive():
            if self._stop.is_set():
                return
            with replying_on(v, link):
                v.handle(m)

    def poll(self, max_wait_s: float = 0.05) -> None:
        """Wait for input or the next due period (at most max_wait_s), then do what is due."""
        v, o, sock = self.v, self.v.options, self.v.server_socket
        wait = self._wait_s(v.clock.monotonic(), max_wait_s)
        gcs = v.gcs.socket if v.gcs is not None and v.gcs.served else None
        socks = sock.fileno_list() + (gcs.fileno_list() if gcs is not None else [])
        if socks:
            writable = [s.fileno_list()[0] for s in (sock, gcs) if s is not None and s.backlog_bytes]
            try:
                select.select(socks, writable, [], wait)
            except (OSError, ValueError):
                pass
        else:
            time.sleep(wait)
        sock.pump()
        if gcs is not None:
            self._serve_gcs()
        for m in sock.receive():
            if self._stop.is_set():  # SIGTERM between periods: stop now, not after the backlog
                return
            if v.handle(m) and o.lockstep:
                self._last_setpoint_wall = v.clock.monotonic()
                self._realtime_active = False
                v.step()
        if self._realtime_active:
            for _ in range(50):  # bounded catch-up, then read the socket again
                if self._stop.is_set() or not self._pacer.due(v.sim_time_s + v.period_s):
                    break
                v.step()
        now = v.clock.monotonic()
        if now - self._last_heartbeat_wall >= 1.0:
            sock.send(v.heartbeat_message())
            if gcs is not None:
                gcs.send(v.heartbeat_message())
            self._last_heartbeat_wall = now
        if o.status_stream is not None and now - self._last_status_wall >= o.status_interval_s:
            self._last_status_wall = now
            print(v.status_line(), file=o.status_stream, flush=True)
