"""Throughput of the device codecs beside the devices' real data rates.

Run: ``.venv/bin/python bench/protocol.py [--quick]``

For each decoder it feeds a valid stream in chunks of a realistic read size and prints the
decoded rate (nodes/s or frames/s), the device's rate and their ratio (goal: at least 50x);
then the same for the encoders. Each figure is the best of a few repeats, because absolute
times on a shared machine drift; the ratio is the number to read.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

# Run as a script, this file's folder comes first on sys.path and its name would shadow the
# ``protocol`` package; drop that entry before importing it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from protocol import fpga, imu, rplidar  # noqa: E402
from protocol import rplidar_capsules as caps  # noqa: E402

# The A3's standard scan: 250 µs a sample (it fits a 256000-baud line: 5 bytes a node).
RPLIDAR_NODES_PER_S = 4_000.0
# The A3's modes (samples/s): Express 126 µs (0x82), Sensitivity/Boost 63 µs (0x84). Dense and
# ultra-dense capsules are not the A3's: their rate is what a 256000-baud line carries in them.
LINE_BYTES_PER_S = 256_000 / 10
CAPSULE_DEVICE_RATE = {
    0x82: 1e6 / 126,
    0x84: 1e6 / 63,
    0x85: LINE_BYTES_PER_S / 84 * 40,
    0x86: LINE_BYTES_PER_S / 170 * 64,
}
CAPSULE_NAMES = {0x82: "express", 0x84: "ultra", 0x85: "dense", 0x86: "ultra-dense"}
IMU_FRAMES_PER_S = 200.0
FPGA_FRAMES_PER_S = 100.0
NODES_PER_REVOLUTION = 1600
GOAL_RATIO = 50.0


def _best_rate(items: int, run: Callable[[], object], repeats: int) -> float:
    """Items per second of the fastest of ``repeats`` runs."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return items / best


def _chunks(data: bytes, size: int) -> list[bytes]:
    return [data[i : i + size] for i in range(0, len(data), size)]


def _feed_all(decoder_factory: Callable[[], object], chunks: list[bytes]) -> Callable[[], object]:
    def run() -> object:
        decoder = decoder_factory()
        feed = decoder.feed  # type: ignore[attr-defined]
        return [feed(chunk) for chunk in chunks]

    return run


def _row(name: str, rate: float, unit: str, device_rate: float) -> None:
    ratio = rate / device_rate
    flag = "ok" if ratio >= GOAL_RATIO else "BELOW GOAL"
    print(
        f"{name:<54} {rate:>12,.0f} {unit:<9} device {device_rate:>8,.0f}  x{ratio:>8,.0f}  {flag}"
    )


def _lidar_stream(revolutions: int) -> bytes:
    rng = np.random.default_rng(0)
    angles = np.linspace(0.0, 2 * math.pi, NODES_PER_REVOLUTION, endpoint=False)
    parts = [rplidar.encode_descriptor(rplidar.SCAN_DESCRIPTOR)]
    for _ in range(revolutions):
        distances = rng.uniform(0.2, 16.0, NODES_PER_REVOLUTION)
        distances[rng.random(NODES_PER_REVOLUTION) < 0.1] = np.nan
        qualities = rng.integers(10, 64, NODES_PER_REVOLUTION)
        parts.append(rplidar.encode_scan_nodes(angles, distances, qualities))
    return b"".join(parts)


def _capsule_stream(fmt: int, revolutions: int) -> tuple[bytes, int]:
    """A descriptor and ``revolutions`` turns of capsules at 10 Hz; (wire, samples)."""
    rng = np.random.default_rng(2)
    per = caps.SAMPLES_PER_CAPSULE[fmt]
    rate = CAPSULE_DEVICE_RATE[fmt]
    n = int(revolutions * rate / 10 / per)
    deg = (np.arange(n * per + 1) * 3600.0 / rate) % 360.0
    dist = rng.integers(200, 16000, n * per + 1)
    dist[rng.random(n * per + 1) < 0.1] = 0
    wire = caps.encode_capsules(
        fmt,
        np.rint(deg[: n * per : per] * 64).astype(np.int64),
        dist[: n * per].reshape(n, per),
        first_is_reset=True,
        next_first_mm=int(dist[n * per]),
    )
    descriptor = rplidar.Descriptor(caps.CAPSULE_LENGTH[fmt], rplidar.SendMode.MULTIPLE, fmt)
    return rplidar.encode_descriptor(descriptor) + wire, n * per


def _capsule_rows(revolutions: int, repeats: int) -> None:
    for fmt in (0x82, 0x84, 0x85, 0x86):
        wire, samples = _capsule_stream(fmt, revolutions)

        def decoder(fmt: int = fmt) -> rplidar.ResponseDecoder:
            d = rplidar.ResponseDecoder()
            d.sample_duration_us = 1e6 / CAPSULE_DEVICE_RATE[fmt]
            return d

        rate = _best_rate(samples, _feed_all(decoder, _chunks(wire, 4096)), repeats)
        name = f"rplidar {CAPSULE_NAMES[fmt]} capsules (0x{fmt:02X}), 4096-byte reads"
        _row(name, rate, "samples/s", CAPSULE_DEVICE_RATE[fmt])
    wire, samples = _capsule_stream(0x84, revolutions)
    step = 50 * caps.CAPSULE_LENGTH[0x84]
    body = wire[7:]
    noisy = wire[:7] + b"".join(body[i : i + step] + b"\x00" for i in range(0, len(body), step))
    rate = _best_rate(samples, _feed_all(rplidar.ResponseDecoder, _chunks(noisy, 4096)), repeats)
    _row("rplidar ultra capsules, 1 garbage byte per 50", rate, "samples/s", 1e6 / 63)


