"""The MAVLink transport: a mission (fence, rally) to the autopilot and back, read back and compared."""
