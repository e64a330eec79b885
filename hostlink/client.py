"""The host's asyncio client of the robot's uplink (protocol: ``protocol.uplink``).

Usage::

    async with RobotClient("ws://robot:8765/", token, Role.OPERATOR) as robot:
        await robot.set_goal(2.0, 1.0)
        async for msg in robot.telemetry(kinds={TelemetryKind.EVENT}):
            ...

Errors::

    HostlinkError
    ├── RobotUnreachable     no connection after every retry
    ├── HandshakeRefused     the robot refused the hello (code, close_code)
    ├── CommandError         the robot answered a command with an error (code, message, field)
    └── ConnectionLost       the link dropped while a command waited for its reply

The client reconnects automatically (``reconnect=True``) with exponential backoff and redoes
the handshake; commands waiting when the link drops raise ``ConnectionLost``. Times measured
here (round trips) are on the host's event-loop clock, seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import ssl
from collections.abc import Iterable
from types import TracebackType
from typing import Any, Self

from pydantic import BaseModel, JsonValue
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI

from hostlink.mapstate import MapAssembler, MapSnapshot
from protocol.uplink import (
    MAX_SERVER_MESSAGE_BYTES,
    Ack,
    Cancel,
    CommandMode,
    Error,
    ErrorCode,
    Estop,
    GetMap,
    Hello,
    MapMessage,
    Ping,
    Release,
    ReleaseEstop,
    Resume,
    Role,
    SaveMap,
    SetGait,
    SetGoal,
    SetMode,
    SetSteering,
    Stop,
    TelemetryKind,
    UplinkError,
    Welcome,
    encode_message,
    parse_server_message,
)

log = logging.getLogger("hostlink.client")

Result = dict[str, JsonValue] | None


class HostlinkError(Exception):
    """Base of the client's errors."""


class RobotUnreachable(HostlinkError):
    """No websocket connection to the robot could be made."""


class HandshakeRefused(HostlinkError):
    """The robot refused the hello: ``code`` (ErrorCode or None), ``close_code``."""

    def __init__(self, message: str, code: ErrorCode | None, close_code: int | None) -> None:
        super().__init__(message)
        self.code = code
        self.close_code = close_code


class CommandError(HostlinkError):
    """The robot refused a command: ``code``, ``message`` and the offending ``field``."""

    def __init__(self, code: ErrorCode, message: str, field: str | None = None) -> None:
        super().__init__(f"{code.value}: {message}" + (f" (field {field})" if field else ""))
        self.code = code
        self.message = message
        self.field = field


class ConnectionLost(HostlinkError):
    """The link to the robot dropped before the reply arrived."""


