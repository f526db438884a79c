"""What the vehicle does with each message it receives: a table of small handlers by message
type, and for COMMAND_LONG / COMMAND_INT a table of the commands the core answers itself (message
requests and intervals); every other command goes to the personality, whose Decision the vehicle
applies before the COMMAND_ACK goes out.

A handler returns True when the message is a setpoint that advances lockstep. Malformed input
never raises: a handler's exception is counted in the vehicle's counters and the message dropped.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.fence import Fence
from sim.params import ParamStore
from sim.personality import CommandContext, Decision, Personality, VehicleView
from sim.server_socket import ServerSocket
from sim.streams import Streams, can_build

# the mission protocol's messages (sim.fence: the fence type is served, the others answered empty)
MISSION_MESSAGES = (
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_ACK",
    "MISSION_CLEAR_ALL",
)


class HandlerHost(VehicleView, Protocol):
    """What the handlers need of the vehicle beyond a personality's view."""

    counters: Counter[str]
    personality: Personality
    streams: Streams
    server_socket: ServerSocket

    @property
    def compid(self) -> int: ...
    @property
    def params(self) -> ParamStore: ...
    @property
    def timesync_usec(self) -> int: ...  # the vehicle's clock now, for a TIMESYNC answer
    def apply(self, d: Decision) -> None: ...
    def ack(self, command: int, result: int, src: tuple[int, int]) -> None: ...
    def send_now(self, msg_id: int) -> bool: ...


def _param_name(param_id) -> str:
    if isinstance(param_id, (bytes, bytearray)):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).split("\x00", 1)[0]


def _msg_id_param(value: float) -> int | None:
    """A message id carried in a command's float parameter, or None when it cannot be one."""
    return int(value) if math.isfinite(value) and 0 <= value < 1 << 24 else None


