"""A scripted serial transport for byte-exact driver tests (PyMeasure's ``expected_protocol``).

A :class:`FakeTransport` is given the conversation as a list of
``(request bytes, reply bytes)`` steps. Bytes the driver writes must match
the next step's request exactly; the reply is then made available to read.
A step with an empty request is something the device sends on its own (a
banner, a push message). A reply of ``b""`` (or ``None``) is silence: the
driver's read times out at once, without sleeping, as a real read would after
its timeout. :meth:`FakeTransport.assert_done` fails on steps left over, on
reply bytes never read, and on anything the driver discarded unread.

This is a *mock* of the line, for driver tests; simulators that really
behave live in ``sim_backends``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from drivers.bus import Bus


class FakeTransport:
    """pyserial-like transport playing a scripted conversation."""

    def __init__(self, steps: Iterable[tuple[bytes, bytes | None]]) -> None:
        self.steps: list[tuple[bytes, bytes]] = [(req, rep or b"") for req, rep in steps]
        self.timeout: float | None = None
        self.written = bytearray()  # everything written, for assertions
        self.discarded = bytearray()  # reply bytes the driver threw away unread
        self.timeouts = 0  # reads that came back short (a real port would have waited)
        self._pending = bytearray()  # written, not yet matched against a step
        self._rx = bytearray()
        self.closed = False
        self._advance()

    def _advance(self) -> None:
        while self.steps and not self.steps[0][0]:
            self._rx += self.steps.pop(0)[1]

    def write(self, data: bytes) -> int:
        self.written += data
        self._pending += data
        while self._pending:
            if not self.steps:
                raise AssertionError(f"unexpected write {bytes(self._pending)!r}: no step left")
            req, rep = self.steps[0]
            n = min(len(req), len(self._pending))
            if bytes(self._pending[:n]) != req[:n]:
                raise AssertionError(
                    f"wrote {bytes(self._pending)!r} ({self._pending.hex(' ')}), "
                    f"expected {req!r} ({req.hex(' ')})"
                )
            if n < len(req):
                break  # a request written in pieces
            del self._pending[:n]
            self.steps.pop(0)
            self._rx += rep
            self._advance()
        return len(data)

    def read(self, size: int = 1) -> bytes:
        out = bytes(self._rx[:size])
        del self._rx[:size]
        if len(out) < size and self.timeout != 0:
            self.timeouts += 1
        return out

    def push(self, data: bytes) -> None:
        """Make bytes arrive unprompted now (from a test, e.g. another thread's view)."""
        self._rx += data

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        self.discarded += self._rx
        self._rx.clear()

    def close(self) -> None:
        self.closed = True

    def assert_done(self) -> None:
        """Every step played, every reply byte read, nothing discarded."""
        if self.steps:
            raise AssertionError(f"{len(self.steps)} step(s) not played; next: {self.steps[0]!r}")
        if self._pending:
            raise AssertionError(f"partial write left over: {bytes(self._pending)!r}")
        if self._rx:
            raise AssertionError(f"reply bytes never read: {bytes(self._rx)!r}")
        if self.discarded:
            raise AssertionError(f"driver discarded bytes unread: {bytes(self.discarded)!r}")


def fake_bus(
    name: str,
    steps: Iterable[tuple[bytes, bytes | None]],
    *,
    retries: int = 0,
    events: list[Any] | None = None,
    **bus_options: Any,
) -> tuple[Bus, FakeTransport]:
    """A :class:`~drivers.bus.Bus` on a :class:`FakeTransport` playing ``steps``, with a
    50 ms timeout; every retry it makes is appended to ``events`` when given."""
    fake = FakeTransport(steps)
    on_retry: Callable[[Any], None] | None = events.append if events is not None else None
    bus = Bus(
        name,
        "socket://fake",
        transport=fake,
        timeout_s=0.05,
        retries=retries,
        on_retry=on_retry,
        **bus_options,
    )
    return bus, fake