class RobotClient:
    """A connection to the robot with handshake, commands, telemetry and reconnection.

    ``retries`` connection attempts are made at start (and after each drop when
    ``reconnect``), waiting ``retry_delay_s`` doubling up to ``max_retry_delay_s``.
    ``latest`` maps each telemetry kind to its newest message; ``map`` holds the assembled map.
    """

    def __init__(
        self,
        url: str,
        token: str,
        role: Role = Role.OBSERVER,
        *,
        name: str = "snake-host",
        retries: int = 3,
        retry_delay_s: float = 0.2,
        max_retry_delay_s: float = 5.0,
        reconnect: bool = True,
        open_timeout_s: float = 5.0,
        command_timeout_s: float = 10.0,
        ping_interval_s: float | None = None,
        heartbeat_s: float | None = 2.0,
        ssl_context: ssl.SSLContext | None = None,
        max_message_bytes: int = MAX_SERVER_MESSAGE_BYTES,
        queue_depth: int = 256,
    ) -> None:
        self.url = url
        self._token = token
        self.role = role
        self._name = name
        self._retries = max(1, retries)
        self._retry_delay_s = retry_delay_s
        self._max_retry_delay_s = max_retry_delay_s
        self._reconnect = reconnect
        self._open_timeout_s = open_timeout_s
        self._command_timeout_s = command_timeout_s
        self._ping_interval_s = ping_interval_s
        self._heartbeat_s = heartbeat_s
        self._heartbeat: asyncio.Task[None] | None = None
        self._ssl = ssl_context
        self._max_bytes = max_message_bytes
        self._queue_depth = queue_depth
        self._ids = itertools.count(1)
        self._ws: ClientConnection | None = None
        self._reader: asyncio.Task[None] | None = None
        self._pending: dict[int | str, asyncio.Future[Ack]] = {}
        self._subscribers: list[tuple[frozenset[TelemetryKind] | None, asyncio.Queue[Any]]] = []
        self._connected = asyncio.Event()
        self._closed = False
        self.welcome: Welcome | None = None
        self.latest: dict[TelemetryKind, BaseModel] = {}
        self.map = MapAssembler()
        self.messages_received = 0
        self.reconnects = 0
        self.protocol_errors = 0

    # ------------------------------------------------------------------ lifecycle

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def connect(self) -> None:
        """Connect and shake hands (with retries); raises RobotUnreachable / HandshakeRefused."""
        self._closed = False
        await self._open_with_retries()
        loop = asyncio.get_running_loop()
        self._reader = loop.create_task(self._read_loop())
        if self._heartbeat_s is not None:
            self._heartbeat = loop.create_task(self._heartbeat_loop(self._heartbeat_s))

    async def _heartbeat_loop(self, period_s: float) -> None:
        """While this client holds the operator role, ping every ``period_s``: the robot
        stops when its operator falls silent (``service.link_loss_timeout_s``)."""
        while True:
            await asyncio.sleep(period_s)
            if self.role is not Role.OPERATOR or not self.connected:
                continue
            with contextlib.suppress(HostlinkError, TimeoutError):
                await self.ping()

    async def close(self) -> None:
        self._closed = True
        if self._heartbeat is not None:
            self._heartbeat.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat
            self._heartbeat = None
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None
        if self._ws is not None:
            with contextlib.suppress(Exception):
                await self._ws.close()
            self._ws = None
        self._fail_pending(ConnectionLost("client closed"))
        self._end_subscribers()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self, timeout_s: float) -> None:
        """Wait until the link is up (after a reconnect); raises TimeoutError."""
        # asyncio.timeout, not wait_for: Python 3.11's wait_for can lose a cancellation
        async with asyncio.timeout(timeout_s):
            await self._connected.wait()

    async def _open_with_retries(self) -> None:
        delay_s = self._retry_delay_s
        last: Exception | None = None
        for attempt in range(self._retries):
            if attempt:
                await asyncio.sleep(delay_s)
                delay_s = min(2.0 * delay_s, self._max_retry_delay_s)
            try:
                await self._open_once()
                return
            except HandshakeRefused:
                raise
            except (OSError, TimeoutError, InvalidHandshake, ConnectionClosed) as exc:
                last = exc
                log.debug("connect to %s failed: %s", self.url, exc)
        raise RobotUnreachable(f"cannot reach the robot at {self.url}: {_describe(last)}")

    async def _open_once(self) -> None:
        try:
            ws = await connect(
                self.url,
                ssl=self._ssl,
                open_timeout=self._open_timeout_s,
                ping_interval=self._ping_interval_s,
                max_size=self._max_bytes,
                max_queue=64,
                compression=None,
                proxy=None,
            )
        except InvalidURI as exc:
            raise RobotUnreachable(f"bad robot URL {self.url!r}: {exc}") from None
        try:
            hello = Hello(token=self._token, role=self.role, client_name=self._name[:64])
            await ws.send(encode_message(hello))
            async with asyncio.timeout(self._open_timeout_s):
                raw = await ws.recv()
            reply = parse_server_message(raw, max_bytes=self._max_bytes)
        except ConnectionClosed as exc:
            await ws.close()
            raise HandshakeRefused(
                f"robot closed the connection during the handshake: {exc}",
                None,
                exc.rcvd.code if exc.rcvd else None,
            ) from None
        except (UplinkError, TimeoutError) as exc:
            await ws.close()
            raise HandshakeRefused(f"bad handshake reply: {exc}", None, None) from None
        if isinstance(reply, Error):
            await ws.close()
            raise HandshakeRefused(
                f"robot refused: {reply.code.value}: {reply.message}", reply.code, None
            )
        if not isinstance(reply, Welcome):
            await ws.close()
            raise HandshakeRefused(f"expected welcome, got {reply.type}", None, None)
        self._ws = ws
        self.welcome = reply
        self.role = reply.role
        self._connected.set()

    # ------------------------------------------------------------------ reading

    async def _read_loop(self) -> None:
        while True:
            ws = self._ws
            if ws is not None:
                try:
                    async for raw in ws:
                        self._dispatch(raw)
                except ConnectionClosed:
                    pass
            self._connected.clear()
            self._fail_pending(ConnectionLost("the link to the robot dropped"))
            if self._closed or not self._reconnect:
                self._end_subscribers()
                return
            self.reconnects += 1
            try:
                await self._open_with_retries_forever()
            except HandshakeRefused as exc:
                log.error("reconnect refused: %s", exc)
                self._end_subscribers()
                return

    async def _open_with_retries_forever(self) -> None:
        while True:
            try:
                await self._open_with_retries()
                return
            except RobotUnreachable as exc:
                log.info("%s; retrying", exc)

    def _dispatch(self, raw: str | bytes) -> None:
        self.messages_received += 1
        if isinstance(raw, bytes):
            try:
                self.map.apply_frame(raw)
            except UplinkError as exc:
                self.protocol_errors += 1
                log.warning("bad map frame: %s", exc)
            return
        try:
            msg = parse_server_message(raw, max_bytes=self._max_bytes)
        except UplinkError as exc:
            self.protocol_errors += 1
            log.warning("bad message from the robot: %s", exc)
            return
        if isinstance(msg, Ack | Error):
            self._resolve(msg)
            return
        if isinstance(msg, Welcome):
            return
        if isinstance(msg, MapMessage):
            try:
                self.map.apply_message(msg)
            except UplinkError as exc:
                self.protocol_errors += 1
                log.warning("bad map message: %s", exc)
        kind = TelemetryKind(msg.type)
        self.latest[kind] = msg
        for kinds, queue in self._subscribers:
            if kinds is None or kind in kinds:
                if queue.full():
                    queue.get_nowait()
                queue.put_nowait(msg)

    def _resolve(self, msg: Ack | Error) -> None:
        if isinstance(msg, Error) and msg.id is None:
            self.protocol_errors += 1
            log.warning("robot error without id: %s: %s", msg.code.value, msg.message)
            return
        future = self._pending.pop(msg.id, None) if msg.id is not None else None
        if future is None or future.done():
            return
        if isinstance(msg, Ack):
            future.set_result(msg)
        else:
            future.set_exception(CommandError(msg.code, msg.message, msg.field))

    def _fail_pending(self, exc: Exception) -> None:
        pending, self._pending = self._pending, {}
        for future in pending.values():
            if not future.done():
                future.set_exception(exc)

    def _end_subscribers(self) -> None:
        for _, queue in self._subscribers:
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(None)

    def telemetry(self, kinds: Iterable[TelemetryKind | str] | None = None) -> Subscription:
        """Telemetry messages as they arrive (``kinds`` to filter), from the moment of this
        call; iterate with ``async for``; ends when the client closes. A slow consumer loses
        the oldest messages beyond ``queue_depth``."""
        wanted = None if kinds is None else frozenset(TelemetryKind(k) for k in kinds)
        return Subscription(self, wanted, self._queue_depth)

    def map_snapshot(self) -> MapSnapshot | None:
        return self.map.snapshot()

    # ------------------------------------------------------------------ commands

    async def send_command(self, command: BaseModel) -> Result:
        """Send a command (its ``id`` is set here) and return the ack's result; raises
        CommandError, ConnectionLost or TimeoutError."""
        if not self._connected.is_set() or self._ws is None:
            raise ConnectionLost("not connected to the robot")
        command_id = next(self._ids)
        msg = command.model_copy(update={"id": command_id})
        future: asyncio.Future[Ack] = asyncio.get_running_loop().create_future()
        self._pending[command_id] = future
        try:
            await self._ws.send(encode_message(msg))
            async with asyncio.timeout(self._command_timeout_s):
                ack = await future
        except ConnectionClosed:
            raise ConnectionLost("the link to the robot dropped") from None
        finally:
            self._pending.pop(command_id, None)
        return ack.result

    async def set_goal(self, x_m: float, y_m: float, yaw_deg: float | None = None) -> Result:
        return await self.send_command(SetGoal(id=0, x_m=x_m, y_m=y_m, yaw_deg=yaw_deg))

    async def cancel(self) -> Result:
        return await self.send_command(Cancel(id=0))

    async def stop(self) -> Result:
        return await self.send_command(Stop(id=0))

    async def estop(self) -> Result:
        return await self.send_command(Estop(id=0))

    async def release_estop(self) -> Result:
        return await self.send_command(ReleaseEstop(id=0))

    async def set_mode(self, mode: CommandMode | str, *, return_home: bool | None = None) -> Result:
        """Switch mode; ``return_home`` only with ``explore`` (back to the start when done)."""
        return await self.send_command(
            SetMode(id=0, mode=CommandMode(mode), return_home=return_home)
        )

    async def set_gait(
        self,
        amplitude_deg: float | None = None,
        temporal_freq_radps: float | None = None,
        spatial_freq_rad: float | None = None,
    ) -> Result:
        return await self.send_command(
            SetGait(
                id=0,
                amplitude_deg=amplitude_deg,
                temporal_freq_radps=temporal_freq_radps,
                spatial_freq_rad=spatial_freq_rad,
            )
        )

    async def set_steering(
        self,
        k_p: float | None = None,
        k_d_s: float | None = None,
        u_lim_deg: float | None = None,
        r_los_m: float | None = None,
        r_ac_m: float | None = None,
    ) -> Result:
        return await self.send_command(
            SetSteering(
                id=0, k_p=k_p, k_d_s=k_d_s, u_lim_deg=u_lim_deg, r_los_m=r_los_m, r_ac_m=r_ac_m
            )
        )

    async def get_map(self) -> Result:
        return await self.send_command(GetMap(id=0))

    async def save_map(self, name: str | None = None) -> Result:
        return await self.send_command(SaveMap(id=0, name=name))

    async def release(self) -> Result:
        result = await self.send_command(Release(id=0))
        self.role = Role.OBSERVER
        return result

    async def resume(self) -> Result:
        return await self.send_command(Resume(id=0))

    async def ping(self) -> float:
        """Round-trip time of a ping, seconds (host loop clock)."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await self.send_command(Ping(id=0))
        return loop.time() - t0


class Subscription:
    """An async iterator over telemetry; registered with the client when created."""

    def __init__(
        self, client: RobotClient, kinds: frozenset[TelemetryKind] | None, depth: int
    ) -> None:
        self._client = client
        self._queue: asyncio.Queue[Any] = asyncio.Queue(depth)
        self._entry = (kinds, self._queue)
        client._subscribers.append(self._entry)
        if client._closed:
            self._queue.put_nowait(None)

    def __aiter__(self) -> Self:
        return self

    async def __anext__(self) -> BaseModel:
        msg = await self._queue.get()
        if msg is None:
            self.close()
            raise StopAsyncIteration
        assert isinstance(msg, BaseModel)
        return msg

    def close(self) -> None:
        """Stop receiving (also done when the iteration ends)."""
        with contextlib.suppress(ValueError):
            self._client._subscribers.remove(self._entry)


def _describe(exc: Exception | None) -> str:
    if exc is None:
        return "no attempt made"
    if isinstance(exc, TimeoutError):
        return "timed out"
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc) or type(exc).__name__
