"""One session with a GRBL 1.1 controller: its lines, its alarms, the gentle opening, the soft reset.

:class:`GrblSession` owns what the controller said and what follows from it
(pushed messages and alarms recorded as they pass, the stage locked or in
need of a reset), sends a line and waits for its ``ok``, asks ``?``, and
opens the port. The rules are docs/reference.md §5 ("GRBL, as the real
firmware behaves"):

- Opening is gentle: wait briefly for a banner (a board that resets on open
  sends one; many do not), then ask ``?``. A status report means the board is
  alive and nothing is reset; only a board that answers nothing (or reports
  Sleep) is soft-reset, never one in Run, Jog or Hold (another program's
  motion). ``$$`` is then read once per connection into
  :class:`~drivers.grbl.settings.GrblSettings`.
- Alarms: an ``ALARM:N`` line ends any wait at once with
  :class:`~drivers.errors.StageAlarm`. In a critical alarm (1, 2, 3, 10)
  GRBL answers no ``?``, so nothing here asks one then. An ``ok`` arriving
  after a reset, before its banner, is the late answer to the line that
  caused the alarm, not to anything sent later.
- The soft reset after a hard or soft limit (``ALARM:1``/``ALARM:2``): GRBL
  1.1's report.c waits 500 ms after the alarm line (``report_alarm_message``'s
  ``delay_ms(500)``), says ``[MSG:Reset to continue]``, and protocol.c then
  clears any reset already received. So the reset waits for that message
  (at most :data:`RESET_MSG_WAIT_S`, and never less than
  :data:`ALARM_REPORT_DELAY_S` after the alarm); its banner is confirmed,
  and a reset that brings none is sent once more (:meth:`GrblSession._soft_reset`).
- Overrides and pins: the ``Ov:`` field (feed, rapid, spindle %) and ``Pn:``
  (limit switches X, Y, Z and other inputs) of the status reports are kept
  as they pass (:attr:`GrblSession.feed_override`, :meth:`GrblSession.limit_pins`).

``on_event`` (a callable taking one dict with an ``event`` key) is told of
what a run's events should say: recoveries, lost positions, stops.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

from drivers.base import Clock, Vec3
from drivers.bus import Bus
from drivers.errors import (
    CommandRejected,
    DeviceError,
    DeviceTimeout,
    HomingAlarm,
    LimitAlarm,
    StageAlarm,
    StageError,
)
from drivers.grbl import protocol
from drivers.grbl.protocol import GrblLine, GrblStatus, classify_line, parse_status
from drivers.grbl.settings import GrblSettings

#: how long to listen for a banner after opening before asking '?' (a board
#: that resets on open speaks within this; one that does not costs only this)
BANNER_BRIEF_S = 0.25
#: how long a board that reset on open (DTR) may take to boot and speak
BOOT_WAIT_S = 5.0
#: report.c's delay after an alarm line before GRBL listens for a reset (s)
ALARM_REPORT_DELAY_S = 0.5
#: the longest wait for [MSG:Reset to continue] after a critical alarm (s)
RESET_MSG_WAIT_S = 2.0
#: limit-switch letters of ``Pn:`` (the others: P probe, D door, H hold, R reset, S start)
LIMIT_PINS = "XYZ"

EventHook = Callable[[dict[str, Any]], None]


def alarm_kind(code: int) -> type[StageAlarm]:
    """The :class:`~drivers.errors.StageAlarm` kind of GRBL's ``ALARM:code`` by its
    meaning (protocol.ALARM_CODES): 1 hard and 2 soft limit, 6-10 homing failures;
    3 (reset in motion) and the probe failures stay plain alarms."""
    if code in (1, 2):
        return LimitAlarm
    if 6 <= code <= 10:
        return HomingAlarm
    return StageAlarm


_Error = TypeVar("_Error", bound=DeviceError)


class GrblSession:
    """The line-level exchange with one GRBL controller on ``bus``, and the state it implies."""

    def __init__(
        self,
        bus: Bus,
        *,
        name: str,
        clock: Clock,
        banner_timeout_s: float,
        boot_wait_s: float,
        on_event: EventHook | None,
    ) -> None:
        self.bus = bus
        self.name = name
        self.clock = clock
        self.on_event = on_event
        self.events: list[dict[str, Any]] = []  # what on_event was told, in order
        self.messages: list[str] = []  # [MSG:…] and other pushed text, for logs
        # how long the opening listens for a banner, and for a board that reset on open
        self.banner_timeout_s = banner_timeout_s
        self.boot_wait_s = boot_wait_s
        #: the controller's ``$$``, read once per connection (None until then)
        self.settings: GrblSettings | None = None
        self.last_status: GrblStatus | None = None
        self._attached = False
        self._session = 0
        self._ready = False  # unlocked and in G90 G21 on this connection
        self._locked = False
        self._needs_reset = False  # a critical alarm: GRBL ignores all but a soft reset
        self._position_lost = False  # GRBL cannot guarantee its position: re-home
        self._homed = False  # $H done on this connection (home_on_start)
        self._wco: Vec3 | None = None
        self._alarm: GrblLine | None = None  # an alarm line not yet raised to a caller
        self._last_alarm = 0
        # An alarm raised to the caller stays latched: the next move refuses
        # without sending anything; connect() or home() recovers.
        self._latched: StageAlarm | None = None
        self._stop = threading.Event()  # a stop was asked: abortable waits give up
        self._banners = 0  # banners seen (each one a reset of the board)
        # a critical alarm's [MSG:Reset to continue] not seen yet, and when (clock s)
        # its alarm line came: a reset before the message is discarded by GRBL
        self._awaiting_reset_msg = False
        self._critical_at = 0.0
        #: feed override in force, % (the ``Ov:`` field; 100 until one is seen)
        self.feed_override = 100
        #: the lowest feed override seen since the current move began, %
        self._lowest_override = 100

    def _error(self, kind: type[_Error], message: str, *, request: str = "") -> _Error:
        """An error of ``kind`` naming this stage and its bus (and the request, if one)."""
        return kind(message, device=self.name, bus=self.bus.name, request=request)

    # -- events -----------------------------------------------------------------
    def _event(self, kind: str, **fields: Any) -> None:
        info = {"event": kind, "device": self.name, **fields}
        self.events.append(info)
        if self.on_event is not None:
            try:
                self.on_event(dict(info))
            except Exception:  # a logging hook must not change what the stage does
                pass

    # -- lines -------------------------------------------------------------------
    def _next_line(self, timeout_s: float) -> GrblLine | None:
        """The next line, with pushed messages and alarms recorded as they pass."""
        raw = self.bus.read_line(max(timeout_s, 0.0), device=self.name)
        if raw is None:
            return None
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            # Garbage on a board reset is normal; keep it for the log, it is no reply.
            return GrblLine("other", raw.decode("ascii", "replace").strip())
        line = classify_line(text)
        if line.kind == "alarm":
            code = line.code or 0
            self._alarm = line
            self._last_alarm = code
            self._ready = False
            self._locked = True
            if code in protocol.CRITICAL_ALARMS:
                self._needs_reset = True
            if code in protocol.RESET_WINDOW_ALARMS:
                self._awaiting_reset_msg = True
                self._critical_at = self.clock.now()
            if code in protocol.POSITION_LOST_ALARMS and not self._position_lost:
                self._position_lost = True
                self._event(
                    "position_lost",
                    alarm=code,
                    reason=f"{text}: {protocol.ALARM_CODES.get(code, 'alarm')}",
                )
        elif line.kind == "message":
            self.messages.append(text)
            if "'$H'|'$X' to unlock" in text:
                self._locked = True
                self._ready = False
            elif text.startswith("[MSG:Reset to continue"):
                self._needs_reset = self._locked = True
                self._ready = False
                self._awaiting_reset_msg = False  # GRBL listens for a reset from now on
        elif line.kind == "banner":
            self._banners += 1
            # A reset happened (ours, or the board's): modes are gone, the
            # serial buffer and planner flushed, a critical alarm cleared.
            self._ready = False
            self._needs_reset = False
            self._awaiting_reset_msg = False
        elif line.kind == "status":
            self.last_status = parse_status(text)
            if self.last_status.wco is not None:
                self._wco = self.last_status.wco
            ov = self.last_status.fields.get("Ov", "").split(",")[0]
            if ov.isdigit() and int(ov) > 0:
                self.feed_override = int(ov)
                self._lowest_override = min(self._lowest_override, int(ov))
        return line

    def limit_pins(self, status: GrblStatus | None = None) -> str:
        """The limit switches a status report (default: the last) says are pressed: "X", "XZ", …"""
        status = status or self.last_status
        if status is None:
            return ""
        return "".join(c for c in status.fields.get("Pn", "") if c in LIMIT_PINS)

    def _alarm_error(self, during: str, line: GrblLine | None = None) -> StageAlarm:
        line = line or self._alarm
        code = (line.code if line is not None else None) or self._last_alarm
        text = line.text if line is not None else f"ALARM:{code}"
        self._alarm = None
        kind = alarm_kind(code)
        err = kind(
            code,
            f"{text} during {during}: {protocol.ALARM_CODES.get(code, 'unknown alarm')}. The stage is "
            "locked; the next connect recovers (soft reset, then "
            + ("$H" if self._position_lost else "$X")
            + ")",
            device=self.name,
            bus=self.bus.name,
            position_lost=code in protocol.POSITION_LOST_ALARMS,
        )
        self._latched = err
        return err

    def _command(
        self, command: str, timeout_s: float | None = None, *, abort_on_stop: bool = False
    ) -> None:
        """Send one line and wait for its ``ok``; error:N raises, ALARM:N raises at once.

        ``abort_on_stop`` (``$H``): a stop meanwhile soft-resets, since GRBL
        ignores a feed hold while homing.
        """
        timeout_s = self.bus.timeout_s if timeout_s is None else timeout_s
        with self.bus.transaction():
            self.bus.write(command.encode("ascii") + b"\n", device=self.name)
            deadline = self.clock.now() + timeout_s
            reset_sent = False
            while True:
                if abort_on_stop and self._stop.is_set() and not reset_sent:
                    self.bus.write(
                        protocol.SOFT_RESET,
                        device=self.name,
                        note=f"soft reset: stop during {command}",
                    )
                    reset_sent = True
                left = deadline - self.clock.now()
                line = self._next_line(min(left, 0.1) if abort_on_stop else left)
                if line is None:
                    if self.clock.now() < deadline:
                        continue
                    raise self._error(
                        DeviceTimeout,
                        f"no 'ok' within {timeout_s:g} s",
                        request=repr(command),
                    )
                if line.kind == "ok":
                    return
                if line.kind == "error":
                    code = line.code if line.code is not None else 0
                    raise CommandRejected(
                        code,
                        f"GRBL rejected it with {line.text}: {protocol.ERROR_CODES.get(code, 'unknown error')}",
                        device=self.name,
                        bus=self.bus.name,
                        request=repr(command),
                    )
                if line.kind == "alarm":
                    raise self._alarm_error(repr(command), line)
                if line.kind == "banner":
                    raise self._error(
                        StageError,
                        "the controller reset before answering",
                        request=repr(command),
                    )

    def _ask_status(
        self, timeout_s: float, *, raise_alarm: bool = True, during: str = "'?'"
    ) -> GrblStatus | None:
        """Send ``?``; the status report, or None if none came within ``timeout_s``.

        An ``ALARM:N`` arriving meanwhile raises it at once (``raise_alarm``).
        """
        with self.bus.transaction():
            self.bus.write(protocol.STATUS_QUERY, device=self.name)
            deadline = self.clock.now() + timeout_s
            while True:
                line = self._next_line(deadline - self.clock.now())
                if line is None:
                    return None
                if line.kind == "alarm" and raise_alarm:
                    raise self._alarm_error(during, line)
                if line.kind == "status":
                    assert self.last_status is not None
                    return self.last_status

    def query_status(self, during: str = "'?'") -> GrblStatus:
        """Send ``?`` and return the status report it brings (bus timeout).

        Never asked in a critical alarm (GRBL would not answer): that raises
        the alarm instead.
        """
        if self._needs_reset:
            raise self._latched or self._alarm_error(during)
        status = self._ask_status(self.bus.timeout_s, during=during)
        if status is None:
            if self._needs_reset:  # the alarm came with its MSG only
                raise self._latched or self._alarm_error(during)
            raise self._error(
                DeviceTimeout,
                f"no status report within {self.bus.timeout_s:g} s",
                request="'?'",
            )
        return status

    # -- start-up ---------------------------------------------------------------
    def _wait_banner(self, timeout_s: float) -> bool:
        """Read lines until a banner (True) or ``timeout_s`` (False).

        An ``ok`` seen here is the late answer to a line from before a reset.
        """
        deadline = self.clock.now() + timeout_s
        while self.clock.now() < deadline:
            line = self._next_line(min(deadline - self.clock.now(), 0.5))
            if line is None:
                continue
            if line.kind == "banner":
                return True
            if line.kind == "ok":
                self.messages.append("late 'ok' ignored (it answered a line from before a reset)")
        return False

    def _wait_reset_message(self) -> None:
        """After ALARM:1/2: read lines until ``[MSG:Reset to continue]`` (GRBL listens
        for a reset only then), at most RESET_MSG_WAIT_S after the alarm, and in any
        case until ALARM_REPORT_DELAY_S after it."""
        deadline = self._critical_at + RESET_MSG_WAIT_S
        while self._awaiting_reset_msg:
            left = deadline - self.clock.now()
            if left <= 0:
                break
            line = self._next_line(min(left, 0.1))
            if line is not None and line.kind == "banner":
                return  # the board reset on its own: nothing left to wait for
        if self._awaiting_reset_msg:
            self.messages.append(
                f"no [MSG:Reset to continue] within {RESET_MSG_WAIT_S:g} s of the alarm; "
                "resetting anyway"
            )
            self._awaiting_reset_msg = False
        rest = self._critical_at + ALARM_REPORT_DELAY_S - self.clock.now()
        if rest > 0:
            self.clock.sleep(rest)

    def _soft_reset(self, why: str) -> None:
        """0x18, then the banner (which also swallows any late ``ok``); after a hard
        or soft limit only once GRBL listens; a reset without a banner is sent once more."""
        for attempt in (1, 2):
            if self._awaiting_reset_msg:
                self._wait_reset_message()
            note = f"soft reset: {why}" + ("" if attempt == 1 else " (again: no banner)")
            self.bus.write(protocol.SOFT_RESET, device=self.name, note=note)
            self._ready = False
            if self._wait_banner(max(1.0, self.bus.timeout_s)):
                self._needs_reset = False
                return
        raise self._error(
            DeviceTimeout,
            f"no banner after the soft reset, sent twice ({why})",
            request="0x18",
        )

    def _attach(self) -> GrblStatus | None:
        """Open the port gently (docs/reference.md §5) and read ``$$``; nothing is reset that answers.

        Returns the status report the opening brought (None if already attached).
        """
        if self._attached and self._session == self.bus.opens:
            return None
        # First use, or the link dropped and the bus reopened it: a new session
        # (a board that resets on open has forgotten its modes).
        self._ready = self._homed = False
        self.settings = None
        self.bus.open()
        t0 = self.clock.now()
        banners = self._banners
        self._wait_banner(self.banner_timeout_s)
        status = self._ask_status(self.bus.timeout_s, raise_alarm=False)
        if status is None:
            # A board that reset on open may still be booting (its '?' lost):
            # listen for its banner, then ask again.
            rest = self.boot_wait_s - (self.clock.now() - t0)
            if self._banners > banners or (rest > 0 and self._wait_banner(rest)):
                status = self._ask_status(self.bus.timeout_s, raise_alarm=False)
        if status is None or status.state == "Sleep":
            # Silent (a critical alarm, or a board that lost its way) or asleep:
            # only a soft reset brings GRBL back.
            why = "no status report after opening" if status is None else "controller asleep"
            self._soft_reset(why)
            status = self._ask_status(self.bus.timeout_s, raise_alarm=False)
            if status is None:
                raise self._error(
                    DeviceTimeout,
                    f"GRBL on {self.bus.port} answers no status report, a soft reset "
                    "included: check the port, the baud rate (115200) and that the "
                    "controller runs GRBL 1.1",
                )
        self._alarm = None  # alarms pushed before we came are states to recover, not errors
        self._attached = True
        self._session = self.bus.opens
        if status.state == "Alarm":
            self._locked = True
        if status.state not in protocol.MOVING_STATES:
            self._read_settings()
        return status

    def _read_settings(self) -> GrblSettings:
        """``$$`` once per connection (GRBL refuses it during motion: error:8)."""
        lines: list[str] = []
        with self.bus.transaction():
            self.bus.write(b"$$\n", device=self.name)
            deadline = self.clock.now() + self.bus.timeout_s
            while True:
                line = self._next_line(deadline - self.clock.now())
                if line is None:
                    raise self._error(
                        DeviceTimeout,
                        f"'$$' not answered within {self.bus.timeout_s:g} s",
                        request="'$$'",
                    )
                if line.kind == "setting":
                    lines.append(line.text)
                elif line.kind == "ok":
                    break
                elif line.kind == "error":
                    raise self._error(StageError, f"GRBL refused '$$' with {line.text}")
                elif line.kind == "alarm":
                    raise self._alarm_error("'$$'", line)
        self.settings = GrblSettings.parse(lines, device=self.name)
        return self.settings

    def controller_settings(self) -> GrblSettings:
        """The controller's ``$$`` (opening the port gently if needed)."""
        self._attach()
        return self.settings or self._read_settings()
