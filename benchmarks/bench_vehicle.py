"""Speed of the simulated vehicle over real UDP on loopback, the vehicle in its own process.

1. Lockstep: a pymavlink client asks for ODOMETRY, ATTITUDE_QUATERNION and LOCAL_POSITION_NED at
   100 Hz and answers every ODOMETRY with a SET_ATTITUDE_TARGET (OFFBOARD, hover thrust), so each
   answer advances the plant one 10 ms control period. Prints simulated seconds per wall second.
2. Real time (x1): the period between consecutive ATTITUDE messages (PX4 default 100 Hz) as the
   client receives them; prints p50 / p99 of the period and of its deviation from 10 ms.

    python benchmarks/bench_vehicle.py [--sim-seconds 50] [--jitter-seconds 10]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.testing import VehicleProcess, free_port, wait_heartbeat


def _client(port: int):
    return mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
    )


def _ack(conn, command, *params, timeout_s=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if m is not None and m.command == command:
            return m.result
    raise RuntimeError(f"no COMMAND_ACK for {command}")


# the fast PX4 streams a client that flies on ODOMETRY alone can switch off (interval -1)
_UNNEEDED = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE_TARGET")


def lockstep(sim_seconds: float = 50.0, lean: bool = False) -> dict:
    """lean: the client turns off the streams it does not use (as a real client should), so the
    vehicle encodes and the client parses about one frame per step instead of five."""
    cport, vport = free_port(), free_port()
    conn = _client(cport)
    args = [
        "--personality",
        "px4",
        "--lockstep",
        "--spawn",
        "hover",
        "--udp-bind",
        f"127.0.0.1:{vport}",
        "--udp-target",
        f"127.0.0.1:{cport}",
        "--status-interval",
        "0",
    ]
    with VehicleProcess(args):
        wait_heartbeat(conn, 5.0)
        for mid in (
            mav.MAVLINK_MSG_ID_ODOMETRY,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        ):
            assert _ack(conn, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 10000) == mav.MAV_RESULT_ACCEPTED
        if lean:
            for name in _UNNEEDED:
                mid = getattr(mav, f"MAVLINK_MSG_ID_{name}")
                assert _ack(conn, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1) == mav.MAV_RESULT_ACCEPTED
        for _ in range(20):
            conn.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.4)
            time.sleep(0.005)
        assert _ack(conn, mav.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mav.MAV_RESULT_ACCEPTED
        steps = int(round(sim_seconds * 100))
        # the answering loop reads datagrams straight from the socket and parses them with the
        # connection's MAVLink codec (several frames per datagram), answering each ODOMETRY
        sock, codec = conn.port, conn.mav
        sock.setblocking(True)
        sock.settimeout(1.0)
        vehicle_addr = ("127.0.0.1", vport)

        def answer(t_ms: int) -> None:
            sock.sendto(
                codec.set_attitude_target_encode(t_ms, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.4).pack(codec), vehicle_addr
            )

        first = last = None
        received = 0
        t0 = time.perf_counter()
        answer(0)
        while received < steps:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                answer(0)
                continue
            for m in codec.parse_buffer(data) or ():
                if m.get_type() == "ODOMETRY":
                    received += 1
                    first = m.time_usec if first is None else first
                    last = m.time_usec
                    answer(m.time_usec // 1000)
        wall = time.perf_counter() - t0
    conn.close()
    sim = (last - first) * 1e-6
    return {"sim_s": sim, "wall_s": wall, "speed_x": sim / wall}


def jitter(seconds: float = 10.0) -> dict:
    cport, vport = free_port(), free_port()
    conn = _client(cport)
    args = [
        "--personality",
        "px4",
        "--spawn",
        "hover",
        "--udp-bind",
        f"127.0.0.1:{vport}",
        "--udp-target",
        f"127.0.0.1:{cport}",
        "--status-interval",
        "0",
    ]
    stamps = []
    with VehicleProcess(args):
        wait_heartbeat(conn, 5.0)
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            m = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
            if m is not None:
                stamps.append(time.perf_counter())
    conn.close()
    periods_ms = [1e3 * (b - a) for a, b in zip(stamps[1:], stamps[2:])]
    dev = sorted(abs(p - 10.0) for p in periods_ms)
    periods_ms.sort()

    def pct(xs, q):
        return xs[min(len(xs) - 1, int(q * len(xs)))]

    return {
        "n": len(periods_ms),
        "period_p50_ms": pct(periods_ms, 0.5),
        "period_p99_ms": pct(periods_ms, 0.99),
        "period_mean_ms": statistics.fmean(periods_ms),
        "jitter_p50_ms": pct(dev, 0.5),
        "jitter_p99_ms": pct(dev, 0.99),
        "jitter_max_ms": dev[-1],
    }


def host_baseline(seconds: float = 5.0) -> dict:
    """How late a bare select() loop at 100 Hz wakes on this machine: the floor under any jitter
    figure (a virtual machine that is descheduled shows it here too)."""
    import select
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        late = []
        nxt = time.perf_counter()
        for _ in range(int(seconds * 100)):
            nxt += 0.01
            w = nxt - time.perf_counter()
            if w > 0:
                select.select([s], [], [], w)
            late.append(1e3 * (time.perf_counter() - nxt))
    late.sort()
    return {"late_p50_ms": late[len(late) // 2], "late_p99_ms": late[int(0.99 * len(late))], "late_max_ms": late[-1]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=50.0)
    ap.add_argument("--jitter-seconds", type=float, default=10.0)
    a = ap.parse_args(argv)
    for lean in (False, True):
        ls = lockstep(a.sim_seconds, lean)
        what = "only ODOMETRY streamed fast" if lean else "PX4's default streams plus the three at 100 Hz"
        print(
            f"lockstep: {ls['sim_s']:.2f} s simulated in {ls['wall_s']:.2f} s wall = {ls['speed_x']:.1f}x real time "
            f"(client answering every ODOMETRY at 100 Hz over UDP; {what})"
        )
    j = jitter(a.jitter_seconds)
    print(
        f"real time: ATTITUDE at 100 Hz, {j['n']} periods: period p50 {j['period_p50_ms']:.3f} ms, "
        f"p99 {j['period_p99_ms']:.3f} ms, mean {j['period_mean_ms']:.3f} ms; "
        f"jitter |period - 10 ms| p50 {j['jitter_p50_ms']:.3f} ms, p99 {j['jitter_p99_ms']:.3f} ms, "
        f"max {j['jitter_max_ms']:.3f} ms"
    )
    h = host_baseline(min(5.0, a.jitter_seconds))
    print(
        f"host baseline: a bare select() loop at 100 Hz wakes late by p50 {h['late_p50_ms']:.3f} ms, "
        f"p99 {h['late_p99_ms']:.3f} ms, max {h['late_max_ms']:.3f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
