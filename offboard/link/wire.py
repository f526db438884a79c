"""MAVLink 2 frames in and out as pymavlink makes them, with less Python per frame (the lockstep
loop's cost is mostly per-message overhead on both ends).

`parse_datagram(codec, data)` returns what feeding `data` to `codec.parse_char` (then
`parse_char(b"")` until None) returns, message for message and attribute for attribute, with the
codec's counters and callback as pymavlink leaves them. It decodes the common case itself (an
empty parse buffer, whole unsigned MAVLink 2 frames of known ids with a good CRC, no signing on the
codec) from a per-message-type plan of the payload's fields computed once; anything else (a
partial frame, MAVLink 1, a signature, a bad CRC or prefix, an unknown id) from that frame on goes
through pymavlink's own parser. tests/hostile/test_wire.py holds it to pymavlink on every message
type of the dialect.

`pack(msg, codec)` returns `msg.pack(codec)` (the same bytes; the same `_header`, `_payload`,
`_msgbuf`, `_crc` left on the message) for an unsigned MAVLink 2 codec, and is `msg.pack` itself
otherwise; `send(codec, msg)` is `codec.send(msg)` built on it; `send_args(codec, cls, args)` is
`send(codec, cls(*args))` without making the message (the vehicle's telemetry streams).
"""

from __future__ import annotations

import struct
import sys
from typing import Any

_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MARKER_V2 = 0xFD
_HEADER_LEN_V2 = 10

# per message class: (field plan or None when the message has no arrays, whether it has strings)
_PLANS: dict[type, tuple[Any, bool]] = {}


def _dialect(codec) -> Any:
    return sys.modules[type(codec).__module__]


def _plan(msgtype) -> tuple[Any, bool]:
    """The order decode() puts the unpacked fields in: for a message without arrays the index of
    each field; with arrays (start, length) of each."""
    plan = _PLANS.get(msgtype)
    if plan is None:
        order_map, len_map = msgtype.orders, msgtype.lengths
        strings = "s" in msgtype.unpacker.format
        if sum(len_map) == len(len_map):
            plan = (None, strings)
        else:
            plan = (tuple((sum(len_map[:o]), len_map[o]) for o in order_map), strings)
        _PLANS[msgtype] = plan
    return plan


def parse_datagram(codec, data: bytes) -> list:
    """Every message of one received datagram, as codec.parse_char would return them (see the
    module docstring)."""
    out: list = []
    mav = _dialect(codec)
    if codec.buf_len() != 0 or codec.signing.secret_key is not None or mav.MAVLINK_IGNORE_CRC or mav.mcrf4xx is None:
        return _pymavlink(codec, data, out)
    callback = codec.callback if codec.callback_args is not None and codec.callback_kwargs is not None else None
    n, i = len(data), 0
    while i < n:
        m, end = _frame(mav, data, i, n)
        if m is None:
            break
        codec.total_packets_received += 1
        if callback is not None:
            callback(m, *codec.callback_args, **codec.callback_kwargs)
        out.append(m)
        i = end
    codec.total_bytes_received += i
    if out:  # where pymavlink's parser leaves its state after a whole MAVLink 2 frame
        codec.expected_length = _HEADER_LEN_V2 + 2
        codec.have_prefix_error = False
    if i < n:  # the rest through pymavlink's parser, from the first frame not decoded here
        return _pymavlink(codec, data[i:], out)
    return out


def _frame(mav, data: bytes, i: int, n: int) -> tuple[Any, int]:
    """(the message of the whole unsigned MAVLink 2 frame with a good CRC at data[i:], where it
    ends), or (None, i) for anything else (pymavlink's to parse)."""
    if data[i] != _MARKER_V2 or i + 12 > n:
        return None, i
    mlen, incompat = data[i + 1], data[i + 2]
    end = i + _HEADER_LEN_V2 + mlen + 2
    if incompat != 0 or end > n:
        return None, i
    msgbuf = bytearray(data[i:end])
    _magic, _mlen, _inc, compat, seq, src_system, src_component, id_low, id_high = _V2_HEADER.unpack_from(msgbuf)
    msg_id = id_low | (id_high << 16)
    msgtype = mav.mavlink_map.get(msg_id)
    if msgtype is None:
        return None, i
    crc = _CRC.unpack_from(msgbuf, end - i - 2)[0]
    if mav.mcrf4xx(bytes(msgbuf[1:-2]) + bytes((msgtype.crc_extra,)), 0xFFFF) != crc:
        return None, i
    unpacker = msgtype.unpacker
    csize = unpacker.size
    payload = msgbuf[_HEADER_LEN_V2:-2]
    if len(payload) < csize:
        payload.extend(bytes(csize - len(payload)))  # MAVLink 2 truncates trailing zeros
    t = unpacker.unpack(payload[:csize])
    plan, strings = _plan(msgtype)
    if plan is None:
        tlist = [t[o] for o in msgtype.orders]
    else:
        tlist = [t[tip] if length == 1 or isinstance(t[tip], bytes) else list(t[tip : tip + length])
                 for tip, length in plan]  # fmt: skip
    if strings:
        tlist = [e.rstrip(b"\x00") if isinstance(e, bytes) else e for e in tlist]
    m = msgtype(*tlist)
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:-2]
    m._crc = crc
    m._header = mav.MAVLink_header(msg_id, 0, compat, mlen, seq, src_system, src_component)
    return m, end


