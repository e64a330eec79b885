"""The emulated serial transport: the pty behind a stable path, and the paced wire."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from simbackend.devices.serialpty import SerialPty, resample_uart


@pytest.fixture
def paced() -> Iterator[SerialPty]:
    pty = SerialPty("dev", baud=115200, tx_buffer_bytes=4096)
    yield pty
    pty.close()


def _drain(port: serial.Serial) -> bytes:
    out = bytearray()
    while True:
        chunk = port.read(65536)
        if not chunk:
            return bytes(out)
        out += chunk


@given(st.binary(max_size=64), st.sampled_from([9600, 115200, 256000]))
def test_uart_at_the_same_rate_reads_what_was_sent(data: bytes, baud: int) -> None:
    assert resample_uart(data, baud, baud) == data


@given(st.binary(min_size=1, max_size=64))
def test_uart_at_another_rate_never_reads_clean_bytes(data: bytes) -> None:
    for sender, receiver in ((9600, 115200), (115200, 9600), (256000, 115200)):
        got = resample_uart(data, sender, receiver)
        assert got != data or len(data) == 0
        # A faster receiver sees each sender bit as several of its own: more, not fewer, bytes.
        if receiver > sender:
            assert len(got) >= 1


def test_the_line_carries_baud_over_ten_bytes_a_second(paced: SerialPty) -> None:
    with serial.Serial(paced.port, 115200, timeout=0) as host:
        assert paced.write(bytes(range(256)) * 20, now_s=1.0) == 5120 - 1024
        assert paced.overflow_bytes == 1024  # 4096 fit in the device's buffer
        assert _drain(host) == b""  # nothing has gone out at the instant it was written
        paced.pump(1.01)
        first = _drain(host)
        assert len(first) == 115  # 0.01 s x 11520 bytes/s
        paced.pump(1.5)
        rest = _drain(host)
        assert first + rest == (bytes(range(256)) * 16)[:4096]
        assert paced.tx_pending == 0


def test_an_idle_line_starts_when_written_not_when_last_busy(paced: SerialPty) -> None:
    with serial.Serial(paced.port, 115200, timeout=0) as host:
        paced.write(b"ab", now_s=0.0)
        paced.pump(0.1)
        assert _drain(host) == b"ab"
        paced.write(b"c" * 100, now_s=5.0)  # idle since 0.0002 s: no credit carried over
        paced.pump(5.0 + 50 * 10 / 115200)
        assert len(_drain(host)) == 50


def test_the_host_reads_garbage_at_the_wrong_baud(paced: SerialPty) -> None:
    frame = bytes([0x55, 0x51, 1, 2, 3, 4, 5, 6, 7, 8, 0x0F])
    with serial.Serial(paced.port, 9600, timeout=0) as host:
        assert paced.host_baud() == 9600
        paced.write(frame * 10, now_s=0.0)
        paced.pump(1.0)
        got = _drain(host)
        assert got and frame not in got
    with serial.Serial(paced.port, 115200, timeout=0) as host:
        assert paced.host_baud() == 115200
        paced.write(frame * 10, now_s=2.0)
        paced.pump(3.0)
        assert _drain(host) == frame * 10


def test_the_device_hears_the_host_at_the_line_rate(paced: SerialPty) -> None:
    with serial.Serial(paced.port, 115200, timeout=0) as host:
        assert paced.read(0.0) == b""
        host.write(b"\xff\xaa\x69\x88\xb5" * 100)
        host.flush()
        got = paced.read(0.01)  # 115 bytes fit in 10 ms
        assert len(got) == 115
        got += paced.read(1.0)
        assert got == b"\xff\xaa\x69\x88\xb5" * 100
    with serial.Serial(paced.port, 9600, timeout=0) as host:
        host.write(b"\xff\xaa\x69\x88\xb5")
        host.flush()
        heard = paced.read(2.0) + paced.read(3.0)
        assert heard != b"\xff\xaa\x69\x88\xb5"


def test_the_device_can_switch_its_baud(paced: SerialPty) -> None:
    with serial.Serial(paced.port, 9600, timeout=0) as host:
        paced.device_baud = 9600
        paced.write(b"hello", now_s=0.0)
        paced.pump(1.0)
        assert _drain(host) == b"hello"
    with pytest.raises(ValueError, match="positive"):
        paced.device_baud = 0


def test_bytes_carried_while_no_host_listens_are_lost(paced: SerialPty) -> None:
    paced.write(b"x" * 100, now_s=0.0)
    paced.pump(1.0)
    assert paced.lost_bytes == 100
    assert paced.tx_pending == 0
    assert paced.host_baud() is None


def test_unplug_empties_the_buffers_and_write_loses_bytes(paced: SerialPty) -> None:
    paced.write(b"y" * 10, now_s=0.0)
    paced.unplug()
    assert paced.tx_pending == 0
    assert not os.path.exists(paced.port)
    assert paced.write(b"z" * 5, now_s=1.0) == 0
    assert paced.lost_bytes == 5
    paced.replug()
    assert os.path.exists(paced.port)


def test_a_paced_port_needs_the_time_and_an_unpaced_one_does_not() -> None:
    paced = SerialPty("p", baud=9600)
    unpaced = SerialPty("u")
    try:
        with pytest.raises(ValueError, match="now_s"):
            paced.write(b"x")
        with pytest.raises(ValueError, match="now_s"):
            paced.read()
        with pytest.raises(ValueError, match="unpaced"):
            unpaced.device_baud = 9600
        with serial.Serial(unpaced.port, 9600, timeout=0) as host:
            unpaced.write(b"abc" * 1000)
            assert len(_drain(host)) == 3000  # as fast as the pty takes it
    finally:
        paced.close()
        unpaced.close()
    with pytest.raises(ValueError, match="baud"):
        SerialPty("b", baud=-1)