class MessageHandlers:
    """The vehicle's receiving side (see module docstring)."""

    def __init__(self, v: HandlerHost):
        self.v = v
        self._by_type: dict[str, Callable[[object], bool]] = {
            "SET_ATTITUDE_TARGET": self._attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._unsupported_setpoint,
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode,
            "PARAM_REQUEST_LIST": self._param_request_list,
            "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set,
            "REQUEST_DATA_STREAM": self._request_data_stream,
            "TIMESYNC": self._timesync,
            "HEARTBEAT": lambda m: False,
            **{kind: self._mission for kind in MISSION_MESSAGES},
        }
        # the geofence and its protocol, items read back as the personality's autopilot stores them
        self.fence = Fence(v.server_socket.send, lambda: v.home, v.counters, v.personality.fence_rules.read_back)
        self._commands: dict[int, Callable[[CommandContext], None]] = {
            mav.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._request_autopilot_capabilities,
            mav.MAV_CMD_GET_HOME_POSITION: self._get_home_position,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
        }

    def handle(self, m) -> bool:
        """Act on one received message; True when it is a setpoint that advances lockstep."""
        kind = m.get_type()
        counters = self.v.counters
        counters[f"rx:{kind}"] += 1
        handler = self._by_type.get(kind)
        if handler is None:
            counters["ignored_message"] += 1
            return False
        try:
            return handler(m)
        except Exception as exc:  # a bug in a handler must not take the vehicle down
            counters["handler_error"] += 1
            counters[f"handler_error:{kind}:{type(exc).__name__}"] += 1
            return False

    def _target_ok(self, target_system: int, target_component: int | None) -> bool:
        ok = target_system in (0, self.v.sysid) and (target_component is None or target_component in (0, self.v.compid))
        if not ok:
            self.v.counters["wrong_target"] += 1
        return ok

    # ---- setpoints and modes ------------------------------------------------------------------
    def _attitude_target(self, m) -> bool:
        if not self._target_ok(m.target_system, m.target_component):
            return False
        d = self.v.personality.on_attitude_target(self.v, m)
        self.v.apply(d)
        return d.advances_lockstep

    def _position_target(self, m) -> bool:
        if not self._target_ok(m.target_system, m.target_component):
            return False
        d = self.v.personality.on_position_target(self.v, m)
        self.v.apply(d)
        return d.advances_lockstep

    def _mission(self, m) -> bool:
        if self._target_ok(m.target_system, m.target_component):
            self.fence.handle(m)
        return False

    def _unsupported_setpoint(self, m) -> bool:
        self.v.counters["unsupported_setpoint"] += 1
        return False

    def _set_mode(self, m) -> bool:
        if self._target_ok(m.target_system, None):
            v = self.v
            d = v.personality.on_set_mode_message(v, m.base_mode, m.custom_mode)
            v.apply(d)
            result = mav.MAV_RESULT_FAILED if d.result is None else d.result  # a mode request is always answered
            v.ack(v.personality.set_mode_ack_command, result, (m.get_srcSystem(), m.get_srcComponent()))
        return False

    def _request_data_stream(self, m) -> bool:
        if self._target_ok(m.target_system, m.target_component):
            self.v.apply(
                self.v.personality.on_request_data_stream(self.v, m.req_stream_id, m.req_message_rate, m.start_stop)
            )
        return False

    def _timesync(self, m) -> bool:
        if m.tc1 == 0:
            self.v.server_socket.send(mav.MAVLink_timesync_message(self.v.timesync_usec * 1000, m.ts1))
        return False

    # ---- parameters -----------------------------------------------------------------------------
    def _param_request_list(self, m) -> bool:
        if self._target_ok(m.target_system, m.target_component):
            for name in self.v.params.names():
                self._send_param(name)
        return False

    def _param_request_read(self, m) -> bool:
        if self._target_ok(m.target_system, m.target_component):
            params = self.v.params
            name = params.name_at(m.param_index) if m.param_index >= 0 else _param_name(m.param_id)
            if name is None or name not in params:
                self.v.counters["param_unknown"] += 1
            else:
                self._send_param(name)
        return False

    def _param_set(self, m) -> bool:
        if not self._target_ok(m.target_system, m.target_component):
            return False
        name, params = _param_name(m.param_id), self.v.params
        if name not in params:
            self.v.counters["param_unknown"] += 1
            return False
        if params.set_from_wire(name, m.param_value, m.param_type):
            self._send_param(name)  # the value now stored, as the autopilot echoes it
        else:
            self.v.counters["param_set_dropped"] += 1  # as the autopilot drops it: no answer
        return False

    def _send_param(self, name: str) -> None:
        p = self.v.params
        msg = mav.MAVLink_param_value_message(
            name.encode(), p.wire_value(name), p.spec(name).param_type, len(p), p.index_of(name)
        )
        self.v.server_socket.send(msg)

    # ---- commands -------------------------------------------------------------------------------
    def _command_long(self, m) -> bool:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return self._command(m, params)

    def _command_int(self, m) -> bool:
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        return self._command(m, params)

    def _command(self, m, params) -> bool:
        if not self._target_ok(m.target_system, m.target_component):
            return False
        c = CommandContext(m.command, params, m.get_srcSystem(), m.get_srcComponent())
        src = (c.source_system, c.source_component)
        own = self._commands.get(c.command)
        if own is not None:
            own(c)
            return False
        v = self.v
        d = v.personality.on_command(v, c)
        v.apply(d)
        result = d.result
        if result is None:
            v.counters["command_unsupported"] += 1
            result = mav.MAV_RESULT_UNSUPPORTED
        v.ack(c.command, result, src)
        return False

    def _ack(self, c: CommandContext, result: int) -> None:
        self.v.ack(c.command, result, (c.source_system, c.source_component))

    def _request_message(self, c: CommandContext) -> None:
        msg_id = _msg_id_param(c.params[0])
        offered = self.v.personality.truth_messages
        buildable = msg_id is not None and (
            msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION or can_build(msg_id, offered)
        )
        self._ack(c, mav.MAV_RESULT_ACCEPTED if buildable else mav.MAV_RESULT_DENIED)
        if buildable and msg_id is not None:
            self.v.send_now(msg_id)

    def _request_autopilot_capabilities(self, c: CommandContext) -> None:
        self._ack(c, mav.MAV_RESULT_ACCEPTED)
        self.v.send_now(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)

    def _get_home_position(self, c: CommandContext) -> None:
        self._ack(c, mav.MAV_RESULT_ACCEPTED)
        self.v.send_now(mav.MAVLINK_MSG_ID_HOME_POSITION)

    def _set_message_interval(self, c: CommandContext) -> None:
        p = c.params
        offered = self.v.personality.truth_messages
        ok = math.isfinite(p[0]) and math.isfinite(p[1]) and can_build(int(p[0]), offered) and p[1] >= -1
        if ok:
            self.v.streams.set_interval_us(int(p[0]), int(p[1]), self.v.time_usec)
        self._ack(c, mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_DENIED)

    def _get_message_interval(self, c: CommandContext) -> None:
        mid = _msg_id_param(c.params[0])
        if mid is None:
            self._ack(c, mav.MAV_RESULT_DENIED)
            return
        interval = self.v.streams.interval_us(mid) if can_build(mid, self.v.personality.truth_messages) else 0
        self._ack(c, mav.MAV_RESULT_ACCEPTED)
        self.v.server_socket.send(mav.MAVLink_message_interval_message(mid, interval))