def _pymavlink(codec, data: bytes, out: list) -> list:
    m = codec.parse_char(data)
    while m is not None:
        out.append(m)
        m = codec.parse_char(b"")
    return out


def pack(msg, codec) -> bytes:
    """msg.pack(codec) (see the module docstring)."""
    if codec.signing.sign_outgoing:
        return msg.pack(codec)
    mav = _dialect(codec)
    if mav.mcrf4xx is None or float(mav.WIRE_PROTOCOL_VERSION) != 2.0:
        return msg.pack(codec)
    box = _Capture(codec)
    msg._pack = box  # the class's pack() builds the payload and hands it to _pack: to us, this once
    try:
        msg.pack(codec)
    finally:
        del msg._pack
    return box.frame(msg, mav)


class _Capture:
    """What MAVLink_message._pack does for an unsigned MAVLink 2 frame."""

    __slots__ = ("codec", "crc_extra", "payload")

    def __init__(self, codec):
        self.codec = codec
        self.payload = b""
        self.crc_extra = 0

    def __call__(self, mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
        self.crc_extra, self.payload = crc_extra, payload  # (pack() is called without force_mavlink1)
        return b""

    def frame(self, msg, mav) -> bytes:
        codec = self.codec
        msg_id = msg._header.msgId
        frame, stripped, crc = _frame_bytes(mav, codec, msg_id, self.crc_extra, self.payload)
        msg._payload = stripped
        msg._header = mav.MAVLink_header(msg_id, 0, 0, len(stripped), codec.seq, codec.srcSystem, codec.srcComponent)
        msg._crc = crc
        msg._msgbuf = bytearray(frame)
        return frame


def _frame_bytes(mav, codec, msg_id: int, crc_extra: int, payload: bytes) -> tuple[bytes, bytes, int]:
    """(the unsigned MAVLink 2 frame, its payload with the trailing zeros MAVLink 2 drops dropped
    (one byte kept), its CRC) with the codec's next sequence number and ids."""
    stripped = payload.rstrip(b"\x00") or payload[:1]
    body = _V2_HEADER.pack(_MARKER_V2, len(stripped), 0, 0, codec.seq, codec.srcSystem, codec.srcComponent,
                           msg_id & 0xFFFF, msg_id >> 16) + stripped  # fmt: skip
    crc = mav.mcrf4xx(body[1:] + _EXTRA[crc_extra], 0xFFFF)
    return body + _CRC.pack(crc), stripped, crc


_EXTRA = tuple(bytes((b,)) for b in range(256))
# per message class: (index in the constructor's arguments, array length or 0) of each field in
# the wire's order; None for a class with char fields (its constructor converts them)
_ARG_PLANS: dict[type, tuple[tuple[int, int], ...] | None] = {}


def _arg_plan(cls) -> tuple[tuple[int, int], ...] | None:
    if cls not in _ARG_PLANS:
        plan = None
        if "char" not in cls.fieldtypes:
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            index = {name: i for i, name in enumerate(cls.fieldnames)}
            plan = tuple((index[name], lengths[name]) for name in cls.ordered_fieldnames)
        _ARG_PLANS[cls] = plan
    return _ARG_PLANS[cls]


def send_args(codec, cls, args: tuple) -> None:
    """send(codec, cls(*args)) without making the message: the same bytes, sequence numbers and
    counters (a signing codec, a send callback, a class with char fields, or arguments left to
    their defaults (MAVLink 2 extensions): through the message)."""
    plan = _arg_plan(cls)
    mav = _dialect(codec)
    through_message = (
        plan is None
        or len(args) != len(cls.fieldnames)  # an argument left to its default: the constructor's
        or codec.signing.sign_outgoing
        or codec.send_callback is not None
        or mav.mcrf4xx is None
        or mav.WIRE_PROTOCOL_VERSION != "2.0"
    )
    if through_message or plan is None:  # (plan: for the type checker)
        send(codec, cls(*args))
        return
    values: list = []
    for i, n in plan:
        if n:
            values += args[i][:n]  # (the class's pack reads the array's first n items)
        else:
            values.append(args[i])
    buf = _frame_bytes(mav, codec, cls.id, cls.crc_extra, cls.unpacker.pack(*values))[0]
    codec.file.write(buf)
    codec.seq = (codec.seq + 1) % 256
    codec.total_packets_sent += 1
    codec.total_bytes_sent += len(buf)


def send(codec, msg) -> None:
    """codec.send(msg) with `pack` (the same bytes, sequence numbers and counters)."""
    buf = pack(msg, codec)
    codec.file.write(buf)
    codec.seq = (codec.seq + 1) % 256
    codec.total_packets_sent += 1
    codec.total_bytes_sent += len(buf)
    cb = codec.send_callback
    if cb is not None and codec.send_callback_args is not None and codec.send_callback_kwargs is not None:
        cb(msg, *codec.send_callback_args, **codec.send_callback_kwargs)
