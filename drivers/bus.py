"""One owner per serial line: locking, timeouts, retries and the wire log.

Several devices share one RS-485 line (the analog-input and the counter
module), so every request goes through the :class:`Bus` that owns the port:
its lock serialises transactions, every wait has a deadline, and transient
failures (no reply, a corrupt frame, Modbus exception 6) are retried
``retries`` times before one typed error naming bus, device and request is
raised.

Ports are opened exclusively (``flock``, pyserial's ``exclusive=True``): a
second process opening the same device file gets :class:`PortBusy` at once
instead of two programs transmitting on one RS-485 line or driving one
stage. ``socket://`` and ``rfc2217://`` URLs have no such lock (pyserial
ignores ``exclusive`` for them): whoever serves the socket decides whether a
second client may connect, and orthod's per-bench lock
(:mod:`orthod.benchlock`) keeps two orthod processes off one bench.

Ports are opened with :func:`serial.serial_for_url`, so ``/dev/ttyUSB0``,
``socket://127.0.0.1:5020`` and ``rfc2217://…`` all work. Replies are read
with ``read(n)`` of the expected length under a deadline rather than byte by
byte: pyserial's ``socket://`` handler reports at most one byte waiting, and
polling it costs a millisecond per byte.
"""

from __future__ import annotations

import contextlib
import errno
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol, TypeVar

import serial
from serial.urlhandler import protocol_socket

from drivers.errors import DeviceError, DeviceTimeout, PortBusy, TransportError

T = TypeVar("T")

#: default baud rates (docs/reference.md §5): RS-485 modules, and GRBL's USB serial
DEFAULT_BAUDRATE = 9600
GRBL_BAUDRATE = 115200

RetryHook = Callable[[dict[str, Any]], object]


class Transport(Protocol):
    """The part of :class:`serial.Serial` a bus uses (tests substitute a fake)."""

    timeout: float | None

    def write(self, data: bytes) -> int | None: ...

    def read(self, size: int = 1) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


