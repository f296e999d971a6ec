"""A serial line on loopback TCP: one client at a time, like one master on a port.

:class:`SocketLine` listens on ``127.0.0.1`` in a background thread and hands
each accepted connection to :meth:`SocketLine.serve_client`; the next client
is accepted once that one has closed (it waits in the listen backlog
meanwhile), which is how a serial port with one master behaves. The GRBL
and DRO emulators build on it. Stopping closes the listener and the active
connection and joins the thread.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from abc import abstractmethod
from typing import Self

from sim_backends.wire.loopback import LOOPBACK, LoopbackServer

#: how often a blocked accept or recv looks at the stop flag, s
POLL_S = 0.05
_QUICKACK: int | None = getattr(socket, "TCP_QUICKACK", None)  # Linux only


class SocketLine(LoopbackServer):
    """A loopback TCP listener serving one connection at a time."""

    name = "line"

    def __init__(self, *, host: str = LOOPBACK, port: int = 0) -> None:
        super().__init__(host=host, port=port)
        self.connections = 0  # clients accepted so far
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._send_lock = threading.Lock()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # -- life cycle --------------------------------------------------------------
    def start(self) -> Self:
        """Bind and listen now (so the port is known and connectable), serve in a thread."""
        if self._thread is not None:
            return self
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind((self.host, self.requested_port))
        except OSError as exc:
            listener.close()
            raise RuntimeError(
                f"{self.name} simulator cannot listen on {self.host}:{self.requested_port}: {exc}"
            ) from None
        listener.listen(4)
        listener.settimeout(POLL_S)
        self._listener = listener
        self.port = listener.getsockname()[1]
        self._stop.clear()
        self._thread = threading.Thread(target=self._accept_loop, name=f"wire-{self.name}")
        self._thread.daemon = True
        self._thread.start()
        self.on_start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving: close the listener and the client, join the thread."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        client = self._client
        if client is not None:
            with contextlib.suppress(OSError):
                client.shutdown(socket.SHUT_RDWR)
        thread.join(timeout_s)
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        self.on_stop()

    def on_start(self) -> None:
        """Called once listening (e.g. to start a motion thread)."""

    def on_stop(self) -> None:
        """Called after the serving thread has ended."""

    # -- serving -----------------------------------------------------------------
    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(POLL_S)
            self._client = conn
            self.connections += 1
            try:
                self.serve_client(conn)
            except OSError:
                pass  # the client went away mid-reply: wait for the next one
            finally:
                self._client = None
                with contextlib.suppress(OSError):
                    conn.close()

    def recv(self, conn: socket.socket) -> bytes | None:
        """Whatever arrived (possibly b"" when nothing did), or None once the client closed."""
        try:
            data = conn.recv(4096)
        except TimeoutError:
            return None if self._stop.is_set() else b""
        except OSError:
            return None
        if data and _QUICKACK is not None:
            # A serial line delivers every byte at once. Over TCP, a client that
            # writes two small packets in a row (GRBL's "!" then 0x18) has the
            # second held back by Nagle until our delayed ACK (40 ms on Linux):
            # acknowledge at once instead. Linux resets the flag, so per recv.
            with contextlib.suppress(OSError):
                conn.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
        return data or None

    def send(self, conn: socket.socket, data: bytes) -> None:
        """Send all of ``data``; safe from several threads (replies and push messages)."""
        with self._send_lock:
            conn.sendall(data)

    def drop_client(self, conn: socket.socket) -> None:
        """Drop the link from the device side (a disconnect fault)."""
        with contextlib.suppress(OSError):
            conn.shutdown(socket.SHUT_RDWR)

    @abstractmethod
    def serve_client(self, conn: socket.socket) -> None:
        """Serve one connection until the client closes it or the line stops."""
