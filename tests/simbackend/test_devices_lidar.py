"""The emulated RPLIDAR on its pty, read with serial_asyncio_fast and protocol.rplidar."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator

import numpy as np
import pytest
import serial
import serial_asyncio_fast

from protocol import rplidar
from simbackend import simloop
from simbackend.devices.lidar import LidarEmulator, LidarEmuParams
from tests.simbackend.test_devices_support import DT_S, FakeLidarCaster, FloatArray, Stepper

SCAN = rplidar.encode_request(rplidar.Command.SCAN)
# The A3's standard scan: 250 µs a sample, 400 a revolution at 10 Hz, 5 bytes each.
RATE_HZ = 4000
BEAMS = 400
STOP = rplidar.encode_request(rplidar.Command.STOP)


def ramp(ccw: FloatArray, time_s: float) -> FloatArray:
    """1 m at 0° rising to 2 m just before 360° counter-clockwise."""
    del time_s
    return 1.0 + ccw / (2.0 * math.pi)


class Host:
    """The driver side: a pyserial asyncio connection and a response decoder."""

    def __init__(self, port: str, baud: int = 256000) -> None:
        self.port = port
        self.baud = baud
        self.decoder = rplidar.ResponseDecoder()
        self.events: list[tuple[float, rplidar.ResponseEvent]] = []

    async def __aenter__(self) -> Host:
        self.reader, self.writer = await serial_asyncio_fast.open_serial_connection(
            url=self.port, baudrate=self.baud
        )
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.writer.close()

    def send(self, data: bytes) -> None:
        self.writer.write(data)

    async def collect(self, duration_s: float) -> list[rplidar.ResponseEvent]:
        """Decode everything that arrives within ``duration_s`` simulated seconds."""
        loop = asyncio.get_running_loop()
        end = loop.time() + duration_s
        new: list[rplidar.ResponseEvent] = []
        while (left := end - loop.time()) > 0:
            try:
                data = await asyncio.wait_for(self.reader.read(65536), timeout=left)
            except TimeoutError:
                break
            for event in self.decoder.feed(data):
                self.events.append((loop.time(), event))
                new.append(event)
        return new


def revolutions(events: list[rplidar.ResponseEvent]) -> list[rplidar.Revolution]:
    return [e for e in events if isinstance(e, rplidar.Revolution)]


@pytest.fixture
def lidar() -> Iterator[LidarEmulator]:
    emu = LidarEmulator(
        FakeLidarCaster(ramp),
        LidarEmuParams(rotation_jitter_fraction=0.0),
        rng=np.random.default_rng(1),
    )
    try:
        yield emu
    finally:
        emu.close()


def test_queries_are_answered(lidar: LidarEmulator) -> None:
    async def main() -> list[rplidar.ResponseEvent]:
        async with Host(lidar.port) as host:
            for cmd in (
                rplidar.Command.GET_INFO,
                rplidar.Command.GET_HEALTH,
                rplidar.Command.GET_SAMPLERATE,
            ):
                host.send(rplidar.encode_request(cmd))
            return await host.collect(0.05)

    events = simloop.run(main(), source=Stepper(lidar))
    answers = [e for e in events if not isinstance(e, rplidar.Descriptor)]
    info = rplidar.DeviceInfo(0x31, 1, 29, 6, lidar.params.serial_number)
    assert answers == [
        info,
        rplidar.DeviceHealth(int(rplidar.HealthStatus.GOOD), 0),
        rplidar.SampleRate(250, 126),  # the A3's standard and legacy express µs per sample
    ]


def test_scan_is_clockwise_full_revolutions_at_the_rotation_rate(lidar: LidarEmulator) -> None:
    async def main() -> list[tuple[float, rplidar.ResponseEvent]]:
        async with Host(lidar.port) as host:
            host.send(SCAN)
            await host.collect(0.35)
            return host.events

    events = simloop.run(main(), source=Stepper(lidar))
    assert events[0][1] == rplidar.SCAN_DESCRIPTOR
    revs = [(t, e) for t, e in events if isinstance(e, rplidar.Revolution)]
    assert len(revs) >= 2
    step_deg = 360.0 / BEAMS
    for _, rev in revs:
        assert rev.angles_rad.shape == (BEAMS,)
        # 0.9° steps, quantised to the wire's 1/64°
        np.testing.assert_allclose(
            np.degrees(rev.angles_rad), np.arange(BEAMS) * step_deg, atol=1 / 128 + 1e-9
        )
        # device angle a clockwise = -a counter-clockwise: the ramp seen backwards
        expected = ramp(np.mod(-rev.angles_rad, 2 * math.pi), 0.0)
        assert np.nanmax(np.abs(rev.distances_m - expected)) < 6 * 0.01
        assert np.all(rev.qualities > 0)
    # one revolution every 0.1 s of simulated time (to within a physics step)
    gaps = np.diff([t for t, _ in revs])
    np.testing.assert_allclose(gaps, 0.1, atol=1.0 / 240 + 1e-9)


@pytest.mark.parametrize(("dropout", "paced"), [(0.0, False), (0.1, False), (0.1, True)])
def test_chunked_writes_deliver_the_same_bytes_and_revolution_times(
    dropout: float, paced: bool
) -> None:
    """Holding nodes for a chunk changes how often the pty is written (unpaced) or the
    beams are cast, not what the host reads nor when it reads a revolution complete: a
    chunk's range noise, drawn in one go, is what each step would have drawn, with the
    revolutions' speed jitter and dropouts drawn from the same generator in between; on a
    paced line each step's bytes enter the line at that step's time."""

    def run(hold_s: float) -> tuple[bytes, list[float], int]:
        emu = LidarEmulator(
            FakeLidarCaster(ramp),
            LidarEmuParams(max_write_hold_s=hold_s, dropout_probability=dropout, paced=paced),
            rng=np.random.default_rng(3),
        )

        async def main() -> tuple[bytes, list[float]]:
            loop = asyncio.get_running_loop()
            data = bytearray()
            times: list[float] = []
            async with Host(emu.port) as host:
                host.send(SCAN)
                end = loop.time() + 0.45
                while (left := end - loop.time()) > 0:
                    try:
                        chunk = await asyncio.wait_for(host.reader.read(65536), timeout=left)
                    except TimeoutError:
                        break
                    data += chunk
                    for event in host.decoder.feed(chunk):
                        if isinstance(event, rplidar.Revolution):
                            times.append(loop.time())
            return bytes(data), times

        try:
            data, times = simloop.run(main(), source=Stepper(emu))
            return data, times, emu.writes
        finally:
            emu.close()

    hold_s = LidarEmuParams().max_write_hold_s  # the default
    per_step, chunked = run(0.0), run(hold_s)
    assert len(per_step[1]) >= 3
    # the same bytes, but for the nodes still held at the end (at most the hold + a step)
    assert per_step[0].startswith(chunked[0])
    assert len(per_step[0]) - len(chunked[0]) <= (hold_s + DT_S) * RATE_HZ * 5
    assert chunked[1] == per_step[1]
    assert per_step[2] >= 0.4 * 240  # a write per step
    if not paced:  # (a paced line writes the pty at every step it carries bytes)
        assert chunked[2] <= per_step[2] / 4


@pytest.mark.parametrize("dropout", [0.0, 0.1])
def test_held_noise_is_drawn_before_a_revolutions_speed_at_irregular_steps(dropout: float) -> None:
    """With steps of irregular length the device cannot always write the held nodes the step
    before a revolution starts, so the new revolution's speed may be drawn with noise still
    held: the held noise is drawn first, and the bytes equal those of per-step writes, whether
    the world casts each step's beams at once or keeps the poses and casts a chunk later."""
    intervals = np.random.default_rng(5).choice([0.5, 1.0, 2.5], size=400) * DT_S

    def run(hold_s: float, casts_later: bool = True) -> tuple[bytes, list[int]]:
        """What the host reads, and the bytes the device wrote at each step."""
        emu = LidarEmulator(
            FakeLidarCaster(ramp, casts_later=casts_later),
            LidarEmuParams(max_write_hold_s=hold_s, dropout_probability=dropout),
            rng=np.random.default_rng(3),
        )
        host = serial.Serial(emu.port, 256000, timeout=0)
        try:
            host.write(rplidar.encode_request(rplidar.Command.SCAN))
            data = bytearray()
            written = []
            now = 0.0
            for dt in intervals:
                now += float(dt)
                sent = emu.beams_sent
                emu.on_step(now)
                written.append(emu.beams_sent - sent)
                data += host.read(65536)
            return bytes(data), written
        finally:
            host.close()
            emu.close()

    hold_s = LidarEmuParams().max_write_hold_s
    per_step = run(0.0, casts_later=False)[0]
    cast_at_once = run(hold_s, casts_later=False)
    # a world that keeps the poses gets the same bytes, written at the same steps
    assert run(hold_s) == cast_at_once
    for chunked in (run(0.0)[0], cast_at_once[0]):
        # (the chunked stream ends with up to a hold's nodes unwritten)
        common = min(len(per_step), len(chunked))
        assert common > 10_000
        assert per_step[:common] == chunked[:common]


