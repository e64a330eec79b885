"""The simulation rig in a process of its own, as the hardware is to the robot's computer.

On the robot the LiDAR, the IMU and the FPGA are other machines: the service's process holds
none of their work. A :class:`simbackend.rig.SimRig` stepped by a thread inside the service's
process is not that: its physics and ray casts hold the interpreter lock while the event loop
waits (``bench/service.py`` measured ~3.5 ms p99 tick lateness with the rig in a thread, ~1 ms
with it in another process). :class:`RigProcess` runs the rig, paced to the wall clock, in a
child process and hands the service what it needs to reach the emulated devices the way it
reaches real ones:

- the LiDAR and IMU serial ports: the child's ptys, opened by path with pyserial;
- the FPGA: :class:`RemoteUsbBackend`, a pyusb backend (``usb.backend.IBackend``) whose calls
  go over a Unix socket to the child's :class:`simbackend.devices.usbbackend.SimUsbBackend`
  (served there by :class:`UsbBackendServer`), so ``usb.core.find(..., backend=...)`` and the
  driver run unchanged.

Use::

    with RigProcess("open", seed=1) as rig:          # the child steps in real time (240 Hz)
        service = OnboardService(config_for(rig), usb_backend=rig.usb_backend)
        ...
    rig.stats                                         # RigStats once closed

Failure behaviour: errors the simulated device raises cross the socket as the same
``usb.core.USBError`` / ``USBTimeoutError`` (message, libusb code, errno). If the child is gone
(crashed, killed, closed), every call fails as an unplugged device does (``USBError`` errno
ENODEV, "No such device") and ``find`` sees no device, so the driver's reconnect-with-backoff
handles it; nothing hangs: each socket call has a deadline. A child that fails to start raises
``RuntimeError`` with its traceback's last line in the parent.
"""

from __future__ import annotations

import array
import contextlib
import errno
import hmac
import math
import multiprocessing.connection as mpc
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import usb.backend
import usb.core

from simbackend.rig import SimRig
from simbackend.scenes import Scene, load_scene

__all__ = [
    "RealtimeStepper",
    "RemoteUsbBackend",
    "RigProcess",
    "RigStats",
    "UsbBackendServer",
]

_READ_POLL_S = 0.001  # how often a served read that found nothing looks again (wall s)
_NO_DEVICE = ("No such device (it may have been disconnected)", -4, errno.ENODEV)
# Exceptions other than USBError that a backend may raise and the client raises again as such
# (pyusb itself raises IndexError for descriptor indices out of range).
_PASS_THROUGH: dict[str, type[Exception]] = {
    "IndexError": IndexError,
    "ValueError": ValueError,
    "NotImplementedError": NotImplementedError,
}


class RealtimeStepper(threading.Thread):
    """Steps ``rig`` in its own thread so that simulated time follows the wall clock (240 Hz).

    A late thread catches up by at most ``max_catch_up_steps`` steps per pass (then sleeps 0),
    so a stall is spread over the following passes rather than run in one burst;
    ``max_behind_s`` is the worst lag of simulated time behind the wall clock seen.
    """

    def __init__(self, rig: SimRig, *, max_catch_up_steps: int = 24) -> None:
        super().__init__(name="rig-stepper", daemon=True)
        self.rig = rig
        self.stop_event = threading.Event()
        self.max_behind_s = 0.0
        self._max_steps = max_catch_up_steps
        self._wall0 = time.monotonic()
        self._sim0 = rig.time_s

    def run(self) -> None:
        rig = self.rig
        while not self.stop_event.is_set():
            target = self._sim0 + (time.monotonic() - self._wall0)
            self.max_behind_s = max(self.max_behind_s, target - rig.time_s)
            steps = 0
            while rig.next_event_time() <= target and steps < self._max_steps:
                rig.step()
                steps += 1
            wait = rig.next_event_time() - (self._sim0 + (time.monotonic() - self._wall0))
            if wait > 0:
                time.sleep(wait)


# -- the USB backend across a socket ---------------------------------------------------------


def _plain(value: Any) -> Any:
    """A descriptor as a dict of its fields (pyusb reads descriptors by attribute)."""
    fields = getattr(value, "fields", None)
    if isinstance(fields, dict):
        return dict(fields)
    return {k: v for k, v in vars(value).items() if not k.startswith("_")}


# The calls of pyusb's IBackend that the server runs for a client (nothing else of the
# backend: fault injection such as unplug stays with the process that owns the device).
_BACKEND_METHODS = frozenset(
    name for name in vars(usb.backend.IBackend) if not name.startswith("_") and name != "finalize"
)