def _capsule_encoder_rows(revolutions: int, repeats: int) -> None:
    rng = np.random.default_rng(3)
    for fmt in (0x82, 0x84):
        per = caps.SAMPLES_PER_CAPSULE[fmt]
        n = int(CAPSULE_DEVICE_RATE[fmt] / 10 / per)  # one revolution's capsules
        starts = np.arange(n) * (360 * 64 // n)
        dist = rng.integers(200, 16000, (n, per))

        def encode(fmt: int = fmt, starts: object = starts, dist: object = dist) -> object:
            return [caps.encode_capsules(fmt, starts, dist) for _ in range(revolutions)]  # type: ignore[arg-type]

        rate = _best_rate(revolutions * n * per, encode, repeats)
        name = f"rplidar encode_capsules {CAPSULE_NAMES[fmt]} (0x{fmt:02X})"
        _row(name, rate, "samples/s", CAPSULE_DEVICE_RATE[fmt])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller streams, one repeat")
    args = parser.parse_args()
    scale = 0.2 if args.quick else 1.0
    repeats = 1 if args.quick else 3

    print("decoders")
    revolutions = max(2, int(100 * scale))
    lidar = _lidar_stream(revolutions)
    nodes = revolutions * NODES_PER_REVOLUTION
    for chunk in (256, 4096):
        rate = _best_rate(nodes, _feed_all(rplidar.ResponseDecoder, _chunks(lidar, chunk)), repeats)
        _row(f"rplidar ResponseDecoder, {chunk}-byte reads", rate, "nodes/s", RPLIDAR_NODES_PER_S)
    # The resynchronisation path: one garbage byte after every 50th node.
    step = 50 * rplidar.NODE_LENGTH
    body = lidar[7:]
    noisy = lidar[:7] + b"".join(body[i : i + step] + b"\x00" for i in range(0, len(body), step))
    rate = _best_rate(nodes, _feed_all(rplidar.ResponseDecoder, _chunks(noisy, 4096)), repeats)
    _row(
        "rplidar ResponseDecoder, 1 garbage byte per 50 nodes", rate, "nodes/s", RPLIDAR_NODES_PER_S
    )
    _capsule_rows(revolutions, repeats)

    imu_frames: list[imu.ImuFrame] = [
        imu.Acceleration(0.1, -0.2, 9.8, 25.0),
        imu.AngularRate(0.01, 0.02, -0.03, 25.0),
        imu.Angles(0.1, -0.1, 3.0, 0x2E0C),
        imu.Quaternion(0.9, 0.1, 0.1, 0.1),
    ] * max(1, int(5000 * scale))
    imu_stream = b"".join(imu.encode(f) for f in imu_frames)
    rate = _best_rate(
        len(imu_frames),
        _feed_all(imu.FrameDecoder, _chunks(imu_stream, 64)),
        repeats,
    )
    _row("imu FrameDecoder, 64-byte reads", rate, "frames/s", IMU_FRAMES_PER_S)

    angles = tuple(math.radians(0.5 * i) for i in range(16))
    count = max(1, int(20_000 * scale))
    state = fpga.encode(
        fpga.JointState(1, angles, fpga.StatusFlags.INTERPOLATING, fpga.FaultFlags(0), 7.4)
    )
    targets = fpga.encode(fpga.JointTargets(1, angles, 0.02))
    for name, wire in (("JointState", state), ("JointTargets", targets)):
        rate = _best_rate(count, _feed_all(fpga.FrameDecoder, [wire] * count), repeats)
        _row(f"fpga FrameDecoder, {name}, one per transfer", rate, "frames/s", FPGA_FRAMES_PER_S)

    print("encoders")
    rng = np.random.default_rng(1)
    scan_angles = np.linspace(0.0, 2 * math.pi, NODES_PER_REVOLUTION, endpoint=False)
    scan_distances = rng.uniform(0.2, 16.0, NODES_PER_REVOLUTION)
    scan_qualities = rng.integers(0, 64, NODES_PER_REVOLUTION)

    def encode_revolutions() -> object:
        return [
            rplidar.encode_scan_nodes(scan_angles, scan_distances, scan_qualities)
            for _ in range(revolutions)
        ]

    rate = _best_rate(nodes, encode_revolutions, repeats)
    _row("rplidar encode_scan_nodes, 1600-node revolutions", rate, "nodes/s", RPLIDAR_NODES_PER_S)
    _capsule_encoder_rows(revolutions, repeats)
    rate = _best_rate(len(imu_frames), lambda: [imu.encode(f) for f in imu_frames], repeats)
    _row("imu encode", rate, "frames/s", IMU_FRAMES_PER_S)
    state_frame = fpga.JointState(1, angles, fpga.StatusFlags(0), fpga.FaultFlags(0), 7.4)
    target_frame = fpga.JointTargets(1, angles, 0.02)
    frames: tuple[tuple[str, fpga.Frame], ...] = (
        ("JointState", state_frame),
        ("JointTargets", target_frame),
    )
    for name, frame in frames:

        def encode_frames(frame: fpga.Frame = frame) -> object:
            return [fpga.encode(frame) for _ in range(count)]

        rate = _best_rate(count, encode_frames, repeats)
        _row(f"fpga encode, {name}", rate, "frames/s", FPGA_FRAMES_PER_S)


if __name__ == "__main__":
    main()
