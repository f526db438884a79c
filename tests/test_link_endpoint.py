"""Connection strings in pymavlink's and MAVSDK's spellings, and the errors for everything else."""

import pytest

from offboard.link.endpoint import DEFAULT_SERIAL_BAUD, EndpointError, Transport, parse_endpoint

CASES = [
    # pymavlink
    ("udpin:0.0.0.0:14540", Transport.UDP_IN, "0.0.0.0", 14540, "udpin:0.0.0.0:14540"),
    ("udp:127.0.0.1:14540", Transport.UDP_IN, "127.0.0.1", 14540, "udpin:127.0.0.1:14540"),
    ("udpout:10.0.0.2:14580", Transport.UDP_OUT, "10.0.0.2", 14580, "udpout:10.0.0.2:14580"),
    ("tcp:127.0.0.1:5760", Transport.TCP_OUT, "127.0.0.1", 5760, "tcp:127.0.0.1:5760"),
    ("tcp:localhost:5762", Transport.TCP_OUT, "localhost", 5762, "tcp:localhost:5762"),
    ("tcpin:0.0.0.0:5760", Transport.TCP_IN, "0.0.0.0", 5760, "tcpin:0.0.0.0:5760"),
    # MAVSDK
    ("udp://:14540", Transport.UDP_IN, "0.0.0.0", 14540, "udpin:0.0.0.0:14540"),
    ("udp://0.0.0.0:14540", Transport.UDP_IN, "0.0.0.0", 14540, "udpin:0.0.0.0:14540"),
    ("udpin://0.0.0.0:14540", Transport.UDP_IN, "0.0.0.0", 14540, "udpin:0.0.0.0:14540"),
    ("udpin://:14550", Transport.UDP_IN, "0.0.0.0", 14550, "udpin:0.0.0.0:14550"),
    ("udpout://192.168.1.5:14580", Transport.UDP_OUT, "192.168.1.5", 14580, "udpout:192.168.1.5:14580"),
    ("tcp://127.0.0.1:5760", Transport.TCP_OUT, "127.0.0.1", 5760, "tcp:127.0.0.1:5760"),
    ("tcpout://sitl.local:5760", Transport.TCP_OUT, "sitl.local", 5760, "tcp:sitl.local:5760"),
    ("tcpin://:5760", Transport.TCP_IN, "0.0.0.0", 5760, "tcpin:0.0.0.0:5760"),
    ("  udp://:14540  ", Transport.UDP_IN, "0.0.0.0", 14540, "udpin:0.0.0.0:14540"),
]


@pytest.mark.parametrize("text, transport, host, port, device", CASES)
def test_network_forms(text, transport, host, port, device):
    ep = parse_endpoint(text)
    assert (ep.transport, ep.host, ep.port, ep.device) == (transport, host, port, device)
    assert ep.text == text


@pytest.mark.parametrize(
    "text, path, baud",
    [
        ("serial:/dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
        ("serial:///dev/ttyACM0:57600", "/dev/ttyACM0", 57600),
        ("serial:///dev/ttyUSB1", "/dev/ttyUSB1", DEFAULT_SERIAL_BAUD),
        ("/dev/ttyAMA0:115200", "/dev/ttyAMA0", 115200),
        ("/dev/serial/by-id/usb-Holybro_Pixhawk6C", "/dev/serial/by-id/usb-Holybro_Pixhawk6C", DEFAULT_SERIAL_BAUD),
        ("serial://COM3:57600", "COM3", 57600),
        ("COM4", "COM4", DEFAULT_SERIAL_BAUD),
    ],
)
def test_serial_forms(text, path, baud):
    ep = parse_endpoint(text)
    assert ep.transport is Transport.SERIAL
    assert (ep.device_path, ep.baud, ep.device) == (path, baud, path)
    assert str(ep) == f"serial:{path}:{baud}"


@pytest.mark.parametrize(
    "text, words",
    [
        ("", "empty"),
        ("14540", "not a connection string"),
        ("udp:14540", "HOST:PORT"),
        ("udpin:0.0.0.0:port", "HOST:PORT"),
        ("udpin:0.0.0.0:70000", "port 70000"),
        ("udpin:0.0.0.0:0", "port 0"),
        ("tcp::5760", "host is needed"),
        ("udpout://:14580", "host is needed"),
        ("tcp://127.0.0.1", "HOST:PORT"),
        ("http://127.0.0.1:80", "unknown scheme"),
        ("serial:", "serial:DEVICE"),
        ("localhost:5760", "not a connection string"),
    ],
)
def test_rejected_with_the_accepted_forms(text, words):
    with pytest.raises(EndpointError) as err:
        parse_endpoint(text)
    msg = str(err.value)
    assert words in msg
    assert "\n" not in msg


def test_error_lists_both_spellings():
    with pytest.raises(EndpointError) as err:
        parse_endpoint("nonsense")
    assert "udpin:0.0.0.0:14540" in str(err.value) and "udp://:14540" in str(err.value)


@pytest.mark.parametrize(
    "text",
    ["udpin://[::1]:14540", "udp://[::1]:14540", "udpout://[fe80::1]:14550", "tcp:[::1]:5760", "tcpin:[::]:5760"],
)
def test_ipv6_is_refused_in_the_parser_with_the_reason(text):
    with pytest.raises(EndpointError) as err:
        parse_endpoint(text)
    message = str(err.value)
    assert "IPv6" in message and "IPv4" in message and "\n" not in message