class UsbBackendServer(threading.Thread):
    """Serves one pyusb backend to :class:`RemoteUsbBackend` clients on ``listener``.

    One client at a time (the driver is one thread), each request answered in order. Objects
    the backend returns as opaque tokens (devices, handles) travel as integer ids, descriptors
    as dicts, buffers as bytes. A client that disconnects ends its session; the next may
    connect. :meth:`close` stops accepting and ends the thread.
    """

    def __init__(
        self, backend: usb.backend.IBackend, listener: mpc.Listener, authkey: bytes
    ) -> None:
        super().__init__(name="usb-backend-server", daemon=True)
        self.backend = backend
        self.listener = listener
        self._authkey = authkey
        self.requests = 0
        self._tokens: dict[int, tuple[int, Any]] = {}  # id(obj) -> (token, obj)
        self._objects: dict[int, Any] = {}
        self._closed = threading.Event()
        self._active: mpc.Connection | None = None

    def _token(self, obj: Any) -> int:
        known = self._tokens.get(id(obj))
        if known is not None and known[1] is obj:
            return known[0]
        token = len(self._objects) + 1
        self._objects[token] = obj
        self._tokens[id(obj)] = (token, obj)
        return token

    def run(self) -> None:
        while not self._closed.is_set():
            try:
                conn = self.listener.accept()
            except OSError:
                if self._closed.is_set():
                    return
                continue
            with conn:
                if not self._closed.is_set() and self._admitted(conn):
                    self._active = conn
                    try:
                        self._session(conn)
                    finally:
                        self._active = None

    def _admitted(self, conn: mpc.Connection) -> bool:
        """The client's first message must be the key (a client that sends nothing in 2 s, or
        something else, is dropped)."""
        try:
            return conn.poll(2.0) and hmac.compare_digest(conn.recv_bytes(256), self._authkey)
        except (OSError, EOFError):
            return False

    def _session(self, conn: mpc.Connection) -> None:
        while not self._closed.is_set():
            try:
                request = conn.recv()
            except (EOFError, OSError):
                return
            self.requests += 1
            try:
                reply: tuple[Any, ...] = ("ok", self._call(*request))
            except usb.core.USBError as exc:
                timeout = isinstance(exc, usb.core.USBTimeoutError)
                reply = ("usb", timeout, exc.strerror, exc.backend_error_code, exc.errno)
            except Exception as exc:  # the backend's own failure: hand it to the caller
                reply = ("exc", type(exc).__name__, str(exc))
            try:
                conn.send(reply)
            except (OSError, ValueError):
                return

    def _call(self, method: str, args: tuple[Any, ...], buffer: Any) -> Any:
        if method not in _BACKEND_METHODS:  # only pyusb's backend interface is served
            raise NotImplementedError(f"{method!r} is not a pyusb backend call")
        backend = self.backend
        args = tuple(self._objects[a[1]] if _is_ref(a) else a for a in args)
        if method == "enumerate_devices":
            return [self._token(dev) for dev in backend.enumerate_devices()]
        if method.startswith("get_") and method.endswith("_descriptor"):
            return _plain(getattr(backend, method)(*args))
        if buffer is not None:  # transfers: (typecode, bytes out) or (typecode, items in)
            typecode, data = buffer
            reading = isinstance(data, int)
            buf = array.array(
                typecode, bytes(data * array.array(typecode).itemsize) if reading else data
            )
            count = self._transfer(method, args, buf, reading)
            return count, buf.tobytes()[:count] if reading else b""
        result = getattr(backend, method)(*args)
        if method == "open_device":
            return self._token(result)
        return result

    def _transfer(self, method: str, args: tuple[Any, ...], buf: Any, reading: bool) -> int:
        """One transfer. A read that finds nothing is retried until its timeout has passed
        on the wall clock (the rig here is paced to it), as libusb blocks until data comes
        or the timeout ends; the simulated backend itself answers at once outside a
        simulated loop's job."""
        call = getattr(self.backend, method)
        timeout_ms = args[-1]
        deadline = time.monotonic() + timeout_ms / 1000.0
        while True:
            try:
                count: int = call(*args[:-1], buf, timeout_ms)
                return count
            except usb.core.USBTimeoutError:
                if not reading or time.monotonic() >= deadline or self._closed.is_set():
                    raise
                time.sleep(_READ_POLL_S)

    def close(self) -> None:
        """Stop serving: end the session in progress and stop accepting; idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        # Closing a socket does not wake a thread blocked on it on Linux: shut the session's
        # socket down (its recv sees EOF) and connect once to the listener (accept returns).
        active = self._active
        if active is not None:
            with (
                contextlib.suppress(OSError),
                socket.fromfd(active.fileno(), socket.AF_UNIX, socket.SOCK_STREAM) as sock,
            ):
                sock.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(OSError):
            mpc.Client(self.listener.address, family="AF_UNIX").close()
        with contextlib.suppress(OSError):
            self.listener.close()


def _is_ref(value: Any) -> bool:
    return isinstance(value, tuple) and len(value) == 2 and value[0] == "ref"


class _ServerLost(usb.core.USBError):  # type: ignore[misc]
    """The server is gone: raised as an unplugged device's ENODEV."""


