"""A small RPLIDAR stand-in on a PtyDevice: answers the start-up requests and streams nodes.

``N`` beams per revolution at ``rate_hz``, written every ``STEP_S`` of loop time, beam ``k`` at
clockwise device angle ``k * 2π / N`` with distance ``range_of(angle)`` (every 10th beam: no
return). Test controls: ``stalled`` (stop sending), ``garbage`` (bytes appended to each
write), ``health`` (what GET_HEALTH reports), and the PtyDevice's unplug/replug.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import numpy.typing as npt

from protocol import rplidar
from tests.onboard.drivers.ptydev import PtyDevice

STEP_S = 1.0 / 200.0


def range_of(angle_cw_rad: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return 1.0 + angle_cw_rad  # metres: 1 m ahead, growing clockwise


class FakeRplidar:
    def __init__(self, dev: PtyDevice, beams: int = 400, rate_hz: float = 10.0) -> None:
        self.dev = dev
        self.beams = beams
        self.rate_hz = rate_hz
        self.decoder = rplidar.RequestDecoder()
        self.requests: list[int] = []
        self.scanning = False
        self.motor_pwm = 0
        self.stalled = False
        self.garbage = b""
        self.health = rplidar.HealthStatus.GOOD
        self._beam = 0
        self._carry = 0.0

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        k = 0
        while True:
            k += 1
            await asyncio.sleep(t0 + k * STEP_S - loop.time())
            if not self.dev.plugged:
                self.scanning = False
                self.motor_pwm = 0
                continue
            out = bytearray()
            for req in self.decoder.feed(self.dev.read()):
                self._handle(req, out)
            if self.scanning and self.motor_pwm > 0 and not self.stalled:
                out += self._nodes()
            if out:
                self.dev.write(bytes(out) + self.garbage)

    def _handle(self, req: rplidar.Request, out: bytearray) -> None:
        self.requests.append(req.command)
        cmd = req.command
        if cmd == rplidar.Command.STOP:
            self.scanning = False
        elif cmd == rplidar.Command.RESET:
            self.scanning = False
            out += b"RP LIDAR System.\r\nFirmware Ver 1.29\r\n"
        elif cmd == rplidar.Command.SET_MOTOR_PWM:
            self.motor_pwm = int.from_bytes(req.payload, "little")
        elif cmd == rplidar.Command.GET_HEALTH:
            out += rplidar.encode_response(rplidar.DeviceHealth(int(self.health), 0x12))
        elif cmd == rplidar.Command.GET_INFO:
            out += rplidar.encode_response(rplidar.DeviceInfo(0x31, 1, 29, 6, b"S" * 16))
        elif cmd == rplidar.Command.SCAN and self.health != rplidar.HealthStatus.ERROR:
            self.scanning = True
            self._beam = 0
            out += rplidar.encode_descriptor(rplidar.SCAN_DESCRIPTOR)

    def _nodes(self) -> bytes:
        self._carry += self.beams * self.rate_hz * STEP_S
        count = int(self._carry)
        self._carry -= count
        out = b""
        while count > 0:
            index = self._beam % self.beams
            n = min(count, self.beams - index)
            idx = np.arange(index, index + n)
            angles = idx.astype(np.float64) * (2.0 * math.pi / self.beams)
            dist = range_of(angles)
            dist[idx % 10 == 5] = 0.0
            quality = np.full(n, 40, dtype=np.uint8)
            out += rplidar.encode_scan_nodes(angles, dist, quality, first_is_start=index == 0)
            self._beam += n
            count -= n
        return out
