"""Limits on the uplink's TCP connections, applied before websockets sees a byte of them.

What a hostile or broken peer can hold, and what it costs, is bounded here:

1. **Connections.** At most ``max_connections`` at once (authenticated or not), and at most
   ``max_unauthenticated`` that have not completed ``hello``. Over the second cap the *oldest*
   unauthenticated connection is dropped to admit the new one (an idle flood cannot lock a
   legitimate client out: it would have to open connections faster than the client completes
   its handshake); over the first, the new connection is closed at once.
2. **File descriptors.** The cap is lowered to leave ``fd_reserve`` descriptors of the
   process's soft ``RLIMIT_NOFILE`` free, so a device that reconnects, a map save or the
   executor always finds a descriptor. An ``accept()`` refused for lack of descriptors anyway
   (EMFILE/ENFILE: asyncio pauses the listener for a second and retries) is one rate-limited
   log line, not a traceback each time (:func:`install_accept_handler`).
3. **Time.** A connection must complete its ``hello`` within ``hello_timeout_s`` of the
   accept (the server closes it then with 4001); one that still holds on a second later
   (no HTTP upgrade at all, or a peer that ignores the close) is aborted here.
4. **Bytes per turn.** Each read from a client's socket takes at most ``read_chunk_bytes``,
   so one event-loop iteration parses at most that much of one client's stream (a 256 KiB
   read of small frames is thousands of frame parses in one callback: tens of ms).

A refused connection never reaches websockets: no task, no handshake, no log line per peer.
"""

from __future__ import annotations

import asyncio
import logging
import resource
from collections.abc import Callable
from typing import Any, ClassVar, cast

from websockets.asyncio.server import ServerConnection

log = logging.getLogger("onboard.uplink")

_CLOSE_GRACE_S = 1.0
"""After the hello deadline, how long the server's own close (4001) may take before abort."""


def effective_connection_cap(max_connections: int, fd_reserve: int) -> int:
    """``max_connections`` lowered so that ``fd_reserve`` descriptors of the soft open-file
    limit stay free (at least 1)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return max_connections
    return max(1, min(max_connections, int(soft) - fd_reserve))


class ConnectionGuard:
    """Counts the uplink's connections and enforces the caps and the hello deadline.

    ``clock`` is the event loop's ``time``; ``call_later`` its timer (both the service's loop).
    """

    def __init__(
        self,
        *,
        max_connections: int,
        max_unauthenticated: int,
        hello_timeout_s: float,
        read_chunk_bytes: int,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.max_connections = max_connections
        self.max_unauthenticated = max_unauthenticated
        self.hello_timeout_s = hello_timeout_s
        self.read_chunk_bytes = read_chunk_bytes
        self._loop = loop
        # insertion order is age: the first is the oldest unauthenticated connection
        self._pending: dict[GuardedConnection, asyncio.TimerHandle] = {}
        self._authenticated: set[GuardedConnection] = set()
        self.refused = 0
        """Connections closed at accept because ``max_connections`` were open."""
        self.evicted = 0
        """Unauthenticated connections dropped to admit a newer one."""
        self.expired = 0
        """Connections aborted for holding on past the hello deadline."""
        self.accept_failures = 0
        """``accept()`` calls refused by the kernel (no descriptor left)."""

    @property
    def open(self) -> int:
        return len(self._pending) + len(self._authenticated)

    @property
    def unauthenticated(self) -> int:
        return len(self._pending)

    def admit(self, conn: GuardedConnection) -> bool:
        """A TCP connection was accepted: True to keep it (its deadline starts now)."""
        if len(self._pending) >= self.max_unauthenticated or self.open >= self.max_connections:
            if self._pending:
                self._evict_oldest()
            else:
                self.refused += 1
                return False
        deadline_s = self.hello_timeout_s + _CLOSE_GRACE_S
        self._pending[conn] = self._loop.call_later(deadline_s, self._expire, conn)
        return True

    def authenticated(self, conn: ServerConnection) -> None:
        """``conn`` completed its hello: it no longer counts as unauthenticated."""
        if isinstance(conn, GuardedConnection):
            timer = self._pending.pop(conn, None)
            if timer is not None:
                timer.cancel()
                self._authenticated.add(conn)

    def closed(self, conn: GuardedConnection) -> None:
        timer = self._pending.pop(conn, None)
        if timer is not None:
            timer.cancel()
        self._authenticated.discard(conn)

    def _evict_oldest(self) -> None:
        oldest = next(iter(self._pending))
        self.closed(oldest)
        self.evicted += 1
        oldest.abort_transport()

    def _expire(self, conn: GuardedConnection) -> None:
        if conn in self._pending:
            self.closed(conn)
            self.expired += 1
            conn.abort_transport()


class GuardedConnection(ServerConnection):
    """A websockets ``ServerConnection`` that asks its :class:`ConnectionGuard` at accept.

    Bound to a guard by :func:`connection_class`. A refused connection is aborted before
    websockets starts its handler, and ignores the callbacks asyncio still delivers.
    """

    guard: ClassVar[ConnectionGuard]
    _refused: bool = False

    def hello_deadline_s(self) -> float:
        """Seconds left (event-loop clock) until this connection's hello is due."""
        return max(0.0, self.accepted_s + self.guard.hello_timeout_s - self.loop.time())

    def abort_transport(self) -> None:
        transport = getattr(self, "transport", None)
        if transport is not None:
            transport.abort()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.accepted_s = self.loop.time()
        if not self.guard.admit(self):
            self._refused = True
            cast(asyncio.Transport, transport).abort()
            return
        # The selector transports read ``max_size`` bytes per wake-up (256 KiB by default).
        if hasattr(transport, "max_size"):
            transport.max_size = self.guard.read_chunk_bytes
        super().connection_made(transport)

    def data_received(self, data: bytes) -> None:
        if not self._refused:
            super().data_received(data)

    def eof_received(self) -> None:
        if not self._refused:
            super().eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._refused:
            return
        self.guard.closed(self)
        super().connection_lost(exc)


def connection_class(guard: ConnectionGuard) -> type[GuardedConnection]:
    """A :class:`GuardedConnection` subclass bound to ``guard`` (websockets' ``serve`` takes a
    class for ``create_connection``)."""
    return type("BoundGuardedConnection", (GuardedConnection,), {"guard": guard})


_ACCEPT_EXHAUSTED = "socket.accept() out of system resource"


def install_accept_handler(
    loop: asyncio.AbstractEventLoop, guard: ConnectionGuard, min_interval_s: float = 10.0
) -> Callable[[], None]:
    """Turn asyncio's "accept() out of system resource" report (a traceback per refused
    accept) into one warning per ``min_interval_s``; other reports go to the previous handler.
    Returns a function that restores the previous handler."""
    previous = loop.get_exception_handler()
    last_logged_s = -float("inf")

    def handler(lp: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        nonlocal last_logged_s
        if context.get("message") == _ACCEPT_EXHAUSTED:
            guard.accept_failures += 1
            now = lp.time()
            if now - last_logged_s >= min_interval_s:
                last_logged_s = now
                exc = context.get("exception")
                log.warning(
                    "uplink: accept() refused (%s); %d refusals so far, %d connections open; "
                    "asyncio retries in 1 s",
                    getattr(exc, "strerror", None) or exc,
                    guard.accept_failures,
                    guard.open,
                )
            return
        if previous is not None:
            previous(lp, context)
        else:
            lp.default_exception_handler(context)

    loop.set_exception_handler(handler)

    def restore() -> None:
        if loop.get_exception_handler() is handler:
            loop.set_exception_handler(previous)

    return restore
