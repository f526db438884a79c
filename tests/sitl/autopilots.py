"""Real autopilot simulators for the SITL tier: PX4 SITL with SIH and ArduCopter SITL, each a
fresh instance in a fresh working directory, on resources that are free, stopped by its own PID
and process group.

The builds are found through OFFBOARD_SITL_DIR, a folder that holds
`PX4-Autopilot/build/px4_sitl_default/bin/px4` and/or `ardupilot/build/sitl/bin/arducopter`
(docs/tutorials/sitl.md, "The real-SITL tier"). Nothing of PX4 or ArduPilot is in this repository.

Instance N of PX4 (`px4 -i N`, MAV_SYS_ID N + 1) binds UDP 18570+N (its GCS link), 14580+N (its
offboard link, sending to 127.0.0.1:14540+N) and holds the machine-wide lock /tmp/px4_lock-N.
Instance N of ArduCopter (`arducopter -I N --sysid N+1`) listens on TCP 5760+10N (SERIAL0),
5762+10N (SERIAL1), 5763+10N (SERIAL2) and UDP 5501+10N (RC input). Only loopback is used.

This is test support, not product code: it shares nothing with `offboard`.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ENV = "OFFBOARD_SITL_DIR"
PX4_BIN = Path("PX4-Autopilot/build/px4_sitl_default/bin/px4")
AP_BIN = Path("ardupilot/build/sitl/bin/arducopter")
AP_DEFAULTS = Path("ardupilot/Tools/autotest/default_params/copter.parm")
HOW_TO_BUILD = (
    "build PX4 SITL (SIH) and ArduCopter SITL from source and set OFFBOARD_SITL_DIR to the folder "
    "that holds PX4-Autopilot/ and ardupilot/ (docs/tutorials/sitl.md, 'The real-SITL tier')"
)
KINDS = ("px4", "ardupilot")
NAMES = {"px4": "PX4 SITL", "ardupilot": "ArduCopter SITL"}
LOOPBACK = "127.0.0.1"
AP_HOME = (-35.363261, 149.165230, 584.0, 353.0)  # CMAC, sim_vehicle.py's default: lat, lon deg, alt m, heading deg
PX4_HOME = (47.397742, 8.545594)  # SIH's default (SIH_LOC_LAT0 / LON0), deg
EARTH_RADIUS_M = 6378137.0
# Instance 0 last: it is the one a user's own SITL (and every tutorial) takes by default.
INSTANCE_ORDER = (1, 2, 3, 4, 5, 6, 7, 8, 9, 0)
PX4_READY = "Ready for takeoff"
STOP_GRACE_S = 5.0

_reserved: set[tuple[str, int]] = set()  # instances this process has started and not yet stopped
_reserve_lock = threading.Lock()


class SitlError(RuntimeError):
    """A simulator could not be started (not a test failure of the code under test)."""


# ---- the builds -----------------------------------------------------------------------------


def sitl_dir() -> Path | None:
    value = os.environ.get(ENV, "").strip()
    return Path(value).expanduser().resolve() if value else None


def binary(kind: str) -> Path | None:
    """The simulator's executable, or None when OFFBOARD_SITL_DIR is unset or lacks that build."""
    root = sitl_dir()
    if root is None:
        return None
    path = root / (PX4_BIN if kind == "px4" else AP_BIN)
    return path if path.is_file() and os.access(path, os.X_OK) else None


def missing(kind: str) -> str | None:
    """Why `kind` cannot run here (one line, how to build), or None when it can."""
    if binary(kind) is not None:
        return None
    root = sitl_dir()
    where = f"{ENV} is not set" if root is None else f"no {root / (PX4_BIN if kind == 'px4' else AP_BIN)}"
    return f"{NAMES[kind]} not found ({where}): {HOW_TO_BUILD}"


# ---- free resources -----------------------------------------------------------------------


def udp_free(port: int) -> bool:
    """Can a UDP socket bind port on every interface (nobody has it, on any address)?"""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def tcp_free(port: int) -> bool:
    """Can a TCP socket bind port on every interface (nobody listens or is bound there)?"""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def tcp_listening(port: int, host: str = LOOPBACK) -> bool:
    """Is something listening on host:port? Probed by /proc/net/tcp, not by connecting: an
    ArduPilot serial port takes one client, and a probe connection would be that client."""
    want = f"{port:04X}"
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 3 and cols[1].rsplit(":", 1)[-1] == want and cols[3] == "0A":  # LISTEN
                return True
    return False


