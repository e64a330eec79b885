"""onboard.control."""
