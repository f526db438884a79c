"""The MAVLink side, a file per concept: `endpoint` (connection strings), `connection` (the
transport), `commands` (COMMAND_LONG with ACK and retry), `params` (parameters), `telemetry` (state
snapshots), `link` (the four composed), `autopilot` (PX4 / ArduPilot differences), `modes`,
`setpoint` (SET_ATTITUDE_TARGET), `mav` (pymavlink) and `mavlink_extras` (what pymavlink lacks)."""