def px4_lock_holder(n: int) -> int | None:
    """The PID holding PX4's machine-wide lock /tmp/px4_lock-N (a POSIX record lock), else None."""
    path = Path(f"/tmp/px4_lock-{n}")
    try:
        ino = path.stat().st_ino
    except OSError:
        return None
    try:
        locks = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in locks:
        cols = line.split()
        for i, col in enumerate(cols):  # "... WRITE <pid> <maj>:<min>:<inode> <start> <end>"
            parts = col.split(":")
            if len(parts) == 3 and parts[2] == str(ino) and i > 0 and cols[i - 1].isdigit():
                return int(cols[i - 1])
    return None


def px4_ports(n: int) -> dict[str, int]:
    return {"gcs": 18570 + n, "api": 14580 + n, "client": 14540 + n}


def ap_ports(n: int) -> dict[str, int]:
    base = 5760 + 10 * n
    return {"serial0": base, "serial1": base + 2, "serial2": base + 3, "rc_in": 5501 + 10 * n}


def instance_free(kind: str, n: int) -> bool:
    if (kind, n) in _reserved:
        return False
    if kind == "px4":
        return px4_lock_holder(n) is None and all(udp_free(p) for p in px4_ports(n).values())
    ports = ap_ports(n)
    tcp = [ports["serial0"], ports["serial1"], ports["serial2"]]
    return all(tcp_free(p) for p in tcp) and udp_free(ports["rc_in"])


def reserve_instance(kind: str) -> int:
    """The first instance number whose resources are all free; held until `release_instance`."""
    with _reserve_lock:
        for n in INSTANCE_ORDER:
            if instance_free(kind, n):
                _reserved.add((kind, n))
                return n
    raise SitlError(f"no free {NAMES[kind]} instance: every instance 0..9 has a port or lock taken")


def release_instance(kind: str, n: int) -> None:
    with _reserve_lock:
        _reserved.discard((kind, n))


# ---- a running instance ---------------------------------------------------------------------


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when our process dies (Linux), so no simulator outlives
    a test run that was killed."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@dataclass
class Autopilot:
    """One running simulator instance. `connect` is the offboard client's link, `second` the
    second link's pymavlink URL (a ground station or a watcher)."""

    kind: str
    instance: int
    workdir: Path
    log_path: Path
    proc: subprocess.Popen
    started_at: float  # time.monotonic() at the start
    ports: dict[str, int] = field(default_factory=dict)

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def config(self) -> Path:
        """The shipped config for this autopilot."""
        root = Path(__file__).resolve().parents[2]
        return root / "configs" / ("px4-sih.toml" if self.kind == "px4" else "ardupilot-sitl.toml")

    @property
    def connect(self) -> str:
        """The offboard client's connection string."""
        if self.kind == "px4":
            return f"udpin:{LOOPBACK}:{self.ports['client']}"
        return f"tcp:{LOOPBACK}:{self.ports['serial0']}"

    @property
    def second(self) -> str:
        """The second link's pymavlink URL. PX4's GCS link sends to 14550 for every instance
        until a peer talks to it: connect `udpout` to its own port and send a heartbeat first
        (SecondLink does); it then sends to that peer only."""
        if self.kind == "px4":
            return f"udpout:{LOOPBACK}:{self.ports['gcs']}"
        return f"tcp:{LOOPBACK}:{self.ports['serial1']}"

    @property
    def third(self) -> str | None:
        """ArduPilot's SERIAL2 (another MAVLink port); PX4 has no other GCS-like link."""
        return f"tcp:{LOOPBACK}:{self.ports['serial2']}" if self.kind == "ardupilot" else None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, lines: int = 40) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

    def stop(self) -> int | None:
        """TERM to its process group, KILL after 5 s; returns its exit code. Only its own PID
        and group: never a name."""
        proc = self.proc
        pgid = proc.pid  # start_new_session: it leads its own group
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pgid, signal.SIGTERM)
            try:
                proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pgid, signal.SIGKILL)
                proc.wait(5)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pgid, signal.SIGKILL)  # whatever is left of its group (px4's rcS clients)
        release_instance(self.kind, self.instance)
        return proc.returncode

    def describe(self) -> str:
        return f"{NAMES[self.kind]} #{self.instance} (sysid {self.sysid}, pid {self.proc.pid}) in {self.workdir}"


