"""A hash of every byte the emulated devices write, to check that a refactor keeps them.

Runs ``bench.sim_devices._rig`` (the open-loop gait, the LiDAR in the A3's Sensitivity mode
read as the driver reads it, the IMU at 200 Hz, the FPGA at 50 Hz through pyusb) and hashes,
per device, every byte it wrote in order (the LiDAR's and the IMU's pty writes, the FPGA's
bulk IN transfers) and the rig's recorded ground truth. Simulated time is deterministic, so
two runs of one commit print the same digests; a change that keeps the devices' bytes keeps
them. Usage: ``python -m bench.rig_hash [--scene open] [--seconds 10] [--lidar-caster
analytic|bullet]``; prints one line per device and ``all`` (the digest over them).
"""

from __future__ import annotations

import argparse
import hashlib
from collections.abc import Callable

from bench import sim_devices
from simbackend.lidarcast import CASTER_NAMES, CasterName
from simbackend.rig import SimRig

sizes: dict[int, int] = {}  # bytes hashed per digest


def _tap(digest: hashlib._Hash, write: Callable[..., int]) -> Callable[..., int]:
    def tapped(data: bytes, *args: object) -> int:
        digest.update(data)
        sizes[id(digest)] = sizes.get(id(digest), 0) + len(data)
        return write(data, *args)

    return tapped


def rig_hash(scene: str, seconds: float, lidar_caster: CasterName) -> dict[str, str]:
    """Digests (sha256, hex) of the LiDAR's, IMU's and FPGA's bytes and the ground truth."""
    digests = {name: hashlib.sha256() for name in ("lidar", "imu", "fpga", "truth")}

    def on_rig(rig: SimRig) -> None:
        rig.lidar._pty.write = _tap(digests["lidar"], rig.lidar._pty.write)  # type: ignore[method-assign]
        rig.imu._pty.write = _tap(digests["imu"], rig.imu._pty.write)  # type: ignore[method-assign]
        transmit = rig.fpga.transmit

        def fpga_transmit() -> bytes | None:
            data = transmit()
            if data is not None:
                digests["fpga"].update(data)
                sizes[id(digests["fpga"])] = sizes.get(id(digests["fpga"]), 0) + len(data)
            return data

        rig.fpga.transmit = fpga_transmit  # type: ignore[method-assign]

        def truth() -> None:
            gt = rig.ground_truth()
            for column in (gt.time_s, gt.x_m, gt.y_m, gt.yaw_rad, gt.pitch_rad, gt.roll_rad):
                digests["truth"].update(column.tobytes())
                sizes[id(digests["truth"])] = sizes.get(id(digests["truth"]), 0) + column.nbytes

        rig_close = rig.close

        def close() -> None:
            if not rig._closed:
                truth()
            rig_close()

        rig.close = close  # type: ignore[method-assign]

    sim_devices._rig(scene, seconds, lidar_caster, on_rig=on_rig)
    out = {
        name: f"{d.hexdigest()[:16]} ({sizes.get(id(d), 0)} bytes)" for name, d in digests.items()
    }
    out["all"] = hashlib.sha256("".join(out.values()).encode()).hexdigest()[:16]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="open")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--lidar-caster", choices=CASTER_NAMES, default="analytic")
    args = parser.parse_args()
    digests = rig_hash(args.scene, args.seconds, args.lidar_caster)
    print(f"scene {args.scene}, {args.seconds:g} s, caster {args.lidar_caster}")
    for name, value in digests.items():
        print(f"  {name:5} {value}")


if __name__ == "__main__":
    main()
