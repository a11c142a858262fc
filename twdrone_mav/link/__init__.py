"""The MAVLink side of the companion: transport, telemetry, commands, parameters, autopilot dialects."""