@dataclass(frozen=True, slots=True)
class _Ref:
    """A device or handle living in the server: what the client's pyusb holds."""

    token: int


class _Descriptor:
    """A descriptor received from the server: its fields as attributes."""

    def __init__(self, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)


class RemoteUsbBackend(usb.backend.IBackend):  # type: ignore[misc]
    """A pyusb backend whose calls run on a :class:`UsbBackendServer` at ``address``.

    Connects on first use, one request at a time (thread-safe), each with a deadline of
    ``call_timeout_s``. A lost server looks like an unplugged device: ``enumerate_devices``
    yields nothing, other calls raise ``USBError`` errno ENODEV; the next call tries to
    connect again.
    """

    def __init__(self, address: str, authkey: bytes, *, call_timeout_s: float = 2.0) -> None:
        super().__init__()
        if not (math.isfinite(call_timeout_s) and call_timeout_s > 0.0):
            raise ValueError(f"call_timeout_s must be positive, got {call_timeout_s!r}")
        self.address = address
        self._authkey = authkey
        self._timeout_s = call_timeout_s
        self._lock = threading.Lock()
        self._conn: mpc.Connection | None = None

    def close(self) -> None:
        """Drop the connection (the server keeps running); further calls reconnect."""
        with self._lock:
            self._drop()

    def _drop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
            self._conn = None

    def _request(
        self, method: str, args: tuple[Any, ...], buffer: Any = None, wait_s: float = 0.0
    ) -> Any:
        """One call; the answer is awaited ``call_timeout_s`` plus ``wait_s`` (a read's own
        timeout, which the server waits out)."""
        wire_args = tuple(("ref", a.token) if isinstance(a, _Ref) else a for a in args)
        with self._lock:
            try:
                if self._conn is None:
                    # No challenge-response handshake (mpc's would block without a deadline
                    # on a stuck server): the key is the first message, every read has a
                    # deadline.
                    self._conn = mpc.Client(self.address, family="AF_UNIX")
                    self._conn.send_bytes(self._authkey)
                self._conn.send((method, wire_args, buffer))
                if not self._conn.poll(self._timeout_s + wait_s):
                    raise TimeoutError(f"no answer to {method} in {self._timeout_s + wait_s:g} s")
                reply = self._conn.recv()
            except (OSError, EOFError, TimeoutError) as exc:
                self._drop()
                raise _ServerLost(*_NO_DEVICE) from exc
        kind = reply[0]
        if kind == "ok":
            return reply[1]
        if kind == "usb":
            _, timeout, message, code, err = reply
            cls = usb.core.USBTimeoutError if timeout else usb.core.USBError
            raise cls(message, code, err)
        _, name, message = reply
        raise _PASS_THROUGH.get(name, RuntimeError)(message)

    # -- enumeration and descriptors ----------------------------------------------------------

    def enumerate_devices(self) -> Iterator[_Ref]:
        try:
            tokens = self._request("enumerate_devices", ())
        except _ServerLost:
            return iter(())  # the server is gone: no device on this "bus"
        return iter([_Ref(t) for t in tokens])

    def get_parent(self, dev: _Ref) -> None:
        del dev

    def get_device_descriptor(self, dev: _Ref) -> _Descriptor:
        return _Descriptor(self._request("get_device_descriptor", (dev,)))

    def get_configuration_descriptor(self, dev: _Ref, config: int) -> _Descriptor:
        return _Descriptor(self._request("get_configuration_descriptor", (dev, config)))

    def get_interface_descriptor(self, dev: _Ref, intf: int, alt: int, config: int) -> _Descriptor:
        return _Descriptor(self._request("get_interface_descriptor", (dev, intf, alt, config)))

    def get_endpoint_descriptor(
        self, dev: _Ref, ep: int, intf: int, alt: int, config: int
    ) -> _Descriptor:
        return _Descriptor(self._request("get_endpoint_descriptor", (dev, ep, intf, alt, config)))

    # -- handles ------------------------------------------------------------------------------

    def open_device(self, dev: _Ref) -> _Ref:
        return _Ref(self._request("open_device", (dev,)))

    def close_device(self, dev_handle: _Ref) -> None:
        # Closing the handle of a device that is gone succeeds, as libusb_close does (pyusb
        # closes handles from finalizers, at exit too).
        with contextlib.suppress(_ServerLost):
            self._request("close_device", (dev_handle,))

    def set_configuration(self, dev_handle: _Ref, config_value: int) -> None:
        self._request("set_configuration", (dev_handle, config_value))

    def get_configuration(self, dev_handle: _Ref) -> int:
        return int(self._request("get_configuration", (dev_handle,)))

    def set_interface_altsetting(self, dev_handle: _Ref, intf: int, altsetting: int) -> None:
        self._request("set_interface_altsetting", (dev_handle, intf, altsetting))

    def claim_interface(self, dev_handle: _Ref, intf: int) -> None:
        self._request("claim_interface", (dev_handle, intf))

    def release_interface(self, dev_handle: _Ref, intf: int) -> None:
        self._request("release_interface", (dev_handle, intf))

    def is_kernel_driver_active(self, dev_handle: _Ref, intf: int) -> bool:
        return bool(self._request("is_kernel_driver_active", (dev_handle, intf)))

    def detach_kernel_driver(self, dev_handle: _Ref, intf: int) -> None:
        self._request("detach_kernel_driver", (dev_handle, intf))

    def attach_kernel_driver(self, dev_handle: _Ref, intf: int) -> None:
        self._request("attach_kernel_driver", (dev_handle, intf))

    def clear_halt(self, dev_handle: _Ref, ep: int) -> None:
        self._request("clear_halt", (dev_handle, ep))

    def reset_device(self, dev_handle: _Ref) -> None:
        self._request("reset_device", (dev_handle,))

    # -- transfers ----------------------------------------------------------------------------

    def _transfer(
        self,
        method: str,
        args: tuple[Any, ...],
        buff: array.array[Any],
        timeout: int,
        *,
        reading: bool,
    ) -> int:
        """Out: the buffer's bytes go over. In: only its size, and the bytes read come back."""
        payload = (buff.typecode, len(buff) if reading else buff.tobytes())
        wait_s = max(timeout, 0) / 1000.0 if reading else 0.0
        count, data = self._request(method, (*args, timeout), buffer=payload, wait_s=wait_s)
        if reading:
            memoryview(buff).cast("B")[: len(data)] = data
        return int(count)

    def bulk_write(
        self, dev_handle: _Ref, ep: int, intf: int, data: array.array[Any], timeout: int
    ) -> int:
        return self._transfer("bulk_write", (dev_handle, ep, intf), data, timeout, reading=False)

    def bulk_read(
        self, dev_handle: _Ref, ep: int, intf: int, buff: array.array[Any], timeout: int
    ) -> int:
        return self._transfer("bulk_read", (dev_handle, ep, intf), buff, timeout, reading=True)

    def intr_write(
        self, dev_handle: _Ref, ep: int, intf: int, data: array.array[Any], timeout: int
    ) -> int:
        return self._transfer("intr_write", (dev_handle, ep, intf), data, timeout, reading=False)

    def intr_read(
        self, dev_handle: _Ref, ep: int, intf: int, buff: array.array[Any], timeout: int
    ) -> int:
        return self._transfer("intr_read", (dev_handle, ep, intf), buff, timeout, reading=True)

    def ctrl_transfer(
        self,
        dev_handle: _Ref,
        bmRequestType: int,
        bRequest: int,
        wValue: int,
        wIndex: int,
        data: array.array[Any],
        timeout: int,
    ) -> int:
        return self._transfer(
            "ctrl_transfer",
            (dev_handle, bmRequestType, bRequest, wValue, wIndex),
            data,
            timeout,
            reading=bool(bmRequestType & 0x80),  # device-to-host
        )


