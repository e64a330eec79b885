"""The uplink websocket server: handshake, roles, commands, telemetry fan-out.

One connection's life::

    connect -> [hello within hello_timeout_s] -> token, protocol and role checked
            -> welcome (+ full map, current path) -> commands in / telemetry out -> close

Invariants:

1. At most one client holds the operator role; a second operator hello is refused with
   ``operator_busy`` (close 4005) until the first releases or disconnects.
2. ``publish`` never awaits and never blocks: it encodes once and appends to each client's
   bounded queue; a slow client loses its oldest telemetry, never the control loop's time.
3. Every client message gets exactly one reply (``ack`` or ``error``); a bad message never
   closes an authenticated connection. Only the handshake closes with the application codes.
4. Domain errors (``onboard.errors.CommandRejected``) become wire codes in ``_wire_code`` only.
5. Time is the event loop's clock (``loop.time()``) everywhere.
6. What one peer may hold or cost is bounded (``onboard.uplink.guard``): connections and
   unauthenticated ones are capped, ``hello`` is due ``hello_timeout_s`` after the accept,
   each socket read is small, and each client's messages are handled at most at
   ``receive_rate_hz``: a flood from one client slows that client only.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import inspect
import logging
import ssl
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Protocol

from pydantic import JsonValue
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from onboard.aio import wait_for
from onboard.datatypes import OccupancyView
from onboard.errors import (
    CommandRejected,
    ConfigError,
    GoalRejected,
    InvalidParameter,
    InvalidState,
    NotOperator,
)
from onboard.slam import ChangedBlocks
from onboard.uplink.dashboard import load_web_files, make_process_request
from onboard.uplink.flow import QueueItem, RateGate, TelemetryQueue, TokenBucket
from onboard.uplink.guard import (
    ConnectionGuard,
    GuardedConnection,
    connection_class,
    effective_connection_cap,
    install_accept_handler,
)
from onboard.uplink.maptiles import MapChange, MapTiles
from onboard.uplink.params import UplinkParams, load_tokens
from protocol.uplink import (
    Ack,
    CloseCode,
    Command,
    Error,
    ErrorCode,
    Estop,
    GetMap,
    Hello,
    Ping,
    Release,
    Role,
    Telemetry,
    TelemetryKind,
    TelemetryRates,
    UplinkError,
    Welcome,
    encode_message,
    parse_client_message,
)

log = logging.getLogger("onboard.uplink")

CommandResult = dict[str, JsonValue] | None

_ANYONE = (Estop, Ping, GetMap)
"""Commands any authenticated client may send; all others need the operator role."""
_DROPPABLE = frozenset(
    {TelemetryKind.STATUS, TelemetryKind.POSE, TelemetryKind.JOINTS, TelemetryKind.SCAN}
)

# The one place where domain errors become wire codes (most specific class first).
_WIRE_CODES: tuple[tuple[type[CommandRejected], ErrorCode], ...] = (
    (NotOperator, ErrorCode.NOT_OPERATOR),
    (InvalidState, ErrorCode.INVALID_STATE),
    (GoalRejected, ErrorCode.GOAL_REJECTED),
    (InvalidParameter, ErrorCode.INVALID_PARAMETER),
    (CommandRejected, ErrorCode.REJECTED),
)


def _wire_code(exc: CommandRejected) -> ErrorCode:
    for cls, code in _WIRE_CODES:
        if isinstance(exc, cls):
            return code
    return ErrorCode.REJECTED


@dataclass(frozen=True, slots=True)
class ClientInfo:
    """Who sent a command: a connection number, its role, its address and its hello name."""

    client_id: int
    role: Role
    remote: str
    name: str


class RobotPort(Protocol):
    """What the uplink needs from the service; the uplink knows nothing else of the robot."""

    def handle_command(
        self, command: Command, *, client: ClientInfo
    ) -> CommandResult | Awaitable[CommandResult]:
        """Carry a command out and return the ack's result data (or None), or an awaitable of
        it for slow commands (``save_map``; awaited up to ``command_timeout_s``). Raises
        ``onboard.errors.CommandRejected`` subclasses to refuse. Called for every command but
        ``ping``, ``get_map`` and ``release``, which the uplink answers itself; roles are
        already checked. Must be fast when it returns a plain value."""
        ...

    def on_operator_change(self, present: bool) -> None:
        """An operator took control (True) or released it / disconnected (False)."""
        ...


@dataclass(frozen=True, slots=True)
class UplinkCounters:
    """Totals since start (``clients`` and ``operator_present`` are current)."""

    connections: int
    handshake_failures: int
    clients: int
    operator_present: bool
    messages_received: int
    commands_acked: int
    commands_refused: int
    telemetry_sent: int
    telemetry_dropped: int


@dataclass(eq=False)
class _Client:
    info: ClientInfo
    ws: ServerConnection
    queue: TelemetryQueue
    gates: dict[TelemetryKind, RateGate]
    bucket: TokenBucket
    intake: TokenBucket
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    send_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    map_version: int | None = None  # the map version this client holds; None: none
    map_due: bool = False


class UplinkServer:
    """The robot's websocket server. ``await serve()`` runs it until cancelled."""

    def __init__(
        self,
        params: UplinkParams,
        robot: RobotPort,
        *,
        link_loss_timeout_s: float | None = None,
    ) -> None:
        self.params = params
        self.link_loss_timeout_s = link_loss_timeout_s
        """What ``welcome`` announces: how long a silent operator may leave the robot moving
        (the service enforces it; None: the robot carries on)."""
        self._robot = robot
        self._tokens: tuple[bytes, ...] = ()
        self._clients: list[_Client] = []
        self._operator: _Client | None = None
        self._next_id = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._map = MapTiles(params.map_tile_cells)
        self._last_path: str | None = None
        self._started_s = 0.0
        self.operator_last_seen_s: float | None = None
        """Loop time of the operator's last message (None before any operator spoke)."""
        self._connections = 0
        self._handshake_failures = 0
        self._received = 0
        self._acked = 0
        self._refused = 0
        self._sent = 0
        self._dropped_closed = 0
        self.guard: ConnectionGuard | None = None
        """The connection limits while serving (their counters: refused, evicted, ...)."""

    # ------------------------------------------------------------------ public API

    def counters(self) -> UplinkCounters:
        """A snapshot of the counters."""
        return UplinkCounters(
            connections=self._connections,
            handshake_failures=self._handshake_failures,
            clients=len(self._clients),
            operator_present=self._operator is not None,
            messages_received=self._received,
            commands_acked=self._acked,
            commands_refused=self._refused,
            telemetry_sent=self._sent,
            telemetry_dropped=self._dropped_closed + sum(c.queue.dropped for c in self._clients),
        )

    @property
    def clients(self) -> list[ClientInfo]:
        return [c.info for c in self._clients]

    def wants(self, kind: TelemetryKind) -> bool:
        """Whether a ``kind`` message published now would reach a client (one is connected and
        its rate gate for the stream is due); consumes nothing. Publishers ask first so as not
        to build messages the gates would drop (pose and joints are offered every control
        tick, a scan every revolution)."""
        if not self._clients or self._loop is None:
            return False
        now = self._loop.time()
        for client in self._clients:
            gate = client.gates.get(kind)
            if gate is None or gate.due(now):
                return True
        return False

    def publish(self, message: Telemetry) -> None:
        """Queue a telemetry message for every client whose rate for its stream allows it.

        Non-blocking. ``status``, ``pose``, ``joints`` and ``scan`` are thinned to the
        configured rates per client; ``path`` and ``event`` go to everyone (the last path is
        also sent to clients that connect later). Use ``publish_map`` for the map.
        """
        kind = TelemetryKind(message.type)
        if kind is TelemetryKind.MAP:
            raise ValueError("publish the map with publish_map(view)")
        text: str | None = None
        if kind is TelemetryKind.PATH:
            text = self._last_path = encode_message(message)
        if not self._clients or self._loop is None:
            return
        now = self._loop.time()
        droppable = kind in _DROPPABLE
        for client in self._clients:
            gate = client.gates.get(kind)
            if gate is not None and not gate.admit(now):
                continue
            if text is None:
                text = encode_message(message)
            client.queue.push(QueueItem(kind, text, droppable))
            client.wake.set()

    def publish_map(self, view: OccupancyView, change: MapChange | None = None) -> None:
        """Take the latest map; changed tiles go out at ``map_rate_hz``. Non-blocking.

        ``change``, from :meth:`prepare_map` on the same view, saves finding the changed tiles
        here.
        """
        try:
            if change is not None:
                self._map.apply(change)
            else:
                self._map.update(view)
        except ValueError as exc:
            log.warning("map not published: %s", exc)

    def prepare_map(
        self,
        view: OccupancyView,
        changed_blocks: Callable[[int], ChangedBlocks] | None = None,
    ) -> MapChange | None:
        """The tiles a new map changed (for a worker thread, one call at a time; the answer
        goes to :meth:`publish_map` in the loop's thread, every one in order).
        ``changed_blocks(since_version)``: the SLAM's changed blocks, so that only the tiles
        they touch are looked at (``MapTiles.diff``). None for a map the uplink cannot send
        (logged)."""
        try:
            return self._map.diff(view, changed_blocks)
        except ValueError as exc:
            log.warning("map not published: %s", exc)
            return None

    async def serve(self, started: Callable[[int], None] | None = None) -> None:
        """Listen until cancelled; ``started(port)`` is called once bound (port 0: any free).

        Raises ``onboard.errors.ConfigError`` for a bad token file or TLS files.
        """
        self._tokens = load_tokens(self.params.token_file)
        ssl_context = self._ssl_context()
        self._loop = asyncio.get_running_loop()
        self._started_s = self._loop.time()
        guard, restore_handler = self._start_guard(self._loop)
        try:
            await self._serve_guarded(guard, ssl_context, started)
        finally:
            restore_handler()

    def _start_guard(
        self, loop: asyncio.AbstractEventLoop
    ) -> tuple[ConnectionGuard, Callable[[], None]]:
        """The connection limits for this server (``onboard.uplink.guard``)."""
        p = self.params
        cap = effective_connection_cap(p.max_connections, p.fd_reserve)
        if cap < p.max_connections:
            log.warning(
                "uplink: at most %d connections (not %d): the open-file limit leaves %d "
                "descriptors in reserve",
                cap,
                p.max_connections,
                p.fd_reserve,
            )
        self.guard = ConnectionGuard(
            max_connections=cap,
            max_unauthenticated=min(cap, p.max_unauthenticated),
            hello_timeout_s=p.hello_timeout_s,
            read_chunk_bytes=p.read_chunk_bytes,
            loop=loop,
        )
        return self.guard, install_accept_handler(loop, self.guard)

    async def _serve_guarded(
        self,
        guard: ConnectionGuard,
        ssl_context: ssl.SSLContext | None,
        started: Callable[[int], None] | None,
    ) -> None:
        p = self.params
        async with serve(
            self._connection,
            p.host,
            p.port,
            create_connection=connection_class(guard),
            ssl=ssl_context,
            max_size=p.max_frame_bytes,
            max_queue=16,
            ping_interval=p.ping_interval_s,
            ping_timeout=p.ping_timeout_s,
            open_timeout=p.open_timeout_s,
            close_timeout=p.close_timeout_s,
            compression="deflate" if p.permessage_deflate else None,
            process_request=self._http_hook(),
        ) as server:
            port = int(next(iter(server.sockets)).getsockname()[1])
            log.info("uplink listening on %s:%d%s", p.host, port, " (TLS)" if ssl_context else "")
            if started is not None:
                started(port)
            await self._map_ticker()

    # ------------------------------------------------------------------ internals

    def _http_hook(self) -> Callable[[ServerConnection, Request], Response | None] | None:
        """The dashboard's files over plain HTTP on this port (``onboard.uplink.dashboard``),
        or None when ``dashboard`` is off: every request is then a WebSocket handshake."""
        if not self.params.dashboard:
            return None
        return make_process_request(load_web_files())

    def _ssl_context(self) -> ssl.SSLContext | None:
        if self.params.tls_cert_file is None or self.params.tls_key_file is None:
            return None
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        try:
            context.load_cert_chain(self.params.tls_cert_file, self.params.tls_key_file)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError(f"uplink TLS certificate or key unusable: {exc}") from None
        return context

    async def _map_ticker(self) -> None:
        """Every 1/map_rate_hz: mark a map due for clients whose map is behind."""
        assert self._loop is not None
        period_s = 1.0 / self.params.map_rate_hz
        t0 = self._loop.time()
        k = 0
        while True:
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period_s - self._loop.time()))
            if not self._map.available:
                continue
            for client in self._clients:
                if client.map_version is None or client.map_version < self._map.version:
                    client.map_due = True
                    client.wake.set()

    async def _connection(self, ws: ServerConnection) -> None:
        self._connections += 1
        client = await self._handshake(ws)
        if client is None:
            return
        sender = asyncio.get_running_loop().create_task(self._sender(client))
        try:
            await self._receive(client)
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
            self._unregister(client)

    async def _handshake(self, ws: ServerConnection) -> _Client | None:
        p = self.params
        # hello is due hello_timeout_s after the accept (the upgrade counts against it)
        due_s = ws.hello_deadline_s() if isinstance(ws, GuardedConnection) else p.hello_timeout_s
        try:
            raw = await wait_for(ws.recv(), due_s)
        except TimeoutError:
            self._handshake_failures += 1
            await ws.close(CloseCode.HELLO_TIMEOUT, f"no hello within {p.hello_timeout_s:g} s")
            return None
        except ConnectionClosed:
            return None
        try:
            hello = parse_client_message(raw, max_bytes=p.max_message_bytes)
        except UplinkError as exc:
            close = (
                CloseCode.UNSUPPORTED_PROTOCOL
                if exc.code is ErrorCode.UNSUPPORTED_PROTOCOL
                else CloseCode.HANDSHAKE_FAILED
            )
            await self._refuse(ws, exc.code, exc.message, close, exc.field)
            return None
        if not isinstance(hello, Hello):
            await self._refuse(
                ws,
                ErrorCode.HANDSHAKE_REQUIRED,
                f"the first message must be hello, not {hello.type}",
                CloseCode.HANDSHAKE_FAILED,
            )
            return None
        if not self._token_ok(hello.token):
            await self._refuse(
                ws, ErrorCode.AUTH_FAILED, "wrong token", CloseCode.AUTH_FAILED, "token"
            )
            return None
        if hello.role is Role.OPERATOR and self._operator is not None:
            await self._refuse(
                ws,
                ErrorCode.OPERATOR_BUSY,
                f"client {self._operator.info.client_id} ({self._operator.info.name or 'unnamed'})"
                " holds control; connect as observer or wait until it releases",
                CloseCode.OPERATOR_BUSY,
                "role",
            )
            return None
        return await self._register(ws, hello)

    def _token_ok(self, token: str) -> bool:
        given = token.encode()
        ok = False
        for expected in self._tokens:  # compare with every token: no early exit
            ok |= hmac.compare_digest(given, expected)
        return ok

    async def _refuse(
        self,
        ws: ServerConnection,
        code: ErrorCode,
        message: str,
        close: CloseCode,
        field_name: str | None = None,
    ) -> None:
        self._handshake_failures += 1
        log.info("uplink handshake refused (%s): %s", code.value, message)
        with contextlib.suppress(ConnectionClosed):
            await ws.send(
                encode_message(Error(code=code, message=message[:1000], field=field_name))
            )
        await ws.close(close, code.value)

    async def _register(self, ws: ServerConnection, hello: Hello) -> _Client | None:
        assert self._loop is not None
        p = self.params
        now = self._loop.time()
        self._next_id += 1
        remote = ws.remote_address
        info = ClientInfo(
            client_id=self._next_id,
            role=hello.role,
            remote=f"{remote[0]}:{remote[1]}" if remote else "?",
            name=hello.client_name,
        )
        gates = {
            TelemetryKind.STATUS: RateGate(p.status_rate_hz),
            TelemetryKind.POSE: RateGate(p.pose_rate_hz),
            TelemetryKind.JOINTS: RateGate(p.joints_rate_hz),
            TelemetryKind.SCAN: RateGate(p.scan_rate_hz),
        }
        client = _Client(
            info=info,
            ws=ws,
            queue=TelemetryQueue(p.queue_depth),
            gates=gates,
            bucket=TokenBucket(p.command_rate_limit_hz, p.command_burst, now),
            intake=TokenBucket(p.receive_rate_hz, p.receive_burst, now),
        )
        welcome = Welcome(
            robot_name=p.robot_name,
            joint_count=p.joint_count,
            role=hello.role,
            server_time_s=max(0.0, now),
            max_message_bytes=p.max_message_bytes,
            command_rate_limit_hz=p.command_rate_limit_hz,
            rates=TelemetryRates(
                status_hz=p.status_rate_hz,
                pose_hz=p.pose_rate_hz,
                joints_hz=p.joints_rate_hz,
                scan_hz=p.scan_rate_hz,
                map_hz=p.map_rate_hz,
            ),
            command_burst=p.command_burst,
            hello_timeout_s=p.hello_timeout_s,
            link_loss_timeout_s=self.link_loss_timeout_s,
        )
        self._clients.append(client)
        if self.guard is not None:
            self.guard.authenticated(ws)
        if hello.role is Role.OPERATOR:
            self._operator = client
            self.operator_last_seen_s = now
        try:
            await ws.send(encode_message(welcome))
        except ConnectionClosed:
            self._unregister(client)
            return None
        log.info("uplink client %d (%s) connected as %s", info.client_id, info.remote, info.role)
        if client is self._operator:
            self._notify_operator(True)
        if self._last_path is not None:
            client.queue.push(QueueItem(TelemetryKind.PATH, self._last_path, False))
        client.map_due = self._map.available
        client.wake.set()
        return client

    def _unregister(self, client: _Client) -> None:
        if client not in self._clients:
            return
        self._clients.remove(client)
        self._dropped_closed += client.queue.dropped
        log.info("uplink client %d disconnected", client.info.client_id)
        if self._operator is client:
            self._operator = None
            self._notify_operator(False)

    def _notify_operator(self, present: bool) -> None:
        try:
            self._robot.on_operator_change(present)
        except Exception:
            log.exception("on_operator_change(%s) failed", present)

    async def _receive(self, client: _Client) -> None:
        assert self._loop is not None
        try:
            async for raw in client.ws:
                self._received += 1
                now = self._loop.time()
                if client is self._operator:
                    self.operator_last_seen_s = now
                reply = await self._reply(client, raw, now)
                if isinstance(reply, Ack):
                    self._acked += 1
                else:
                    self._refused += 1
                    self._journal_refusal(client, reply)
                async with client.send_lock:
                    await client.ws.send(encode_message(reply))
                await self._pace_intake(client)
        except ConnectionClosed:
            pass

    def _journal_refusal(self, client: _Client, reply: Error) -> None:
        """Every refused command goes to the journal (rate-limited there, onboard.journal)."""
        info = client.info
        fields = {
            "event": "refusal",
            "code": reply.code.value,
            "client": info.client_id,
            "remote": info.remote,
            "role": info.role.value,
        }
        log.warning("uplink refused a message: %s", reply.message, extra={"fields": fields})

    async def _pace_intake(self, client: _Client) -> None:
        """Yield after each message (a flood of buffered messages must not hold the loop),
        and wait for the client's intake bucket (``receive_rate_hz``): a client that sends
        faster waits, its messages stay in its socket, and the loop spends no more on it."""
        assert self._loop is not None
        await asyncio.sleep(0)
        now = self._loop.time()
        if not client.intake.take(now):
            await asyncio.sleep(client.intake.seconds_to_token(now))
            client.intake.take(self._loop.time())

    async def _reply(self, client: _Client, raw: str | bytes, now: float) -> Ack | Error:
        try:
            msg = parse_client_message(raw, max_bytes=self.params.max_message_bytes)
        except UplinkError as exc:
            return Error(
                id=exc.message_id, code=exc.code, message=exc.message[:1000], field=exc.field
            )
        if isinstance(msg, Hello):
            return Error(code=ErrorCode.REJECTED, message="already authenticated; hello only once")
        if not isinstance(msg, Estop) and not client.bucket.take(now):
            return Error(
                id=msg.id,
                code=ErrorCode.RATE_LIMITED,
                message=f"over {self.params.command_rate_limit_hz:g} commands/s; slow down",
            )
        if not isinstance(msg, _ANYONE) and client is not self._operator:
            return Error(
                id=msg.id,
                code=ErrorCode.NOT_OPERATOR,
                message=f"{msg.type} needs the operator role",
            )
        if isinstance(msg, Ping):
            return Ack(id=msg.id, result={"server_time_s": now})
        if isinstance(msg, GetMap):
            if not self._map.available:
                return Error(id=msg.id, code=ErrorCode.UNAVAILABLE, message="no map yet")
            client.map_version = None
            client.map_due = True
            client.wake.set()
            return Ack(id=msg.id, result={"version": self._map.version})
        if isinstance(msg, Release):
            self._release(client)
            return Ack(id=msg.id, result={"role": Role.OBSERVER.value})
        return await self._robot_command(client, msg)

    def _release(self, client: _Client) -> None:
        info = client.info
        client.info = ClientInfo(info.client_id, Role.OBSERVER, info.remote, info.name)
        self._operator = None
        self._notify_operator(False)

    async def _robot_command(self, client: _Client, msg: Command) -> Ack | Error:
        try:
            result = self._robot.handle_command(msg, client=client.info)
            if inspect.isawaitable(result):
                result = await wait_for(result, self.params.command_timeout_s)
        except CommandRejected as exc:
            return Error(id=msg.id, code=_wire_code(exc), message=exc.reason[:1000] or msg.type)
        except TimeoutError:
            return Error(
                id=msg.id,
                code=ErrorCode.INTERNAL,
                message=f"{msg.type} did not finish within {self.params.command_timeout_s:g} s",
            )
        except Exception as exc:
            log.exception("command %s failed", msg.type)
            return Error(
                id=msg.id,
                code=ErrorCode.INTERNAL,
                message=f"{msg.type} failed: {type(exc).__name__}: {exc}"[:1000],
            )
        try:
            return Ack(id=msg.id, result=result)
        except ValueError as exc:
            log.error("command %s returned a result that is not JSON data: %s", msg.type, exc)
            return Ack(id=msg.id)

    async def _sender(self, client: _Client) -> None:
        """Drain one client's queue to its socket; the map goes after the queued telemetry."""
        assert self._loop is not None
        try:
            while True:
                await client.wake.wait()
                client.wake.clear()
                while len(client.queue):
                    item = client.queue.pop()
                    async with client.send_lock:
                        await client.ws.send(item.text)
                    self._sent += 1
                if client.map_due:
                    client.map_due = False
                    await self._send_map(client)
        except ConnectionClosed:
            pass

    async def _send_map(self, client: _Client) -> None:
        assert self._loop is not None
        if not self._map.available:
            return
        message, frames = self._map.build(client.map_version, self._loop.time())
        client.map_version = message.version
        if not message.full and not message.tiles:
            return
        async with client.send_lock:
            await client.ws.send(encode_message(message))
            for frame in frames:
                await client.ws.send(frame)
        self._sent += 1
