"""offboard/link/wire.py against pymavlink: every message type of the dialect, with random field
values (NaN and infinities in floats, empty and full strings and arrays, zeros that MAVLink 2
truncates), packed to the same bytes with the same state left on the message, and parsed from
datagrams of several frames (also with garbage, a truncated frame, an unknown id, a bad CRC and a
signed frame among them) to the same messages, attribute for attribute, with the codec's counters
and parse state as pymavlink leaves them."""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.link import wire
from offboard.link.mav import mavlink

mav = mavlink()
TYPES = sorted(mav.mavlink_map.values(), key=lambda c: c.id)
_INT_RANGES = {
    "int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}  # fmt: skip
_FLOATS = (0.0, -0.0, 1.5, -2.25e-3, math.nan, math.inf, -math.inf, 3.4e38)


def _value(rng: random.Random, ftype: str, zeros: bool):
    if zeros and rng.random() < 0.5:
        return 0.0 if ftype in ("float", "double") else 0
    if ftype in ("float", "double"):
        v = rng.choice(_FLOATS) if rng.random() < 0.3 else rng.uniform(-1e3, 1e3)
        return v if ftype == "double" else struct.unpack("<f", struct.pack("<f", v))[0]
    lo, hi = _INT_RANGES[ftype]
    return rng.choice((lo, hi, 0, rng.randint(lo, hi)))


def _message(cls, rng: random.Random, zeros: bool):
    return cls(*_args(cls, rng, zeros))


def _args(cls, rng: random.Random, zeros: bool) -> list:
    args: list = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # (in the wire's order)
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if ftype == "char":
            k = rng.choice((0, 1, max(1, n) if n else 1, rng.randint(0, max(1, n))))
            args.append(bytes(rng.choice(b"abcXYZ019_") for _ in range(k)))
        elif n:
            args.append([_value(rng, ftype, zeros) for _ in range(n)])
        else:
            args.append(_value(rng, ftype, zeros))
    return args


def _codec(sysid=1, compid=1):
    c = mav.MAVLink(None, sysid, compid)
    c.robust_parsing = True
    return c


def _state(msg) -> tuple:
    """What a message holds (floats by their bits: NaN == NaN here)."""
    h = msg.get_header()

    def norm(v):
        if isinstance(v, float):
            return struct.pack("<d", v)
        if isinstance(v, list):
            return tuple(norm(x) for x in v)
        return v

    fields = tuple((f, norm(getattr(msg, f))) for f in msg.get_fieldnames())
    return (type(msg), msg.get_type(), fields, bytes(msg.get_msgbuf()), bytes(msg.get_payload() or b""),
            msg.get_crc(), msg.get_signed(), (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq,
            h.srcSystem, h.srcComponent), type(msg.get_msgbuf()), type(msg.get_payload()))  # fmt: skip


_COUNTERS = ("seq", "total_packets_sent", "total_bytes_sent", "total_packets_received", "total_bytes_received",
             "total_receive_errors", "expected_length", "have_prefix_error")  # fmt: skip


def _codec_state(c) -> tuple:
    return tuple(getattr(c, k) for k in _COUNTERS) + (bytes(c.buf[c.buf_index :]),)


@pytest.mark.parametrize("zeros", [False, True])
def test_every_message_type_packs_and_parses_as_pymavlink(zeros):
    rng = random.Random(19 + zeros)
    for cls in TYPES:
        for _ in range(3):
            args = _args(cls, rng, zeros)
            a, b = cls(*args), cls(*args)
            ca, cb = _codec(7, 42), _codec(7, 42)
            ca.seq = cb.seq = rng.randint(0, 255)
            ref = a.pack(ca)
            got = wire.pack(b, cb)
            assert got == ref, cls.__name__
            assert _state(b) == _state(a), cls.__name__
            pa, pb = _codec(), _codec()
            want = pa.parse_buffer(ref) or []
            have = wire.parse_datagram(pb, ref)
            assert [_state(m) for m in have] == [_state(m) for m in want], cls.__name__
            assert _codec_state(pb) == _codec_state(pa), cls.__name__


def _frames(rng: random.Random, n: int) -> list[bytes]:
    c = _codec(1, 1)
    return [_message(rng.choice(TYPES), rng, rng.random() < 0.5).pack(c) for _ in range(n)]


def _sign(c, key: bytes, timestamp: int = 1000) -> None:
    c.signing.secret_key, c.signing.sign_outgoing, c.signing.link_id, c.signing.timestamp = key, True, 0, timestamp


def _signed_frame() -> bytes:
    c = _codec(1, 1)
    _sign(c, bytes(range(32)))
    return mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(c)


_DAMAGE = ("none", "garbage", "truncated", "bad_crc", "unknown_id", "signed", "mavlink1")


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), damage=st.sampled_from(_DAMAGE), where=st.integers(0, 6))
def test_datagrams_of_several_frames_parse_as_pymavlink(seed, n, damage, where):
    rng = random.Random(seed)
    frames = _frames(rng, n)
    k = min(where, len(frames))
    if damage == "garbage":
        frames.insert(k, bytes(rng.randrange(256) for _ in range(rng.randint(1, 9))))
    elif damage == "truncated":
        frames[-1] = frames[-1][: rng.randint(1, len(frames[-1]) - 1)]
    elif damage == "bad_crc":
        f = bytearray(frames[k % len(frames)])
        f[-1] ^= 0x5A
        frames[k % len(frames)] = bytes(f)
    elif damage == "unknown_id":
        f = bytearray(frames[k % len(frames)])
        f[7:10] = (0xFE, 0xFF, 0x00)  # an id the dialect does not define
        frames[k % len(frames)] = bytes(f)
    elif damage == "signed":
        frames.insert(k, _signed_frame())
    elif damage == "mavlink1":
        c1 = _codec(1, 1)
        frames.insert(k, mav.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(c1, force_mavlink1=True))
    data = b"".join(frames)
    pa, pb = _codec(), _codec()
    want = pa.parse_buffer(data) or []
    have = wire.parse_datagram(pb, data)
    assert [_state(m) for m in have] == [_state(m) for m in want]
    assert _codec_state(pb) == _codec_state(pa)
    # and the next datagram after it (a partial frame left in the buffer is pymavlink's to finish)
    more = b"".join(_frames(rng, 2))
    want2 = pa.parse_buffer(more) or []
    have2 = wire.parse_datagram(pb, more)
    assert [_state(m) for m in have2] == [_state(m) for m in want2]
    assert _codec_state(pb) == _codec_state(pa)