def test_rotation_jitter_varies_the_beams_per_revolution() -> None:
    emu = LidarEmulator(
        FakeLidarCaster(ramp),
        LidarEmuParams(rotation_jitter_fraction=0.004, range_noise_std_m=0.0),
        rng=np.random.default_rng(9),
    )

    async def main() -> list[rplidar.ResponseEvent]:
        async with Host(emu.port) as host:
            host.send(SCAN)
            return await host.collect(1.05)

    try:
        revs = revolutions(simloop.run(main(), source=Stepper(emu)))
    finally:
        emu.close()
    counts = [r.angles_rad.size for r in revs]
    assert len(counts) >= 9 and len(set(counts)) > 1
    assert all(abs(c - BEAMS) <= 3 * 0.004 * BEAMS + 1 for c in counts)
    assert sum(counts) == pytest.approx(len(counts) * BEAMS, rel=0.004)
    for rev in revs:
        step = 2 * math.pi / rev.angles_rad.size
        assert 0.0 <= rev.angles_rad[0] < 1.1 * step
        assert np.all(np.diff(rev.angles_rad) > 0) and rev.angles_rad[-1] < 2 * math.pi
        # still the scene: ranges follow the angle each node reports
        expected = ramp(np.mod(-rev.angles_rad, 2 * math.pi), 0.0)
        assert np.nanmax(np.abs(rev.distances_m - expected)) < 1e-3


