"""onboard.planning."""