def test_a_signing_codec_and_send_are_pymavlink_s():
    key = bytes(range(32))
    ca, cb = _codec(), _codec()
    for c in (ca, cb):
        _sign(c, key)
    m1, m2 = (mav.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0) for _ in range(2))
    assert wire.pack(m2, cb) == m1.pack(ca)  # signed: pymavlink's own pack
    sent_a: list[bytes] = []
    sent_b: list[bytes] = []
    ca, cb = _codec(), _codec()
    ca.file, cb.file = _File(sent_a), _File(sent_b)
    for i in range(300):  # past the sequence number's wrap
        ca.send(mav.MAVLink_timesync_message(i, 3 * i))
        wire.send(cb, mav.MAVLink_timesync_message(i, 3 * i))
    assert sent_b == sent_a
    assert _codec_state(cb) == _codec_state(ca)


class _File:
    def __init__(self, out: list):
        self.write = out.append


@pytest.mark.parametrize("zeros", [False, True])
def test_send_args_sends_what_codec_send_sends(zeros):
    """Every message type, from its constructor's arguments (those with char fields through the
    message), then a signing codec (through pymavlink's own signing)."""
    rng = random.Random(7 + zeros)
    sent_a: list[bytes] = []
    sent_b: list[bytes] = []
    ca, cb = _codec(3, 200), _codec(3, 200)
    ca.file, cb.file = _File(sent_a), _File(sent_b)
    for cls in TYPES * 2:
        args = _args(cls, rng, zeros)
        ca.send(cls(*args))
        wire.send_args(cb, cls, tuple(args))
        required = cls.__init__.__code__.co_argcount - 1 - len(cls.__init__.__defaults__ or ())
        ca.send(cls(*args[:required]))  # the extensions left to their defaults
        wire.send_args(cb, cls, tuple(args[:required]))
    assert sent_b == sent_a
    assert _codec_state(cb) == _codec_state(ca)
    key = bytes(range(32))
    for c in (ca, cb):
        _sign(c, key)
    for _ in range(3):
        ca.send(mav.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
        wire.send_args(cb, mav.MAVLink_attitude_message, (5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    assert sent_b == sent_a and ca.signing.timestamp == cb.signing.timestamp