def test_measurement_model_noise_blind_zone_and_range() -> None:
    def scene(ccw: FloatArray, time_s: float) -> FloatArray:
        del time_s
        out = np.full(ccw.shape, 3.0)
        out[ccw < math.pi / 2] = 0.1  # inside the blind zone
        out[(ccw >= math.pi / 2) & (ccw < math.pi)] = np.inf  # nothing there
        return out

    emu = LidarEmulator(
        FakeLidarCaster(scene),
        LidarEmuParams(range_noise_std_m=0.02),
        rng=np.random.default_rng(5),
    )

    async def main() -> list[rplidar.ResponseEvent]:
        async with Host(emu.port) as host:
            host.send(SCAN)
            return await host.collect(0.65)

    try:
        revs = revolutions(simloop.run(main(), source=Stepper(emu)))
    finally:
        emu.close()
    assert len(revs) >= 5
    ccw = np.mod(-np.concatenate([r.angles_rad for r in revs]), 2 * math.pi)
    dist = np.concatenate([r.distances_m for r in revs])
    quality = np.concatenate([r.qualities for r in revs])
    near = ccw < math.pi / 2 - 1e-6
    empty = (ccw >= math.pi / 2 + 1e-6) & (ccw < math.pi - 1e-6)
    wall = ccw >= math.pi + 1e-6
    assert np.all(np.isnan(dist[near | empty])) and np.all(quality[near | empty] == 0)
    assert np.all(quality[wall] > 0)
    residual = dist[wall] - 3.0
    assert abs(np.mean(residual)) < 0.002
    assert 0.018 < np.std(residual) < 0.022  # the configured 2 cm, quantised to 0.25 mm


