"""Connection strings as users type them, in pymavlink's and in MAVSDK's spelling.

pymavlink:  udpin:HOST:PORT   udpout:HOST:PORT   udp:HOST:PORT (= udpin)   tcp:HOST:PORT
            tcpin:HOST:PORT   serial:DEVICE:BAUD   /dev/ttyACM0[:BAUD]   COM3[:BAUD]
MAVSDK:     udp://[HOST]:PORT (listen; empty host = all interfaces)   udpin://HOST:PORT
            udpout://HOST:PORT   tcp://HOST:PORT (connect)   tcpout://HOST:PORT   tcpin://HOST:PORT
            serial:///dev/ttyACM0[:BAUD]   serial://COM3[:BAUD]

Everything is parsed into one `Endpoint` whose `device` is what `pymavlink.mavutil` opens. A string
that fits none of these raises `EndpointError` naming the accepted forms. Hosts are IPv4 addresses
or names: pymavlink opens its UDP and TCP sockets as AF_INET, so an IPv6 address ([::1]) is refused
here rather than failing inside pymavlink.
"""

from __future__ import annotations

import os
import re
import stat
from dataclasses import dataclass
from enum import Enum

DEFAULT_SERIAL_BAUD = 57600

FORMS = (
    "udpin:0.0.0.0:14540, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, serial:/dev/ttyACM0:921600, "
    "udp://:14540, udpin://0.0.0.0:14540, udpout://HOST:PORT, tcp://HOST:PORT, tcpin://HOST:PORT, "
    "serial:///dev/ttyACM0:57600"
)


class EndpointError(ValueError):
    """A connection string that cannot be understood; the message lists the accepted forms."""


class Transport(str, Enum):
    UDP_IN = "udpin"  # we listen, the autopilot sends to us (PX4 SITL's offboard port 14540)
    UDP_OUT = "udpout"  # we send first to a listening autopilot
    TCP_OUT = "tcp"  # we connect to a TCP server (ArduPilot SITL 5760)
    TCP_IN = "tcpin"  # we are the TCP server
    SERIAL = "serial"


@dataclass(frozen=True, slots=True)
class Endpoint:
    transport: Transport
    host: str = ""
    port: int = 0
    device_path: str = ""  # serial only
    baud: int = 0  # serial only
    text: str = ""  # as the user typed it

    @property
    def device(self) -> str:
        """The string `pymavlink.mavutil.mavlink_connection` opens (serial: the device path; the
        baud rate is passed separately)."""
        if self.transport is Transport.SERIAL:
            return self.device_path
        return f"{self.transport.value}:{self.host}:{self.port}"

    def __str__(self) -> str:
        if self.transport is Transport.SERIAL:
            return f"serial:{self.device_path}:{self.baud}"
        return self.device


_HOST = r"(?P<host>[A-Za-z0-9_.\-]*|\[[0-9A-Fa-f:]+\])"
_PORT = r"(?P<port>\d{1,5})"


def _port(text: str, value: str, lowest: int = 1) -> int:
    """A port number: 1..65535 (0, a free port the OS picks, only where a socket is bound and
    lowest = 0; never where it is the address of a peer)."""
    port = int(value)
    if not lowest <= port <= 65535:
        raise EndpointError(f"{text!r}: port {port} is not in {lowest}..65535")
    return port


def parse_host_port(text: str, destination: bool = True) -> tuple[str, int]:
    """HOST:PORT (an IPv4 address or a name) of a plain socket (the simulated vehicle's
    --udp-bind, --udp-target, --tcp, --gcs-bind): a destination's port is 1..65535, a bound one
    may be 0 (a free port). EndpointError otherwise, before any socket is opened."""
    m = re.fullmatch(_HOST + ":" + r"(?P<port>\d+)", text.strip())
    if not m or not m.group("host"):
        raise EndpointError(f"expected HOST:PORT, got {text!r}")
    host = m.group("host")
    if host.startswith("["):
        raise EndpointError(f"{text!r}: IPv6 address {host} not supported: use an IPv4 address or a host name")
    digits = m.group("port")
    if len(digits) > 5:
        raise EndpointError(f"{text!r}: port {digits} is not in {0 if not destination else 1}..65535")
    return host, _port(text, digits, lowest=1 if destination else 0)