# -- the rig's process ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RigStats:
    """What the child reported when it stopped: simulated seconds done, the worst lag of
    simulated time behind the wall clock, and the USB requests it served."""

    sim_time_s: float
    max_behind_s: float
    usb_requests: int


def _child_main(conn: mpc.Connection) -> None:
    """The child: receive the rig's arguments, build it, serve its USB backend, step it in
    real time until told to stop (or the parent is gone), report its stats."""
    # The USB server thread answers the service's driver: keep its wait for the interpreter
    # lock (held by the stepper's physics) short.
    sys.setswitchinterval(0.0005)
    try:
        scene, seed, rig_kwargs, link_dir, authkey = conn.recv()
        rig = SimRig(scene, seed=seed, link_dir=link_dir, **rig_kwargs)
    except BaseException:
        conn.send({"error": traceback.format_exc()})
        return
    with rig:
        address = os.path.join(link_dir, "fpga-usb.sock")
        server = UsbBackendServer(rig.usb_backend, mpc.Listener(address, family="AF_UNIX"), authkey)
        server.start()
        stepper = RealtimeStepper(rig)
        stepper.start()
        conn.send(
            {
                "lidar_port": rig.lidar_port,
                "imu_port": rig.imu_port,
                "usb_ids": rig.usb_ids,
                "usb_address": address,
            }
        )
        with contextlib.suppress(EOFError, OSError):
            conn.recv()  # "stop", or EOF when the parent is gone
        stepper.stop_event.set()
        stepper.join(timeout=5.0)
        server.close()
        with contextlib.suppress(OSError):
            conn.send(
                {
                    "sim_time_s": rig.time_s,
                    "max_behind_s": stepper.max_behind_s,
                    "usb_requests": server.requests,
                }
            )