@pytest.mark.parametrize("casts_later", [True, False])
def test_beams_are_cast_at_their_own_step_so_motion_distorts_a_revolution(
    casts_later: bool,
) -> None:
    # Whether the world keeps each step's pose for later or casts at once.
    world = FakeLidarCaster(lambda ccw, t: np.full(ccw.shape, 2.0 + t), casts_later=casts_later)
    emu = LidarEmulator(world, LidarEmuParams(range_noise_std_m=0.0), rng=np.random.default_rng(0))
    stepper = Stepper(emu)

    class Clocked:
        def on_step(self, now_s: float) -> None:
            world.time_s = now_s

    stepper.devices.insert(0, Clocked())

    async def main() -> list[rplidar.ResponseEvent]:
        async with Host(emu.port) as host:
            host.send(SCAN)
            return await host.collect(0.25)

    try:
        rev = revolutions(simloop.run(main(), source=stepper))[0]
    finally:
        emu.close()
    # ranges grow with the time each beam was measured: 0.1 m over the 0.1 s revolution
    assert np.all(np.diff(rev.distances_m) >= 0.0)
    assert rev.distances_m[-1] - rev.distances_m[0] == pytest.approx(0.1, abs=2.0 / 240)
    # about 400 / 24 beams were cast per physics step, from that step's pose
    sizes = {c.size for c in world.calls}
    assert sizes <= {16, 17, 18}


def test_motor_pwm_stop_reset_and_health(lidar: LidarEmulator) -> None:
    async def main() -> dict[str, list[rplidar.ResponseEvent]]:
        out: dict[str, list[rplidar.ResponseEvent]] = {}
        async with Host(lidar.port) as host:
            host.send(rplidar.encode_set_motor_pwm(0))
            host.send(SCAN)
            out["motor_off"] = await host.collect(0.25)
            host.send(rplidar.encode_set_motor_pwm(660))
            out["motor_on"] = await host.collect(0.25)
            host.send(rplidar.encode_request(rplidar.Command.GET_HEALTH))  # ignored: scanning
            host.send(STOP)
            await host.collect(0.01)
            host.decoder.reset()
            out["stopped"] = await host.collect(0.2)
            host.send(rplidar.encode_request(rplidar.Command.RESET))
            out["reset"] = [rplidar.RawResponse(0, await host.reader.read(1000))]
            lidar.set_health(rplidar.HealthStatus.ERROR, 0x8001)
            host.send(rplidar.encode_request(rplidar.Command.GET_HEALTH))
            host.send(SCAN)
            out["error"] = await host.collect(0.2)
        return out

    out = simloop.run(main(), source=Stepper(lidar))
    assert out["motor_off"] == [rplidar.SCAN_DESCRIPTOR]
    assert len(revolutions(out["motor_on"])) >= 1
    assert not any(isinstance(e, rplidar.DeviceHealth) for e in out["motor_on"])
    assert out["stopped"] == []
    banner = out["reset"][0]
    assert isinstance(banner, rplidar.RawResponse) and banner.payload.startswith(b"RP LIDAR")
    assert out["error"] == [
        rplidar.Descriptor(3, rplidar.SendMode.SINGLE, rplidar.DataType.HEALTH),
        rplidar.DeviceHealth(int(rplidar.HealthStatus.ERROR), 0x8001),
    ]
    assert lidar.unsupported_requests == 0