def _host_port(text: str, rest: str, default_host: str | None) -> tuple[str, int]:
    m = re.fullmatch(_HOST + ":" + _PORT, rest)
    if not m:
        raise EndpointError(f"{text!r}: expected HOST:PORT after the scheme (accepted: {FORMS})")
    host = m.group("host")
    if host.startswith("["):
        raise EndpointError(
            f"{text!r}: IPv6 address {host} not supported (pymavlink's UDP and TCP links are IPv4): use an IPv4 "
            "address or a host name"
        )
    if not host:
        if default_host is None:
            raise EndpointError(f"{text!r}: a host is needed (accepted: {FORMS})")
        host = default_host
    return host, _port(text, m.group("port"))


def _serial(text: str, rest: str) -> Endpoint:
    # DEVICE[:BAUD]; the device itself may contain no colon (POSIX paths, COMn)
    m = re.fullmatch(r"(?P<dev>[^:]+)(?::(?P<baud>\d+))?", rest)
    if not m or not m.group("dev"):
        raise EndpointError(f"{text!r}: expected serial:DEVICE[:BAUD] (accepted: {FORMS})")
    baud = int(m.group("baud")) if m.group("baud") else DEFAULT_SERIAL_BAUD
    if baud <= 0:
        raise EndpointError(f"{text!r}: baud rate must be positive")
    return Endpoint(Transport.SERIAL, device_path=m.group("dev"), baud=baud, text=text)


# scheme: (transport, the host when none is given; None: a host is needed)
_ANY_HOST = "0.0.0.0"
_NETWORK_SCHEMES: dict[str, tuple[Transport, str | None]] = {
    "udp": (Transport.UDP_IN, _ANY_HOST),
    "udpin": (Transport.UDP_IN, _ANY_HOST),
    "udpout": (Transport.UDP_OUT, None),
    "tcp": (Transport.TCP_OUT, None),
    "tcpin": (Transport.TCP_IN, _ANY_HOST),
}
_MAVSDK_NETWORK_SCHEMES = {**_NETWORK_SCHEMES, "tcpout": (Transport.TCP_OUT, None)}


def _network(text: str, rest: str, transport: Transport, default_host: str | None) -> Endpoint:
    host, port = _host_port(text, rest, default_host)
    return Endpoint(transport, host, port, text=text)


def parse_endpoint(text: str) -> Endpoint:
    """Parse a pymavlink- or MAVSDK-style connection string (see the module docstring)."""
    s = text.strip()
    if not s:
        raise EndpointError(f"empty connection string (accepted: {FORMS})")
    if "://" in s:  # MAVSDK
        scheme, rest = s.split("://", 1)
        scheme = scheme.lower()
        if scheme == "serial":
            return _serial(text, rest)
        if scheme not in _MAVSDK_NETWORK_SCHEMES:
            raise EndpointError(f"{text!r}: unknown scheme {scheme!r}:// (accepted: {FORMS})")
        return _network(text, rest, *_MAVSDK_NETWORK_SCHEMES[scheme])
    scheme, sep, rest = s.partition(":")  # pymavlink
    scheme = scheme.lower()
    if sep and scheme == "serial":
        return _serial(text, rest)
    if sep and scheme in _NETWORK_SCHEMES:
        return _network(text, rest, *_NETWORK_SCHEMES[scheme])
    if s.startswith("/dev/") or re.fullmatch(r"COM\d+(:\d+)?", s, re.IGNORECASE):
        return _serial(text, s)
    raise EndpointError(f"{text!r}: not a connection string (accepted: {FORMS})")


def serial_device_problem(ep: Endpoint) -> str:
    """Why a serial endpoint's device cannot be a serial port ("" when it can, or for a network
    endpoint or a Windows COM port): checked before flying, since pymavlink opens a regular file
    as if it were one and then fails on the first write."""
    if ep.transport is not Transport.SERIAL or not ep.device_path.startswith("/"):
        return ""
    try:
        mode = os.stat(ep.device_path).st_mode
    except OSError as exc:
        return f"{ep.device_path}: {exc.strerror or exc}"
    if not stat.S_ISCHR(mode):
        kind = "a directory" if stat.S_ISDIR(mode) else "a regular file" if stat.S_ISREG(mode) else "not a device"
        return f"{ep.device_path} is {kind}, not a serial device (a character device such as /dev/ttyACM0)"
    return ""
