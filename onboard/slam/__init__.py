"""onboard.slam."""