def test_byte_faults_are_seen_by_the_decoder(lidar: LidarEmulator) -> None:
    async def main() -> dict[str, object]:
        out: dict[str, object] = {}
        async with Host(lidar.port) as host:
            host.send(SCAN)
            await host.collect(0.25)
            bad_before = host.decoder.bad_nodes
            lidar.faults.corrupt_bytes(probability=0.01)
            await host.collect(0.3)
            out["bad_nodes"] = host.decoder.bad_nodes - bad_before
            lidar.faults.clear()
            lidar.faults.drop_bytes(count=3)
            await host.collect(0.2)
            out["dropped"] = lidar.faults.dropped_bytes
            out["clean_revs"] = len(revolutions(await host.collect(0.25)))
            lidar.faults.delay_bytes(0.5)
            out["while_delayed"] = await host.collect(0.45)
            lidar.faults.delay_bytes(0.0)
            out["after_delay"] = len(revolutions(await host.collect(0.2)))
            lidar.faults.stall()
            await host.collect(0.05)
            out["stalled"] = await host.collect(0.3)
            lidar.faults.resume()
            out["resumed"] = len(revolutions(await host.collect(0.25)))
        return out

    out = simloop.run(main(), source=Stepper(lidar))
    assert isinstance(out["bad_nodes"], int) and out["bad_nodes"] > 0
    assert out["dropped"] == 3
    assert isinstance(out["clean_revs"], int) and out["clean_revs"] >= 2
    assert out["while_delayed"] == []
    assert isinstance(out["after_delay"], int) and out["after_delay"] >= 1
    assert out["stalled"] == []
    assert isinstance(out["resumed"], int) and out["resumed"] >= 1


def test_unplug_raises_serial_exception_and_replug_reopens_the_same_path(
    lidar: LidarEmulator,
) -> None:
    async def main() -> tuple[BaseException | None, list[rplidar.ResponseEvent]]:
        error: BaseException | None = None
        async with Host(lidar.port) as host:
            host.send(SCAN)
            await host.collect(0.15)
            lidar.faults.unplug()
            try:
                await asyncio.wait_for(host.reader.read(65536), timeout=0.5)
                await asyncio.wait_for(host.reader.read(65536), timeout=0.5)
            except serial.SerialException as exc:
                error = exc
        with pytest.raises(serial.SerialException):
            serial.Serial(lidar.port, 256000)
        lidar.faults.replug()
        async with Host(lidar.port) as host:
            host.send(rplidar.encode_request(rplidar.Command.GET_HEALTH))
            return error, await host.collect(0.05)

    error, events = simloop.run(main(), source=Stepper(lidar))
    assert isinstance(error, serial.SerialException)
    assert rplidar.DeviceHealth(int(rplidar.HealthStatus.GOOD), 0) in events


def test_bytes_sent_while_the_port_is_closed_are_lost(lidar: LidarEmulator) -> None:
    async def main() -> tuple[int, list[tuple[float, int]]]:
        loop = asyncio.get_running_loop()
        async with Host(lidar.port) as host:
            host.send(SCAN)
            await host.collect(0.05)
        lost_before = lidar.lost_bytes
        await asyncio.sleep(0.2)  # the device keeps scanning into a closed port
        lost = lidar.lost_bytes - lost_before
        reads: list[tuple[float, int]] = []
        async with Host(lidar.port) as host:
            opened_s = loop.time()
            while loop.time() < opened_s + 0.2:
                data = await host.reader.read(65536)
                reads.append((loop.time() - opened_s, len(data)))
        return lost, reads

    lost, reads = simloop.run(main(), source=Stepper(lidar))
    assert lost >= 0.19 * RATE_HZ * 5  # 0.2 s of 5-byte nodes at 4 kHz, give or take a step
    # nothing stale on reopening: by any instant the host has at most the nodes measured
    # since it opened the port (4 kHz x 5 bytes, plus one step)
    total = 0
    for since_open_s, size in reads:
        total += size
        assert total <= (since_open_s + DT_S) * RATE_HZ * 5
    assert total >= 0.15 * RATE_HZ * 5


