"""What ``snake-host watch`` and ``status`` print: the robot's status as text lines, and a
link meter (message rate over a sliding window, ping latency). Times are host loop seconds."""

from __future__ import annotations

import math
from collections import deque

from protocol.uplink import Pose, Status


class LinkMeter:
    """Message rate over the last ``window_s`` seconds and the last few ping round trips."""

    def __init__(self, window_s: float = 2.0) -> None:
        self._window_s = window_s
        self._arrivals: deque[float] = deque()
        self._rtts_s: deque[float] = deque(maxlen=10)

    def message(self, now_s: float) -> None:
        self._arrivals.append(now_s)
        self._trim(now_s)

    def latency(self, rtt_s: float) -> None:
        self._rtts_s.append(rtt_s)

    def _trim(self, now_s: float) -> None:
        while self._arrivals and self._arrivals[0] < now_s - self._window_s:
            self._arrivals.popleft()

    def rate_hz(self, now_s: float) -> float:
        self._trim(now_s)
        return len(self._arrivals) / self._window_s

    def summary(self, now_s: float) -> str:
        rtt = (
            f"ping {1000 * self._rtts_s[-1]:.1f} ms (max {1000 * max(self._rtts_s):.1f})"
            if self._rtts_s
            else "ping -"
        )
        return f"link      {self.rate_hz(now_s):.1f} msg/s, {rtt}"


def _num(value: float | None, fmt: str, unit: str) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:{fmt}} {unit}"


def format_status(status: Status, pose: Pose | None, link: str | None) -> list[str]:
    """Aligned lines: mode, pose, speed, cross-track error, battery, faults, loop, link."""
    xtrack_cm = None if status.cross_track_m is None else 100 * status.cross_track_m
    goal = "-" if status.goal is None else f"({status.goal[0]:.2f}, {status.goal[1]:.2f}) m"
    lines = [
        f"mode      {status.mode.value}{'  [E-STOP]' if status.estopped else ''}",
        "pose      "
        + (
            f"x {pose.x_m:.2f} m, y {pose.y_m:.2f} m, yaw {math.degrees(pose.yaw_rad):.1f}°"
            if pose is not None
            else "-"
        ),
        f"speed     {_num(status.speed_mps, '.3f', 'm/s')}",
        f"xtrack    {_num(xtrack_cm, '.1f', 'cm')}",
        f"goal      {goal}",
        *(
            [f"target    ({status.target[0]:.2f}, {status.target[1]:.2f}) m"]
            if status.target is not None
            else []
        ),
        f"battery   {_num(status.battery_v, '.2f', 'V')}",
        f"faults    {', '.join(status.faults) if status.faults else 'none'}",
        "devices   " + (", ".join(f"{d} {state}" for d, state in status.devices.items()) or "-"),
        f"loop      p99 late {status.loop_lateness_p99_ms:.1f} ms, lag {status.loop_lag_ms:.1f} ms",
        f"operator  {'present' if status.operator_present else 'none'}, up {status.uptime_s:.0f} s",
    ]
    if link is not None:
        lines.append(link)
    return lines