def _child_entry(fd: int) -> None:
    """``python -c`` entry of the child: its control connection is the socket ``fd``."""
    with mpc.Connection(fd) as conn:
        _child_main(conn)


class RigProcess:
    """A :class:`SimRig` stepped in real time in a child process (see the module docstring).

    ``scene`` a Scene, shipped scene name or TOML path; ``seed`` and ``rig_kwargs`` (``lidar``,
    ``imu``, ``fpga``, ``body``, ...) as for ``SimRig``; ``link_dir`` where the ports' links and
    the USB socket go (a private temporary directory when None). Starting waits up to
    ``start_timeout_s`` for the child to build the world.
    """

    def __init__(
        self,
        scene: Scene | str | os.PathLike[str],
        *,
        seed: int,
        link_dir: str | os.PathLike[str] | None = None,
        start_timeout_s: float = 60.0,
        **rig_kwargs: Any,
    ) -> None:
        if "realtime" in rig_kwargs:
            raise TypeError("RigProcess always runs in real time")
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.seed = seed
        self.stats: RigStats | None = None
        self._own_dir = link_dir is None
        self._dir = tempfile.mkdtemp(prefix="snake-rig-") if link_dir is None else str(link_dir)
        authkey = os.urandom(32)
        # A fresh interpreter (not fork: the caller may hold threads, loops, pybullet clients;
        # not multiprocessing's spawn: it re-runs the caller's __main__), its control channel a
        # socket pair, the package found where this one was.
        ours, theirs = socket.socketpair()
        package_root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (package_root, env.get("PYTHONPATH", "")) if p
        )
        code = f"from simbackend.remote import _child_entry; _child_entry({theirs.fileno()})"
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", code], pass_fds=(theirs.fileno(),), env=env
            )
        finally:
            theirs.close()
        self._conn = mpc.Connection(ours.detach())
        try:
            self._conn.send((self.scene, seed, rig_kwargs, self._dir, authkey))
            if not self._conn.poll(start_timeout_s):
                raise RuntimeError(f"the rig process did not start in {start_timeout_s:g} s")
            try:
                info = self._conn.recv()
            except EOFError:
                code_ = self._proc.wait(timeout=5.0)
                raise RuntimeError(
                    f"the rig process exited while starting (exit code {code_})"
                ) from None
            if "error" in info:
                last = info["error"].strip().splitlines()[-1]
                raise RuntimeError(f"the rig process failed to start: {last}")
        except BaseException:
            self._kill()
            raise
        self.lidar_port: str = info["lidar_port"]
        self.imu_port: str = info["imu_port"]
        self.usb_ids: tuple[int, int] = tuple(info["usb_ids"])
        self.usb_backend = RemoteUsbBackend(info["usb_address"], authkey)

    @property
    def pid(self) -> int:
        return self._proc.pid

    def is_alive(self) -> bool:
        return self._proc.poll() is None

    def _kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(timeout=5.0)
        self._conn.close()
        if self._own_dir:
            shutil.rmtree(self._dir, ignore_errors=True)

    def close(self, timeout_s: float = 10.0) -> RigStats | None:
        """Stop the child (it stops stepping, closes the devices and reports); idempotent.
        Returns its :class:`RigStats`, or None if it could not report (it is then killed)."""
        if self._conn.closed:
            return self.stats
        self.usb_backend.close()
        with contextlib.suppress(OSError):
            self._conn.send("stop")
            if self._conn.poll(timeout_s):
                with contextlib.suppress(EOFError):
                    self.stats = RigStats(**self._conn.recv())
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(timeout=timeout_s)
        self._kill()
        return self.stats

    def __enter__(self) -> RigProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