def east_of(lat_deg: float, lon_deg: float, east_m: float) -> float:
    """The longitude east_m east of (lat, lon), deg (a fleet's homes laid out east-west: PX4 SIH keeps
    its home latitude as a float32, 0.42 m steps at 47 deg N; the longitude's are 0.07 m)."""
    return lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat_deg))))


def _spawn(kind: str, n: int, workdir: Path, env_extra: dict[str, str] | None, home_east_m: float = 0.0) -> Autopilot:
    exe = binary(kind)
    if exe is None:
        raise SitlError(missing(kind) or kind)
    workdir.mkdir(parents=True, exist_ok=True)
    log_path = workdir / f"{kind}.log"
    env = dict(os.environ)
    if kind == "px4":
        env.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
        if home_east_m:
            lat, lon = PX4_HOME
            env.update(PX4_HOME_LAT=f"{lat:.9f}", PX4_HOME_LON=f"{east_of(lat, lon, home_east_m):.9f}")
        build = exe.parent.parent
        argv = [str(exe), "-d", "-i", str(n), "-w", str(workdir), str(build / "etc")]
        ports = px4_ports(n)
    else:
        root = sitl_dir()
        assert root is not None
        ports = ap_ports(n)
        # ArduPilot exits when its parent dies (SITL_State checks getppid's PID): the parent is
        # this process, which lives as long as the test, and no simulator outlives it.
        argv = [str(exe), "-I", str(n), "--sysid", str(n + 1), "--model", "+", "--speedup", "1", "--wipe"]
        lat, lon, alt, hdg = AP_HOME
        home = f"{lat:.9f},{east_of(lat, lon, home_east_m):.9f},{alt:g},{hdg:g}"
        argv += ["--home", home, "--defaults", str(root / AP_DEFAULTS)]
        argv += ["--serial0", f"tcp:{ports['serial0']}", "--serial1", f"tcp:{ports['serial1']}"]
        argv += ["--serial2", f"tcp:{ports['serial2']}"]
    env.update(env_extra or {})
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            argv,
            cwd=workdir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stopped by its PGID, never by name
            preexec_fn=_die_with_parent,
        )
    return Autopilot(kind, n, workdir, log_path, proc, time.monotonic(), ports)


PX4_START_FAILURES = ("PX4 server already running", "bind failed", "failed to set lock")


def _wait_ready(ap: Autopilot, timeout_s: float) -> None:
    """PX4: "Ready for takeoff" in its output. ArduPilot: its SERIAL0 listening (its EKF needs
    ~40 s more for a local position; the runner waits for that itself)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not ap.alive():
            raise SitlError(f"{ap.describe()} exited with {ap.proc.returncode}:\n{ap.log_tail()}")
        if ap.kind == "px4":
            text = ap.log_text()
            bad = [w for w in PX4_START_FAILURES if w in text]
            if bad:
                raise SitlError(f"{ap.describe()}: {bad[0]!r} in its output:\n{ap.log_tail()}")
            if PX4_READY in text:
                return
        elif tcp_listening(ap.ports["serial0"]) and tcp_listening(ap.ports["serial1"]):
            return
        time.sleep(0.1)
    raise SitlError(f"{ap.describe()} not ready within {timeout_s:.0f} s:\n{ap.log_tail()}")


def start(
    kind: str,
    workdir: Path,
    wait: bool = True,
    ready_timeout_s: float = 60.0,
    env: dict[str, str] | None = None,
    home_east_m: float = 0.0,
) -> Autopilot:
    """A fresh instance of `kind` in `workdir` (made fresh), on the first free instance number.
    wait=False returns as soon as the process runs (a cold boot: the client starts with it);
    `wait_ready(ap)` waits later. home_east_m: its home that far east of the default one (a
    fleet). A start that loses a race for its ports is retried once on the next free instance."""
    last: Exception | None = None
    for _attempt in range(3):
        n = reserve_instance(kind)
        ap = _spawn(kind, n, workdir / f"{kind}-{n}", env, home_east_m)
        if not wait:
            return ap
        try:
            _wait_ready(ap, ready_timeout_s)
            return ap
        except SitlError as exc:
            last = exc
            ap.stop()
            if ap.kind == "px4" and not any(w in ap.log_text() for w in PX4_START_FAILURES):
                break
    raise SitlError(str(last))


def wait_ready(ap: Autopilot, timeout_s: float = 60.0) -> None:
    _wait_ready(ap, timeout_s)


def say(text: str) -> None:
    print(f"[sitl {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)
