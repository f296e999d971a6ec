"""What every wire simulator shares: an address on loopback, and a start and a stop.

:class:`LoopbackServer` keeps the address — ``host`` (``127.0.0.1`` unless a
caller asks otherwise), the port asked for (0: any free one) and the port
bound once started, as ``url`` (``socket://127.0.0.1:PORT``, what a bench
file's ``port`` takes) — and is a context manager around :meth:`start` and
:meth:`stop`. How each one serves is its own:
:class:`~sim_backends.wire.lines.SocketLine` (one client at a time, like one
master on a serial port: the GRBL and DRO simulators) and
:class:`~sim_backends.wire.modbus.ModbusLineServer` (pymodbus's asyncio
server on an RS-485 line).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Self

LOOPBACK = "127.0.0.1"


class LoopbackServer(ABC):
    """A server on ``host:port``, listening between :meth:`start` and :meth:`stop`."""

    def __init__(self, *, host: str = LOOPBACK, port: int = 0) -> None:
        self.host = host
        self.requested_port = port
        self.port = 0  # the port bound, once started

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    @abstractmethod
    def start(self) -> Self:
        """Listen now (so the port is known and connectable), serve in a background thread."""

    @abstractmethod
    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving: close the listener and every connection, join the thread."""

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
