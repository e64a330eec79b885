"""onboard.drivers."""
