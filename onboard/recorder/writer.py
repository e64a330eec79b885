"""The recorder's writer: a thread that takes messages from a bounded queue into MCAP files.

:class:`Recorder` is what the service talks to: :meth:`Recorder.offer` puts one message on the
queue without waiting (a full queue drops the message and counts it), so the control loop
never waits for the disk. The thread builds each message's JSON (from the values the service
handed over: immutable scans, samples, tuples), writes it through the ``mcap`` library's
``Writer``, and every ``chunk_s`` of the robot's clock closes the chunk, flushes and fsyncs the
file: a SIGKILL or a power cut loses at most that last chunk, and the file still reads up to
it (:func:`onboard.recorder.reader.read_messages`).

Rotation: a new file after ``max_file_mb`` or ``max_file_age_s`` (robot clock); after each
file, the oldest ``*.mcap`` files in the directory go until the rest take ``max_total_mb`` or
less. A disk error stops the recording (logged once, counted); it never reaches the service.
Files are named ``snake-<UTC wall time>-<n>.mcap`` so that names sort in recording order.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
from collections import Counter
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from onboard.recorder.params import RecorderParams
from protocol.foxglove import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, encode, schema_text

log = logging.getLogger("onboard.recorder")

Build = Callable[[Any], dict[str, Any]]
_Item = tuple[str, int, Build | None, Any]
_STOP: _Item = ("", 0, None, None)
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
_MB = 1024 * 1024


class McapFiles:
    """The file side (the writer thread's only): one open MCAP file at a time, rotation and
    the bound on the directory. Log times are integer nanoseconds on the robot's clock."""

    def __init__(
        self, params: RecorderParams, directory: Path, metadata: dict[str, dict[str, str]]
    ) -> None:
        self.params = params
        self.directory = directory
        self.metadata = metadata
        self.files: list[Path] = []  # every file this recorder opened, oldest first
        self.deleted: list[Path] = []
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._opened_ns = 0
        self._flushed_ns = 0
        self._seq = 0

    @property
    def current(self) -> Path | None:
        return self.files[-1] if self._writer is not None else None

    def write(self, topic: str, log_ns: int, data: bytes) -> None:
        if self._writer is not None and self._should_rotate(log_ns):
            self.close()
        if self._writer is None:
            self._open(log_ns)
        writer = self._writer
        assert writer is not None
        channel = self._channels.get(topic)
        if channel is None:
            spec = CHANNELS[topic]
            schema_id = writer.register_schema(
                spec.schema_name, SCHEMA_ENCODING, schema_text(spec.schema_name)
            )
            channel = writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
            self._channels[topic] = channel
        writer.add_message(channel, log_time=log_ns, data=data, publish_time=log_ns)
        if log_ns - self._flushed_ns >= round(self.params.chunk_s * 1e9):
            self.flush(log_ns)

    def flush(self, log_ns: int | None = None) -> None:
        """Close the chunk in progress and put it on the disk."""
        if self._writer is None or self._stream is None:
            return
        self._writer.flush()  # type: ignore[no-untyped-call]
        if self.params.fsync:
            os.fsync(self._stream.fileno())
        if log_ns is not None:
            self._flushed_ns = log_ns

    def close(self) -> None:
        """Finish the file (summary, footer) and apply the directory's bound."""
        writer, stream = self._writer, self._stream
        self._writer = self._stream = None
        self._channels = {}
        if writer is not None and stream is not None:
            try:
                writer.finish()  # type: ignore[no-untyped-call]
                stream.flush()
                if self.params.fsync:
                    os.fsync(stream.fileno())
            finally:
                stream.close()
        self._prune()

    def _should_rotate(self, log_ns: int) -> bool:
        if self.params.file is not None or self._stream is None:
            return False
        age_s = (log_ns - self._opened_ns) / 1e9
        return age_s >= self.params.max_file_age_s or (
            self._stream.tell() >= self.params.max_file_mb * _MB
        )

    def _open(self, log_ns: int) -> None:
        if self.params.file is not None:
            path = self.params.file
            path.parent.mkdir(parents=True, exist_ok=True)
        else:
            self.directory.mkdir(parents=True, exist_ok=True)
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
            self._seq += 1
            path = self.directory / f"snake-{stamp}-{self._seq:04d}.mcap"
        stream = path.open("wb")
        writer = Writer(
            stream,
            chunk_size=64 * _MB,  # chunks end by time (chunk_s), not by size
            compression=_COMPRESSION[self.params.compression],
        )
        writer.start(profile="", library="snake-onboard")
        for name, values in self.metadata.items():
            writer.add_metadata(name, values)
        self._stream, self._writer = stream, writer
        self._opened_ns = self._flushed_ns = log_ns
        self.files.append(path)
        log.info("recording to %s", path)

    def _prune(self) -> None:
        if self.params.file is not None:
            return
        bound = self.params.max_total_mb * _MB
        current = self.current
        try:
            found = [
                (p.stat().st_mtime, p.name, p)
                for p in self.directory.glob("*.mcap")
                if p != current
            ]
        except OSError:
            return
        found.sort()
        total = sum(p.stat().st_size for _, _, p in found)
        if current is not None and self._stream is not None:
            total += self._stream.tell()
        for _, _, path in found:
            if total <= bound:
                break
            size = path.stat().st_size
            path.unlink(missing_ok=True)
            self.deleted.append(path)
            total -= size
            log.info("recording %s deleted (the recordings' bound is %.0f MB)", path, bound / _MB)


class Recorder:
    """The service's flight recorder: a bounded queue and a writer thread.

    ``offer(topic, t_s, build, value)`` queues ``build(value)`` (run on the writer thread,
    so it must only read ``value``) for ``topic`` at ``t_s`` (robot clock, seconds).
    ``metadata`` goes into every file (MCAP metadata records: name -> string map).
    """

    def __init__(
        self,
        params: RecorderParams,
        directory: Path,
        metadata: dict[str, dict[str, str]] | None = None,
    ) -> None:
        self.params = params
        self.files = McapFiles(params, directory, metadata or {})
        self._queue: queue.Queue[_Item] = queue.Queue(params.queue_messages)
        self._thread: threading.Thread | None = None
        self.offered = 0
        self.dropped = 0
        self.written: Counter[str] = Counter()
        self.errors = 0
        self.failed: str | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self.failed is None

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
            self._thread.start()

    def offer(self, topic: str, t_s: float, build: Build, value: Any) -> None:
        """Queue one message; never waits. Dropped (and counted) when the queue is full or
        the recorder has stopped on an error."""
        self.offered += 1
        if self.failed is not None or self._thread is None:
            self.dropped += 1
            return
        try:
            self._queue.put_nowait((topic, max(0, round(t_s * 1e9)), build, value))
        except queue.Full:
            self.dropped += 1

    def stop(self, timeout_s: float = 10.0) -> None:
        """Write what is queued, finish the file, stop the thread (waits up to ``timeout_s``
        wall-clock seconds: only at shutdown, after the control loop has stopped)."""
        thread = self._thread
        if thread is None:
            return
        with contextlib.suppress(queue.Full):  # blocks only while the draining queue is full
            self._queue.put(_STOP, timeout=timeout_s)
        thread.join(timeout_s)
        self._thread = None

    def _run(self) -> None:
        while True:
            topic, log_ns, build, value = self._queue.get()
            if build is None:
                break
            if self.failed is not None:
                continue
            try:
                if topic not in CHANNELS:
                    raise ValueError(f"no channel {topic!r}")
                data = encode(build(value))
            except Exception as exc:  # a bad value: drop this one only, never the thread
                self.errors += 1
                log.warning("recorder: %s message not recorded: %s", topic, exc)
                continue
            try:
                self.files.write(topic, log_ns, data)
                self.written[topic] += 1
            except Exception as exc:  # the disk (OSError), or a bug: stop recording, not the robot
                self._fail(f"recording stopped: {exc}")
        try:
            self.files.close()
        except OSError as exc:
            self._fail(f"recording not finished: {exc}")

    def _fail(self, message: str) -> None:
        self.errors += 1
        if self.failed is None:
            self.failed = message
            log.error("recorder: %s", message)
