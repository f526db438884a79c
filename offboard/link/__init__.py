"""The MAVLink side: connection strings, mode numbers, telemetry into state, setpoint encoding."""