# ----------------------------------------------------------------------------- scan modes


def _conf(entry: int, mode_id: int | None = None) -> bytes:
    return rplidar.encode_get_lidar_conf(entry, mode_id)


def _answers(emu: LidarEmulator, requests: list[bytes], seconds: float = 0.1) -> list[object]:
    async def main() -> list[rplidar.ResponseEvent]:
        async with Host(emu.port, emu.profile.baud) as host:
            for request in requests:
                host.send(request)
            return await host.collect(seconds)

    events = simloop.run(main(), source=Stepper(emu))
    return [e for e in events if not isinstance(e, rplidar.Descriptor)]


def test_the_a3_reports_its_mode_table_and_adapter(lidar: LidarEmulator) -> None:
    Conf = rplidar.ConfType
    requests = [
        rplidar.encode_get_acc_board_flag(),
        _conf(Conf.SCAN_MODE_COUNT),
        _conf(Conf.SCAN_MODE_TYPICAL),
        _conf(Conf.DESIRED_ROT_FREQ),
    ]
    for mode_id in range(5):
        for entry in (
            Conf.SCAN_MODE_US_PER_SAMPLE,
            Conf.SCAN_MODE_MAX_DISTANCE,
            Conf.SCAN_MODE_ANS_TYPE,
            Conf.SCAN_MODE_NAME,
        ):
            requests.append(_conf(entry, mode_id))
    requests += [_conf(Conf.SCAN_MODE_NAME, 7), _conf(0x12345)]
    answers = _answers(lidar, requests)
    assert answers[0] == rplidar.AccBoardFlag(1)
    confs = [a for a in answers[1:] if isinstance(a, rplidar.LidarConf)]
    assert len(confs) == 3 + 20 + 2
    assert confs[0].u16() == 5 and confs[1].u16() == 3
    assert confs[2].data == (600).to_bytes(2, "little") + (660).to_bytes(2, "little")
    table = []
    for mode_id in range(5):
        us, dist, ans, name = confs[3 + 4 * mode_id : 7 + 4 * mode_id]
        assert us.u32() is not None and dist.u32() is not None
        table.append((name.text(), us.u32() / 256, dist.u32() / 256, ans.data[0]))
    assert table == [
        ("Standard", 250.0, 25.0, 0x81),
        ("Express", 126.0, 25.0, 0x82),
        ("Boost", 63.0, 25.0, 0x84),
        ("Sensitivity", 63.0, 25.0, 0x84),
        ("Stability", 100.0, 25.0, 0x84),
    ]
    # a mode it does not have, an entry it does not know: the type alone
    assert confs[-2:] == [
        rplidar.LidarConf(Conf.SCAN_MODE_NAME, b""),
        rplidar.LidarConf(0x12345, b""),
    ]


