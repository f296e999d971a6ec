"""One session with a chain of Zaber devices: commands with message ids, one reply each.

:class:`ZaberSession` sends a command to one axis and returns its reply,
paired by message id (Zaber's ASCII protocol manual, "Message IDs": the
device echoes the id, so a late reply to an earlier command is recognised
and skipped rather than taken for the answer). Alerts (``!``) and info
lines (``#``) arriving meanwhile are recorded as they pass. A rejection
(``RJ``) raises :class:`ZaberRejected` with its reason; ``AGAIN`` is
transient and retried by the bus owner, as are a missing reply and a reply
whose checksum does not add up.

Commands can also be written without waiting (:meth:`ZaberSession.send_now`):
the ``stop`` another thread sends while a move is being waited for. Their
replies are skipped by id like any other stale one.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from drivers.base import Clock
from drivers.bus import Bus
from drivers.errors import CommandRejected, DeviceTimeout, FrameError, ProtocolError
from drivers.zaber.protocol import (
    MAX_MESSAGE_ID,
    TRANSIENT_REJECTIONS,
    ZaberLine,
    describe_rejection,
    encode_command,
    parse_line,
)

EventHook = Callable[[dict[str, Any]], None]


class ZaberRejected(CommandRejected):
    """A device answered ``RJ``: the command was not carried out. ``rejection`` (and
    ``code``) is the reason word as sent (``BADDATA``, ``PARKED``, …)."""

    def __init__(self, rejection: str, message: str, **kw: Any) -> None:
        self.rejection = rejection
        super().__init__(rejection, message, transient=rejection in TRANSIENT_REJECTIONS, **kw)


class ZaberSession:
    """Line-level exchange with the Zaber devices on ``bus``."""

    def __init__(
        self,
        bus: Bus,
        *,
        name: str,
        clock: Clock,
        checksums: bool,
        on_event: EventHook | None,
    ) -> None:
        self.bus = bus
        self.name = name
        self.clock = clock
        self.checksums = checksums
        self.on_event = on_event
        self.events: list[dict[str, Any]] = []
        #: alerts and info lines seen, and replies skipped (late or not ours), for logs
        self.alerts: list[ZaberLine] = []
        self.infos: list[ZaberLine] = []
        self.skipped: list[ZaberLine] = []
        self._id_lock = threading.Lock()
        self._next_id = 1

    # -- events -----------------------------------------------------------------
    def _event(self, kind: str, **fields: Any) -> None:
        info = {"event": kind, "device": self.name, **fields}
        self.events.append(info)
        if self.on_event is not None:
            try:
                self.on_event(dict(info))
            except Exception:  # a logging hook must not change what the stage does
                pass

    # -- ids ----------------------------------------------------------------------
    def _take_id(self) -> int:
        with self._id_lock:
            mid = self._next_id
            self._next_id = 0 if mid >= MAX_MESSAGE_ID else mid + 1
            return mid

    # -- commands -------------------------------------------------------------------
    def send_now(self, device: int, axis: int, command: str, *, note: str = "") -> None:
        """Write a command at once, from any thread, without waiting for its reply."""
        frame = encode_command(
            device, axis, command, message_id=self._take_id(), checksum=self.checksums
        )
        self.bus.write(frame, device=self.name, note=note)

    def request(
        self,
        device: int,
        axis: int,
        command: str,
        *,
        timeout_s: float | None = None,
        integer: bool = False,
        validate: Callable[[ZaberLine], object] | None = None,
    ) -> ZaberLine:
        """Send ``command`` to ``device axis`` and return its reply (``OK``).

        ``integer``: the reply's data must be one integer (a position, a
        setting); one that is not is a garbled reply (FrameError, asked again).
        ``validate(line)``: a ProtocolError it raises is a garbled reply too.

        ``RJ`` raises :class:`ZaberRejected`; no reply within ``timeout_s``
        (default: the bus timeout) raises DeviceTimeout; both after the bus's
        retries where transient.
        """
        mid = self._take_id()
        frame = encode_command(device, axis, command, message_id=mid, checksum=self.checksums)
        wait_s = self.bus.timeout_s if timeout_s is None else timeout_s
        describe = repr(frame.decode("ascii").strip())

        def read_reply(bus: Bus) -> ZaberLine:
            deadline = self.clock.now() + wait_s
            while True:
                raw = bus.read_line(max(deadline - self.clock.now(), 0.0), device=self.name)
                if raw is None:
                    raise DeviceTimeout(f"no reply within {wait_s:g} s")
                line = parse_line(raw)
                if line.kind == "alert":
                    self.alerts.append(line)
                    continue
                if line.kind == "info":
                    self.infos.append(line)
                    continue
                if line.message_id != mid or line.device != device or line.axis != axis:
                    self.skipped.append(line)  # a late reply to an earlier command
                    continue
                if line.rejected:
                    raise ZaberRejected(
                        line.data,
                        f"device {device} axis {axis} rejected {command!r}: "
                        f"RJ {describe_rejection(line.data)}",
                    )
                if integer and not line.data.lstrip("-").isdigit():
                    raise FrameError(f"garbled reply {line.text!r}: expected an integer")
                if validate is not None:
                    try:
                        validate(line)
                    except ProtocolError as exc:
                        raise FrameError(f"garbled reply: {exc.reason}") from None
                return line

        return self.bus.request(frame, read_reply, device=self.name, describe=describe)
