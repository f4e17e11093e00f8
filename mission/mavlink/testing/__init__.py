"""Test peers of the MAVLink transport, for tests and the bench only (never imported by the rest)."""