class WireLog:
    """Every frame on every bus, in hex, with timestamp and direction.

    One line per frame: ``<UTC ISO time> <bus> <device> <TX|RX|..> <hex> [note]``.
    Thread-safe; several buses may share one log. Flushed per line so that the
    log survives a crash, which is when it is read.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        try:
            self._fh = self.path.open("a", encoding="utf-8")
        except OSError as exc:
            raise TransportError(f"cannot open wire log {self.path}: {exc}") from None

    def record(self, bus: str, device: str, direction: str, data: bytes, note: str = "") -> None:
        """Append one frame. ``direction``: TX (to the device), RX (from it), DROP (discarded)."""
        stamp = datetime.now(UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")
        text = data.hex(" ") if data else "-"
        line = f"{stamp} {bus} {device or '-'} {direction} {text}"
        if note:
            line += f"  # {note}"
        with self._lock:
            if not self._fh.closed:
                self._fh.write(line + "\n")
                self._fh.flush()

    def close(self) -> None:
        with self._lock:
            self._fh.close()


def char_time_s(baudrate: int, parity: str = "N", stopbits: int = 1) -> float:
    """Seconds one character occupies on the line (start + 8 data + parity + stop bits)."""
    bits = 1 + 8 + (0 if parity == "N" else 1) + stopbits
    return bits / baudrate


def annotate(err: DeviceError, *, device: str = "", bus: str = "", request: str = "") -> None:
    """Fill in where an error happened, keeping whatever the raiser already said."""
    err.device = err.device or device
    err.bus = err.bus or bus
    err.request = err.request or request
    err.args = (err._compose(),)


def _close_port(ser: Transport) -> None:
    """Close a port; a ``socket://`` one without pyserial's 0.3 s sleep.

    pyserial's socket handler sleeps 0.3 s after closing "in case of quick
    reconnects"; our simulators accept the next client at once, and a bench
    of three buses would otherwise take a second to close.
    """
    sock = getattr(ser, "_socket", None)
    if isinstance(ser, protocol_socket.Serial) and sock is not None:
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_RDWR)
        sock.close()
        # types-pyserial does not declare the socket:// handler's private _socket
        ser._socket = None  # type: ignore[attr-defined]
        ser.is_open = False
        return
    ser.close()


class Bus:
    """The owner of one serial line.

    ``timeout_s`` bounds the wait for one reply; once a reply has started,
    the rest of it is waited for only as long as the baud rate says it takes
    (with margin), so a truncated frame is detected quickly. ``retries``
    transient failures are retried. ``on_retry`` receives one dict per retry::

        {"event": "retry", "bus": "rs485", "device": "sensors",
         "request": "FC03 id=1 addr=0 count=3", "attempt": 1, "retries": 2,
         "error": "DeviceTimeout", "message": "…"}

    ``attempt`` counts retries from 1. The hook must not raise; if it does,
    the exception is swallowed, since logging must not change the outcome.
    """

    def __init__(
        self,
        name: str,
        port: str,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        parity: str = "N",
        stopbits: int = 1,
        timeout_s: float = 0.2,
        retries: int = 2,
        wire_log: WireLog | None = None,
        on_retry: RetryHook | None = None,
        transport: Transport | None = None,
        inter_frame_gap: bool | None = None,
    ) -> None:
        self.name = name
        self.port = port
        self.baudrate = baudrate
        self.parity = parity
        self.stopbits = stopbits
        self.timeout_s = timeout_s
        self.retries = retries
        self.wire_log = wire_log
        self.on_retry = on_retry
        self.char_s = char_time_s(baudrate, parity, stopbits)
        # Modbus RTU needs 3.5 characters of silence between frames (1.75 ms
        # fixed above 19200 baud). Only a local UART needs us to keep it: over
        # a socket, the gateway or simulator frames by itself.
        if inter_frame_gap is None:
            inter_frame_gap = "://" not in port and transport is None
        self._gap_s = (
            (3.5 * self.char_s if baudrate <= 19200 else 0.00175) if inter_frame_gap else 0
        )
        self._lock = threading.RLock()
        self._write_lock = threading.Lock()
        self._ser: Transport | None = transport
        self._injected = transport is not None
        self._timeout_now: float | None = None
        self._last_io = 0.0
        self._rx_buffer = bytearray()  # bytes read past a line end, kept for the next line
        #: times the port was (re)opened: a device with session state (GRBL) re-attaches
        self.opens = 1 if transport is not None else 0
        #: stale bytes thrown away before requests (nonzero means a late or unsolicited reply)
        self.dropped_bytes = 0

    # -- port ----------------------------------------------------------------
    def open(self) -> None:
        """Open the port if it is not open. Raises TransportError naming bus and port."""
        if self._ser is not None:
            return
        try:
            self._ser = serial.serial_for_url(
                self.port,
                baudrate=self.baudrate,
                parity=self.parity,
                stopbits=self.stopbits,
                bytesize=8,
                timeout=self.timeout_s,
                write_timeout=max(self.timeout_s, 1.0),
                exclusive=True,
            )
        except serial.SerialException as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):
                raise PortBusy(
                    f"port {self.port} busy (held by another process); close the program "
                    "using it (another orthod run, serve or devices command?)",
                    bus=self.name,
                ) from None
            raise TransportError(f"cannot open port {self.port}: {exc}", bus=self.name) from None
        except (OSError, ValueError) as exc:
            raise TransportError(f"cannot open port {self.port}: {exc}", bus=self.name) from None
        sock = getattr(self._ser, "_socket", None)
        if isinstance(self._ser, protocol_socket.Serial) and sock is not None:
            # A serial line has no Nagle delay: without this a real-time byte
            # (GRBL's 0x18 right after '!') would wait ~40 ms for the ACK.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._timeout_now = self.timeout_s
        self._rx_buffer.clear()
        self.opens += 1

    def close(self) -> None:
        """Close the port (idempotent); the wire log is closed by its owner."""
        with self._write_lock:
            ser, self._ser = self._ser, None
        if ser is not None and not self._injected:
            # closing must not mask the error that brought us here
            with contextlib.suppress(Exception):
                _close_port(ser)

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def _port(self) -> Transport:
        if self._ser is None:
            self.open()
        assert self._ser is not None
        return self._ser

    def _io_failed(self, exc: Exception, device: str) -> TransportError:
        """A dropped link: close so the next attempt reopens, and say so (transient)."""
        self.close()
        # transient: a reopen on retry is the cure for a dropped socket
        return TransportError(
            f"link to {self.port} failed: {exc}", bus=self.name, device=device, transient=True
        )

    def _set_timeout(self, seconds: float) -> None:
        seconds = max(seconds, 0.0)
        # Setting a pyserial timeout reconfigures a real port: do it only on change.
        if self._timeout_now is None or abs(self._timeout_now - seconds) > 1e-4:
            self._port().timeout = seconds
            self._timeout_now = seconds

    # -- raw I/O (hold :meth:`transaction` around a request and its reply) ----
    @contextmanager
    def transaction(self) -> Iterator[Bus]:
        """Exclusive use of the line for one request and its reply."""
        with self._lock:
            yield self

    def write(self, data: bytes, *, device: str = "", note: str = "") -> None:
        """Send bytes now. Safe from another thread (real-time bytes such as GRBL's ``!``)."""
        if self._gap_s:
            wait = self._last_io + self._gap_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        try:
            with self._write_lock:
                port = self._port()
                port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise self._io_failed(exc, device) from None
        self._last_io = time.monotonic()
        if self.wire_log is not None:
            self.wire_log.record(self.name, device, "TX", data, note)

    def read_exact(self, n: int, timeout_s: float, *, device: str = "") -> bytes:
        """Up to ``n`` bytes, waiting at most ``timeout_s``; short only on timeout.

        Logged as one RX frame by the caller's :meth:`log_rx` (a frame is read
        in pieces, and one log line per frame is what a reader wants).
        """
        if n <= 0:
            return b""
        out = bytes(self._rx_buffer[:n])
        del self._rx_buffer[:n]
        if len(out) == n:
            return out
        try:
            self._set_timeout(timeout_s)
            out += self._port().read(n - len(out))
        except (serial.SerialException, OSError) as exc:
            raise self._io_failed(exc, device) from None
        self._last_io = time.monotonic()
        return out

    def rest_timeout_s(self, n: int, started: float) -> float:
        """Deadline for the rest of a reply that has begun: its wire time ×2 + 10 ms.

        Never beyond ``timeout_s`` from ``started`` (docs/reference.md §5: a driver may wait
        less than ``timeout_s`` when the baud rate says the reply is due sooner).
        """
        left = self.timeout_s - (time.monotonic() - started)
        return max(0.0, min(left, 2 * n * self.char_s + 0.010))

    def read_line(self, timeout_s: float, *, device: str = "", eol: bytes = b"\n") -> bytes | None:
        """One line including ``eol``, or None when none completed within ``timeout_s``.

        Bytes of an incomplete line stay buffered for the next call. Reads
        whatever has arrived in one call (timeout 0) after the first byte,
        instead of one read per byte.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            idx = self._rx_buffer.find(eol)
            if idx >= 0:
                line = bytes(self._rx_buffer[: idx + len(eol)])
                del self._rx_buffer[: idx + len(eol)]
                if self.wire_log is not None:
                    self.wire_log.record(self.name, device, "RX", line)
                return line
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                self._set_timeout(left)
                first = self._port().read(1)
                if not first:
                    return None
                self._set_timeout(0)
                more = self._port().read(4096)
            except (serial.SerialException, OSError) as exc:
                raise self._io_failed(exc, device) from None
            self._rx_buffer += first + more
            self._last_io = time.monotonic()

    def pending_partial(self) -> bytes:
        """Bytes buffered that do not yet form a complete line."""
        return bytes(self._rx_buffer)

    def discard_input(self, *, device: str = "") -> bytes:
        """Drop stale input (a late reply to a timed-out request) before a new request."""
        dropped = bytes(self._rx_buffer)
        self._rx_buffer.clear()
        try:
            port = self._port()
            if port.in_waiting:
                self._set_timeout(0)
                dropped += port.read(4096)
                port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise self._io_failed(exc, device) from None
        self.dropped_bytes += len(dropped)
        if dropped and self.wire_log is not None:
            self.wire_log.record(self.name, device, "DROP", dropped, "stale input discarded")
        return dropped

    def log_rx(self, data: bytes, *, device: str = "", note: str = "") -> None:
        if self.wire_log is not None:
            self.wire_log.record(self.name, device, "RX", data, note)

    # -- request with retries -------------------------------------------------
    def request(
        self,
        frame: bytes,
        read_reply: Callable[[Bus], T],
        *,
        device: str,
        describe: str,
    ) -> T:
        """Send ``frame`` and parse the reply with ``read_reply(self)``, retrying transients.

        ``read_reply`` reads through :meth:`read_exact`/:meth:`read_line` and
        raises :mod:`drivers.errors` errors; the bus adds bus, device and
        request to them. After ``retries`` retries the last error is raised,
        saying how many attempts were made.
        """
        attempts = self.retries + 1
        for attempt in range(attempts):
            try:
                with self._lock:
                    self.discard_input(device=device)
                    self.write(frame, device=device)
                    return read_reply(self)
            except DeviceError as err:
                annotate(err, device=device, bus=self.name, request=describe)
                if not err.transient or attempt == attempts - 1:
                    if err.transient and attempts > 1:
                        err.reason = f"{err.reason} (after {attempts} attempts)"
                        err.args = (err._compose(),)
                    raise
                self._notify_retry(err, device, describe, attempt + 1)
        raise AssertionError("unreachable")  # pragma: no cover

    def _notify_retry(self, err: DeviceError, device: str, describe: str, attempt: int) -> None:
        if self.wire_log is not None:
            self.wire_log.record(self.name, device, "RETRY", b"", f"{attempt}: {err.reason}")
        if self.on_retry is None:
            return
        event = {
            "event": "retry",
            "bus": self.name,
            "device": device,
            "request": describe,
            "attempt": attempt,
            "retries": self.retries,
            "error": type(err).__name__,
            "message": err.reason,
        }
        # a logging hook must not change the outcome of a request
        with contextlib.suppress(Exception):
            self.on_retry(event)


def expect_bytes(bus: Bus, n: int, started: float, got: bytes, *, device: str = "") -> bytes:
    """Complete a reply of ``n`` bytes of which ``got`` arrived; DeviceTimeout if it stops short."""
    if len(got) < n:
        got += bus.read_exact(
            n - len(got), bus.rest_timeout_s(n - len(got), started), device=device
        )
    if len(got) < n:
        bus.log_rx(got, device=device, note=f"timeout: {len(got)} of {n} bytes")
        raise DeviceTimeout(
            f"reply stopped after {len(got)} of {n} bytes"
            if got
            else f"no reply within {bus.timeout_s:g} s"
        )
    return got
