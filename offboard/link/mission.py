"""The MAVLink mission protocol for one mission type (the runner uses MAV_MISSION_TYPE_FENCE): download,
upload and clear, as a ground station runs it (mavlink.io "Mission Protocol"), each step resent
after a silence and given up after a few attempts.

    download  MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT
              for each item; MISSION_ACK(ACCEPTED) to end it
    upload    MISSION_COUNT(n) -> the vehicle asks MISSION_REQUEST_INT(seq) (or the older
              MISSION_REQUEST) for each item and ends with MISSION_ACK: ACCEPTED, or its error
    clear     MISSION_CLEAR_ALL -> MISSION_ACK

Every message carries the mission_type, and messages of another type are not ours. These are
blocking calls for the set-up and hand-over phases, when no setpoint is streamed (`Link.wait_for`
polls the link meanwhile). A refusal or silence raises MissionError with the vehicle's
MAV_MISSION_RESULT name, one line.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.link import Link

RETRY_S = 1.0  # resend a step after this much silence
MAX_ATTEMPTS = 4
_TYPES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")


class MissionError(Exception):
    """A transfer the vehicle refused or never finished (the message is one line)."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT as sent and received (x, y: lat / lon in 1e-7 deg for global frames)."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0


def result_name(result: int) -> str:
    entry = mav.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT {result}"


class MissionClient:
    """The mission protocol for `mission_type` over `link` (see the module docstring)."""

    def __init__(self, link: Link, mission_type: int, retry_s: float = RETRY_S, max_attempts: int = MAX_ATTEMPTS):
        self.link = link
        self.mission_type = mission_type
        self.retry_s = retry_s
        self.max_attempts = max_attempts
        self.name = mav.enums["MAV_MISSION_TYPE"][mission_type].name
        self._inbox: deque[Any] = deque(maxlen=256)
        link.connection.subscribe(self._on_message, *_TYPES)

    def _on_message(self, msg: Any, _rx_s: float) -> None:
        if getattr(msg, "mission_type", 0) == self.mission_type:
            self._inbox.append(msg)

    def _send(self, encode: str, *args: Any) -> None:
        c = self.link.connection
        c.send(getattr(c.mav, encode + "_encode")(c.target_system, c.target_component, *args))

    def _take(self, want: Any) -> Any | None:
        """The first message in the inbox that `want(msg)` accepts (dropping those before it)."""
        while self._inbox:
            msg = self._inbox.popleft()
            if want(msg):
                return msg
        return None

    def _exchange(self, send: Any, want: Any, what: str) -> Any:
        """send() until a message `want` accepts arrives; an error MISSION_ACK raises."""
        found: list[Any] = []

        def arrived() -> bool:
            msg = self._take(
                lambda m: want(m) or (m.get_type() == "MISSION_ACK" and m.type != mav.MAV_MISSION_ACCEPTED)
            )
            if msg is not None:
                found.append(msg)
            return bool(found)

        for _ in range(self.max_attempts):
            send()
            if self.link.wait_for(arrived, self.retry_s):
                msg = found[0]
                if msg.get_type() == "MISSION_ACK" and not want(msg):
                    raise MissionError(f"{self.name} {what}: the vehicle answered {result_name(msg.type)}")
                return msg
        raise MissionError(f"{self.name} {what}: no answer after {self.max_attempts} attempts")

    def download(self) -> list[MissionItem]:
        """The vehicle's items of this mission type, in order."""
        self._inbox.clear()
        count = self._exchange(
            lambda: self._send("mission_request_list", self.mission_type),
            lambda m: m.get_type() == "MISSION_COUNT",
            "download",
        ).count
        items = []
        for seq in range(count):
            m = self._exchange(
                lambda seq=seq: self._send("mission_request_int", seq, self.mission_type),
                lambda m, seq=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq,
                f"download of item {seq}",
            )
            items.append(MissionItem(m.command, m.frame, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z))
        self._send("mission_ack", mav.MAV_MISSION_ACCEPTED, self.mission_type)
        return items

    def upload(self, items: list[MissionItem]) -> None:
        """Replace the vehicle's items of this mission type; returns once it ACCEPTED them."""
        self._inbox.clear()
        n = len(items)

        def want(m: Any) -> bool:
            kind = m.get_type()
            return kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") or (
                kind == "MISSION_ACK" and m.type == mav.MAV_MISSION_ACCEPTED
            )

        msg = self._exchange(lambda: self._send("mission_count", n, self.mission_type), want, "upload")
        while msg.get_type() != "MISSION_ACK":
            seq = msg.seq
            if not 0 <= seq < n:
                raise MissionError(f"{self.name} upload: the vehicle asked for item {seq} of {n}")
            msg = self._exchange(lambda seq=seq: self._send_item(seq, items[seq]), want, f"upload of item {seq}")
        if msg.type != mav.MAV_MISSION_ACCEPTED:  # pragma: no cover - _exchange raises first
            raise MissionError(f"{self.name} upload: the vehicle answered {result_name(msg.type)}")

    def _send_item(self, seq: int, it: MissionItem) -> None:
        self._send(
            "mission_item_int",
            seq,
            it.frame,
            it.command,
            0,  # current
            1,  # autocontinue
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            it.x,
            it.y,
            it.z,
            self.mission_type,
        )

    def clear(self) -> None:
        """Remove every item of this mission type (MISSION_CLEAR_ALL, acknowledged)."""
        self._inbox.clear()
        self._exchange(
            lambda: self._send("mission_clear_all", self.mission_type),
            lambda m: m.get_type() == "MISSION_ACK" and m.type == mav.MAV_MISSION_ACCEPTED,
            "clear",
        )
