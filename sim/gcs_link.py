"""The vehicle's second link, for a ground station, served as the real SITLs serve one.

PX4 SITL starts two MAVLink instances (ROMFS px4-rc.mavlink): the offboard one (`-m onboard`,
UDP 14580 -> 14540, the link the runner flies on) and a GCS one, `mavlink start -x -u
$udp_gcs_port_local -r 4000000 -f`: UDP bound on 18570 + instance, sending to 14550 (PX4's
default remote port, where QGroundControl listens), in the "normal" mode's streams
(`Mavlink::configure_streams_to_default`, MAVLINK_MODE_NORMAL). ArduPilot SITL serves each serial
port as a TCP server (SERIAL0 5760, SERIAL1 5762, SERIAL2 5763), and each port is its own MAVLink
channel with its own stream rates (SRn_*): a ground station asks for its streams with
REQUEST_DATA_STREAM (MAVProxy at 4 Hz), which changes that channel's rates only.

So the second link here is a second `ServerSocket` (its own codec: sequence numbers, signing
state) with its own `Streams`. Both links see the same vehicle: telemetry is built from the same
step's state, STATUSTEXT and the wall-clock heartbeat go to both, and every message received on
the GCS link is handled as on the offboard link, answered on the GCS link (COMMAND_ACK,
PARAM_VALUE, MESSAGE_INTERVAL, requested messages) and with stream-rate changes applied to the
GCS link's streams (`replying_on`). One difference: only the offboard link's setpoints
advance lockstep (lockstep is the offboard client's clock; a GCS's setpoint is flown by the same
rules but does not step time).

A second link that cannot be opened (its port busy: another vehicle on this machine serves it)
does not stop the vehicle: it is reported once (`GcsLink.error`) and the vehicle serves without
it, as PX4 carries on when one MAVLink instance fails to start.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.server_socket import ServerSocket, SocketSpec, Transport
from sim.streams import Streams

PX4_GCS_BIND = ("127.0.0.1", 18570)  # udp_gcs_port_local = 18570 + instance
PX4_GCS_PORT = 14550  # the GCS instance's remote port (QGroundControl listens there)
ARDUPILOT_GCS_PORT = 5763  # SERIAL2 of ArduPilot SITL (SERIAL0 5760 is the runner's)

# PX4's MAVLINK_MODE_NORMAL streams (mavlink_main.cpp, v1.15/v1.16), the messages this vehicle builds
# (ALTITUDE, RC_CHANNELS, SERVO_OUTPUT_RAW, POSITION_TARGET_*, ... it has none of)
PX4_GCS_STREAMS_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: 2.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}


def default_spec(personality: str, port: int | None = None, bind: tuple[str, int] | None = None) -> SocketSpec:
    """The SITL's GCS link: PX4 UDP bound on `bind` (18570) sending to 127.0.0.1:`port` (14550);
    ArduPilot a TCP server on 127.0.0.1:`port` (5763)."""
    if personality == "px4":
        return SocketSpec(Transport.UDP, bind or PX4_GCS_BIND, ("127.0.0.1", PX4_GCS_PORT if port is None else port))
    return SocketSpec(Transport.TCP, ("127.0.0.1", ARDUPILOT_GCS_PORT if port is None else port))


def streams_hz(personality: str, offboard_defaults_hz: dict[int, float]) -> dict[int, float]:
    """The GCS link's default streams: PX4's normal mode; ArduPilot's are the same as on any
    channel (only HEARTBEAT until the GCS asks)."""
    return dict(PX4_GCS_STREAMS_HZ) if personality == "px4" else dict(offboard_defaults_hz)


class GcsLink:
    """The second link: its server socket and its own stream rates (see module docstring)."""

    def __init__(self, spec: SocketSpec, sysid: int, compid: int, defaults_hz: dict[int, float], signing_key=None):
        # signed like the offboard link when the vehicle has a key; the signing state file is the
        # offboard link's alone (this link starts from the wall clock)
        self.socket = ServerSocket(spec, sysid, compid, signing_key)
        self.streams = Streams(defaults_hz)
        self.error = ""  # why the link could not be opened ("" when it is served)

    def start(self) -> None:
        try:
            self.socket.start()
        except OSError as exc:
            self.error = f"cannot open {self.socket.spec.describe()}: {exc.strerror or exc}"
            self.socket.close()

    @property
    def served(self) -> bool:
        return self.socket.bound is not None and not self.error

    def close(self) -> None:
        self.socket.close()

    def describe(self) -> str:
        return f"gcs link {self.socket.describe()}" if self.served else "no gcs link"

    def send(self, msg) -> None:
        if self.served:
            self.socket.send(msg)


class LinkedVehicle(Protocol):
    """What `replying_on` swaps: the vehicle's link being served and its streams."""

    server_socket: ServerSocket
    streams: Streams


@contextmanager
def replying_on(v: LinkedVehicle, link: GcsLink) -> Iterator[None]:
    """While a message from the GCS link is handled: answers (COMMAND_ACK, PARAM_VALUE, requested
    messages) go out on that link and stream-rate changes apply to its streams, as each MAVLink
    channel of an autopilot answers on itself. Everything that writes to the vehicle's
    `server_socket` / `streams` while handling a message so answers the link it came from, the
    handlers of later features included; STATUSTEXT goes to both links (`vehicle.serving_sockets`)."""
    saved = v.server_socket, v.streams
    v.server_socket, v.streams = link.socket, link.streams
    try:
        yield
    finally:
        v.server_socket, v.streams = saved
