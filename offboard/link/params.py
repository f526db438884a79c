"""Parameters: PARAM_REQUEST_READ and PARAM_SET, each answered by a PARAM_VALUE (a set is confirmed
by its echo), resent every retry period until answered or out of attempts.

PARAM_VALUE carries the parameter's name, so answers are matched by name; a newer request for the
same name replaces the older one. Values are decoded per autopilot (PX4 packs integers bytewise
into the float field, ArduPilot casts them). Nothing blocks: the link's poll loop calls `tick(now)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.autopilot import Autopilot
from offboard.link.connection import Connection

ECHO_TOLERANCE = 1e-6  # relative and absolute: the echo of a set is the value asked for


class ParamOutcome(Enum):
    OK = "ok"  # read: the vehicle reported it; set: the echo has the value asked for
    MISMATCH = "mismatch"  # set: echoed with another value on every attempt
    TIMED_OUT = "timed out"  # no PARAM_VALUE of that name
    LINK_LOST = "link lost"
    SUPERSEDED = "superseded"  # a newer request for the same name replaced it


@dataclass(frozen=True, slots=True)
class ParamResult:
    """A finished request: the value the vehicle reported (None when it reported none) and its
    MAV_PARAM_TYPE."""

    outcome: ParamOutcome
    value: float | None = None
    param_type: int | None = None

    @property
    def ok(self) -> bool:
        return self.outcome is ParamOutcome.OK


@dataclass(eq=False)
class ParamRequest:
    """A read (want is None) or a set (want = value) waiting for its PARAM_VALUE."""

    name: str
    want: float | None = None
    param_type: int = mav.MAV_PARAM_TYPE_REAL32
    retry_s: float = 0.5
    max_attempts: int = 3
    attempts: int = 0
    last_sent_s: float = 0.0
    echo: tuple[float, int] | None = None  # the last PARAM_VALUE seen (value, type)
    result: ParamResult | None = None

    @property
    def done(self) -> bool:
        return self.result is not None


class ParamClient:
    """Reads and sets the target's parameters (see the module docstring)."""

    def __init__(self, connection: Connection):
        self.connection = connection
        self.autopilot: Autopilot | None = None  # decodes the values; None: as plain floats
        self._pending: dict[str, ParamRequest] = {}
        connection.subscribe(self._on_param_value, "PARAM_VALUE")

    def read(self, name: str) -> ParamRequest:
        return self._start(ParamRequest(name))

    def set(self, name: str, value: float, param_type: int) -> ParamRequest:
        return self._start(ParamRequest(name, want=float(value), param_type=param_type))

    def settle(self, req: ParamRequest) -> ParamResult:
        """req's result; a request still unanswered ends now (TIMED_OUT, or MISMATCH after a wrong echo)."""
        if req.result is None:
            self._finish(req, ParamOutcome.MISMATCH if req.echo is not None else ParamOutcome.TIMED_OUT)
        assert req.result is not None
        return req.result

    def end_all(self, outcome: ParamOutcome) -> None:
        for req in list(self._pending.values()):
            self._finish(req, outcome)

    def tick(self, now: float) -> None:
        if self.connection.dead:
            self.end_all(ParamOutcome.LINK_LOST)
            return
        for req in list(self._pending.values()):
            if now - req.last_sent_s < req.retry_s:
                continue
            if req.attempts < req.max_attempts:
                self._transmit(req, now)
            else:
                self.settle(req)

    def _start(self, req: ParamRequest) -> ParamRequest:
        old = self._pending.get(req.name)
        if old is not None:
            self._finish(old, ParamOutcome.SUPERSEDED)
        self._pending[req.name] = req
        self._transmit(req, self.connection.clock())
        return req

    def _finish(self, req: ParamRequest, outcome: ParamOutcome) -> None:
        value, param_type = req.echo if req.echo is not None else (None, None)
        req.result = ParamResult(outcome, value, param_type)
        if self._pending.get(req.name) is req:
            del self._pending[req.name]

    def _transmit(self, req: ParamRequest, now: float) -> None:
        c = self.connection
        pid = req.name.encode("ascii")
        if req.want is None:
            c.send(c.mav.param_request_read_encode(c.target_system, c.target_component, pid, -1))
        else:
            ap = self.autopilot
            wire = ap.encode_param(req.want, req.param_type) if ap is not None else req.want
            c.send(c.mav.param_set_encode(c.target_system, c.target_component, pid, wire, req.param_type))
        req.attempts += 1
        req.last_sent_s = now

    def _on_param_value(self, msg: Any, _rx: float) -> None:
        raw = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
        req = self._pending.get(raw.rstrip("\x00"))
        if req is None:
            return
        ap = self.autopilot
        value = ap.decode_param(msg.param_value, msg.param_type) if ap is not None else float(msg.param_value)
        req.echo = (value, msg.param_type)
        if req.want is None or math.isclose(value, req.want, rel_tol=ECHO_TOLERANCE, abs_tol=ECHO_TOLERANCE):
            self._finish(req, ParamOutcome.OK)
