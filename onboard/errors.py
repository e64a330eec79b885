"""The onboard domain errors.

::

    OnboardError                    base of everything the onboard package raises on purpose
    ├── ConfigError                 the configuration file or an override is invalid
    ├── CommandRejected             a command cannot be carried out now (named ``reason``)
    │   ├── NotOperator             the sender does not hold control
    │   ├── InvalidState            not allowed in the current mission state
    │   ├── GoalRejected            goal inside an obstacle, outside the map, unreachable
    │   ├── InvalidParameter        a parameter value is out of range
    │   └── MapQuotaExceeded        saving the map would exceed the maps folder's quota
    └── DeviceError                 a device failed (the service reports it, never crashes)

The uplink turns these into wire error codes in exactly one place (``onboard.uplink``).
"""

from __future__ import annotations


class OnboardError(Exception):
    """Base class of the onboard package's own errors."""


class ConfigError(OnboardError):
    """The configuration is invalid; the message lists every problem with its key path."""


class CommandRejected(OnboardError):
    """A command was understood but cannot be carried out; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class NotOperator(CommandRejected):
    """Only the operator that holds control may send this command."""


class InvalidState(CommandRejected):
    """The command is not allowed in the current mission state."""


class GoalRejected(CommandRejected):
    """The goal cannot be planned to: inside an obstacle, outside the map or unreachable."""


class InvalidParameter(CommandRejected):
    """A parameter is out of its allowed range."""


class MapQuotaExceeded(CommandRejected):
    """Saving the map would take the maps folder above its quota (``service.map_quota_mb``)."""


class DeviceError(OnboardError):
    """A device failed; drivers report it as health and retry, the service keeps running."""
