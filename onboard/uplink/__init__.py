"""The robot's side of the uplink: a websocket server on the protocol of ``protocol.uplink``.

Public API::

    UplinkParams                       frozen parameters (listen address, token file, TLS,
                                       limits, telemetry rates)
    UplinkServer(params, robot)        await serve(started) until cancelled; publish(msg);
                                       publish_map(view); operator_last_seen_s; counters
    RobotPort                          the interface the service implements
    ClientInfo, UplinkCounters         value types
    load_tokens(path)                  the token file, permission-checked
    pose_message, scan_message, path_message, joints_message   telemetry from onboard types

Modules: ``params`` (parameters, token file), ``flow`` (rate limit, rate gates, bounded
queues), ``maptiles`` (tiles and change versions), ``convert`` (telemetry builders),
``server`` (the asyncio websocket shell), ``port`` (the service's adapter behind ``RobotPort``,
seeing the service through ``ServicePort``).
"""

from onboard.uplink.convert import joints_message, path_message, pose_message, scan_message
from onboard.uplink.params import UplinkParams, load_tokens
from onboard.uplink.server import ClientInfo, RobotPort, UplinkCounters, UplinkServer

__all__ = [
    "ClientInfo",
    "RobotPort",
    "UplinkCounters",
    "UplinkParams",
    "UplinkServer",
    "joints_message",
    "load_tokens",
    "path_message",
    "pose_message",
    "scan_message",
]
