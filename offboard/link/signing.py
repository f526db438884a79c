"""MAVLink 2 signature checks in the order that keeps a forger out of the replay state.

A signed frame carries (link id, 48-bit timestamp in 10 us units, 6-byte signature); the signature
is the first 6 bytes of SHA-256(secret key + the frame up to the signature). The receiver keeps, per
(link id, system, component) stream, the newest timestamp it accepted, and refuses a frame not
newer than that as a replay.

pymavlink's `MAVLink.check_signature` (2.4.x) stores a frame's timestamp as its stream's newest
*before* it compares the signature. A peer without the key can then send one frame with the
vehicle's (link id, system, component) and a timestamp near 2^48: the signature is wrong and the
frame is refused, but from then on every genuine frame of that stream is refused as a replay and
the link goes deaf. `verify_signature_first` wraps a codec's check so that a frame's signature is
verified first and only a frame that carries a valid one reaches pymavlink's own timestamp rules
(newer than its stream's last; a new stream at most a minute behind our own timestamp), which are
then the only place its timestamp can be recorded. The cost is a second SHA-256 of each accepted
frame (a microsecond or two).
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

SIGNATURE_LEN = 6  # bytes of the signature at the end of a signed frame (after link id and timestamp)


def signature_valid(secret_key: bytes, msgbuf: bytes | bytearray) -> bool:
    """The signed frame `msgbuf` (whole, with its 13-byte signature block) carries the signature of
    `secret_key` (compared in constant time)."""
    if len(msgbuf) <= mav.MAVLINK_SIGNATURE_BLOCK_LEN:
        return False
    h = hashlib.sha256(secret_key)
    h.update(bytes(msgbuf[:-SIGNATURE_LEN]))
    return hmac.compare_digest(h.digest()[:SIGNATURE_LEN], bytes(msgbuf[-SIGNATURE_LEN:]))


def frame_timestamp(msgbuf: bytes | bytearray) -> int:
    """The signing timestamp of a signed frame (10 us units since 2015-01-01)."""
    return int.from_bytes(bytes(msgbuf[-12:-6]), "little")


OnFrame = Callable[[bytes | bytearray], None]


def verify_signature_first(codec: Any, on_forged: OnFrame | None = None, on_refused: OnFrame | None = None) -> None:
    """Make `codec` (a pymavlink MAVLink object with a signing key) verify each signed frame's
    signature before its timestamp is looked at: a frame with a wrong signature is refused without
    touching `codec.signing.stream_timestamps` or `codec.signing.timestamp` (and `on_forged(frame)`
    is called); a frame with a valid one goes through the check the codec had (pymavlink's, or one
    wrapped before), and `on_refused(frame)` is called when that refuses it (by its timestamp: a
    replay). pymavlink calls `self.check_signature`, so an instance attribute overrides it."""
    check = codec.check_signature

    def checked(msgbuf, src_system: int, src_component: int) -> bool:
        key = codec.signing.secret_key
        if key is None or not signature_valid(key, msgbuf):
            if on_forged is not None:
                on_forged(msgbuf)
            return False
        ok = bool(check(msgbuf, src_system, src_component))
        if not ok and on_refused is not None:
            on_refused(msgbuf)
        return ok

    codec.check_signature = checked