@pytest.mark.parametrize(
    ("mode_id", "answer", "beams"),
    [(0, 0x82, 794), (1, 0x82, 794), (2, 0x84, 1587), (3, 0x84, 1587), (4, 0x84, 1000)],
)
def test_express_scan_streams_the_modes_capsules(
    lidar: LidarEmulator, mode_id: int, answer: int, beams: int
) -> None:
    async def main() -> list[rplidar.ResponseEvent]:
        async with Host(lidar.port) as host:
            host.decoder.sample_duration_us = lidar.profile.modes[max(mode_id, 1)].us_per_sample
            host.send(rplidar.encode_express_scan(mode_id))
            return await host.collect(0.65)

    events = simloop.run(main(), source=Stepper(lidar))
    assert events[0] == rplidar.Descriptor(
        {0x82: 84, 0x84: 132}[answer], rplidar.SendMode.MULTIPLE, answer
    )
    revs = revolutions(events)
    assert len(revs) >= 3
    for rev in revs:
        assert abs(rev.angles_rad.size - beams) <= 1
        ccw = np.mod(-rev.angles_rad, 2 * math.pi)
        away = np.abs(np.angle(np.exp(1j * ccw))) > 0.02  # off the ramp's step at 0°
        err = np.abs(rev.distances_m - ramp(ccw, 0.0))[away]
        assert np.median(err) < 0.012  # 1 cm noise, quantised
    assert lidar.mode.mode_id == max(mode_id, 1)


def test_unknown_commands_and_modes_are_ignored(lidar: LidarEmulator) -> None:
    requests = [
        rplidar.encode_request(0x83, bytes(33)),  # HQ_SCAN: not an A3 command here
        rplidar.encode_express_scan(9),  # no mode 9
        b"\xa5\x77",  # no command 0x77
        rplidar.encode_request(rplidar.Command.GET_HEALTH),
    ]
    answers = _answers(lidar, requests, 0.2)
    assert answers == [rplidar.DeviceHealth(0, 0)]
    assert not lidar.scanning
    assert lidar.unsupported_requests == 1


def test_the_older_unit_answers_only_the_legacy_commands() -> None:
    emu = LidarEmulator(
        FakeLidarCaster(ramp), LidarEmuParams(profile="A1"), rng=np.random.default_rng(1)
    )
    try:
        answers = _answers(
            emu,
            [
                rplidar.encode_get_acc_board_flag(),
                _conf(rplidar.ConfType.SCAN_MODE_COUNT),
                rplidar.encode_set_motor_pwm(0),  # its motor is on DTR: ignored
                rplidar.encode_request(rplidar.Command.GET_INFO),
                rplidar.encode_request(rplidar.Command.GET_SAMPLERATE),
            ],
        )
        assert answers == [
            rplidar.DeviceInfo(0x18, 1, 20, 0, emu.params.serial_number),
            rplidar.SampleRate(500, 250),
        ]
        assert emu.motor_pwm > 0
        assert emu.profile.baud == 115200
    finally:
        emu.close()


def test_capsule_streams_are_deterministic() -> None:
    def run() -> bytes:
        emu = LidarEmulator(FakeLidarCaster(ramp), rng=np.random.default_rng(7))
        try:
            host = serial.Serial(emu.port, 256000, timeout=0)
            host.write(rplidar.encode_express_scan(3))
            data = bytearray()
            for k in range(1, 120):
                emu.on_step(k * DT_S)
                data += host.read(65536)
            host.close()
            return bytes(data)
        finally:
            emu.close()

    first = run()
    assert len(first) > 8000
    assert first == run()


def test_a_host_at_the_wrong_baud_reads_garbage(lidar: LidarEmulator) -> None:
    async def main() -> rplidar.ResponseDecoder:
        reader, writer = await serial_asyncio_fast.open_serial_connection(
            url=lidar.port, baudrate=115200
        )
        decoder = rplidar.ResponseDecoder()
        writer.write(rplidar.encode_request(rplidar.Command.GET_HEALTH))
        loop = asyncio.get_running_loop()
        end = loop.time() + 0.2
        events: list[rplidar.ResponseEvent] = []
        while (left := end - loop.time()) > 0:
            try:
                events += decoder.feed(await asyncio.wait_for(reader.read(4096), left))
            except TimeoutError:
                break
        writer.close()
        assert not any(isinstance(e, rplidar.DeviceHealth) for e in events)
        return decoder

    simloop.run(main(), source=Stepper(lidar))
    assert rplidar.Command.GET_HEALTH not in [r.command for r in lidar.requests]
