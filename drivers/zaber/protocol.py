"""Zaber's ASCII protocol as a driver reads it: commands out, one typed record per line in.

From Zaber's ASCII protocol manual (https://www.zaber.com/protocol-manual?protocol=ASCII,
"Message Format"; firmware 6: https://www.zaber.com/wiki/Manuals/ASCII_Protocol_Manual):

- A **command** is ``/`` then the device address, the axis number, an optional
  message id, the command and its data, then a newline:
  ``/1 1 12 move abs 10000\\n``. Device 0 addresses every device, axis 0
  the whole device. The message id (0–99) is echoed in the reply, so a reply
  is paired with its command by id, not by order.
- An optional **checksum** follows a colon: two hex digits of the LRC of the
  bytes between the message type character and the colon (their sum modulo
  256, two's-complemented), so that those bytes plus the checksum sum to 0
  modulo 256 (manual, "Command Checksums"; replies carry one too when
  ``comm.checksum`` is 1).
- Devices answer every command addressed to them with a **reply**
  ``@01 1 12 OK IDLE -- 10000\\r\\n``: device address (two digits), axis,
  the id when one was sent, the reply flag (``OK`` accepted, ``RJ``
  rejected, the data then being the reason), the status (``BUSY`` while the
  axis moves, else ``IDLE``), the warning flag (the highest-priority warning
  active, ``--`` for none) and the data.
- **Info** lines ``#01 1 12 text`` follow some replies; **alerts**
  ``!01 1 IDLE --`` are pushed unprompted (when ``comm.alert`` is 1, e.g. at
  the end of a move).

:func:`parse_line` turns one line into one :class:`ZaberLine`, once; warning
flags and rejection reasons are read by their meaning through
:data:`WARNING_FLAGS` and :data:`REJECTION_REASONS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from drivers.errors import FrameError, ProtocolError

#: Zaber ASCII's default baud rate on the serial line (firmware 7: 115200 8N1)
ZABER_BAUDRATE = 115200
#: message ids the protocol allows (manual, "Message IDs": 0 to 99)
MAX_MESSAGE_ID = 99

NO_WARNING = "--"

#: warning flags (manual, "Warning Flags"), each with its meaning. F: faults (motion
#: stopped or refused), W: warnings, N: notices. The reply's warning field carries
#: the highest-priority one; ``warnings`` lists them all.
WARNING_FLAGS: dict[str, str] = {
    "FF": "critical system error",
    "FN": "peripheral not supported",
    "FZ": "peripheral inactive",
    "FH": "hardware emergency stop: driver disabled",
    "FV": "overvoltage or undervoltage: driver disabled",
    "FO": "driver disabled (at start-up or by command)",
    "FC": "current inrush error",
    "FM": "motor temperature error",
    "FD": "driver disabled",
    "FQ": "encoder error",
    "FI": "index error",
    "FA": "analog encoder sync error",
    "FR": "overdrive limit exceeded",
    "FS": "stalled and stopped",
    "FB": "stream bounds error",
    "FP": "interpolated path deviation",
    "FE": "limit error",
    "FT": "excessive twist",
    "WL": "unexpected limit trigger",
    "WV": "voltage out of range",
    "WT": "controller temperature high",
    "WS": "stalled with recovery",
    "WM": "displaced when stationary",
    "WP": "invalid calibration type",
    "WR": "no reference position (not homed)",
    "WH": "device not homed",
    "NC": "manual control (knob or joystick moved the axis)",
    "NI": "movement interrupted (a new command or a stop ended the move early)",
    "ND": "stream discontinuity",
    "NR": "value rounded",
    "NT": "value truncated",
    "NU": "setting update pending",
    "NJ": "joystick calibrating",
    "NB": "firmware update mode",
}

#: flags after which the axis does not know where it is (re-home before trusting it)
POSITION_LOST_FLAGS = frozenset({"FS", "FQ", "FI", "FA", "FE", "WL", "WR", "WH"})
#: flags of an axis whose driver is off: nothing moves until ``driver enable``
DRIVER_OFF_FLAGS = frozenset({"FD", "FO", "FH", "FV", "FZ", "FN"})
#: flags that need homing before moves are trusted
NEEDS_HOME_FLAGS = frozenset({"WR", "WH"})
#: faults (F) and the warnings that end a move in error; notices (N) and the
#: other warnings are reported, not raised
MOVE_FAULT_FLAGS = frozenset(f for f in WARNING_FLAGS if f.startswith("F")) | {"WL"}

#: rejection reasons (manual, "Reply Data: rejection reasons")
REJECTION_REASONS: dict[str, str] = {
    "AGAIN": "the device could not process the command now; send it again",
    "BADAXIS": "the axis number does not exist on the device",
    "BADCOMMAND": "the command or setting is not recognised",
    "BADDATA": "the data is out of range or malformed",
    "BADMESSAGEID": "the message id is not a number from 0 to 99",
    "BADSPLIT": "the command was split over several messages incorrectly",
    "BUSY": "the device is busy (the command cannot run while it moves)",
    "DEVICEONLY": "the command applies to the whole device (axis 0), not one axis",
    "DRIVERDISABLED": "the axis's driver is disabled ('driver enable' turns it on)",
    "FULL": "a buffer is full",
    "INACTIVE": "the axis has no peripheral, or the peripheral is inactive",
    "LIMITERROR": "the move is beyond the axis's limits",
    "LOCKSTEP": "the axis is part of a lockstep group",
    "NOACCESS": "the command needs a higher access level",
    "NOTSUPPORTED": "the device does not support this command",
    "PARKED": "the axis is parked ('tools parking unpark' releases it)",
    "REMOTE": "the axis is under the control of another device",
    "STATUSBUSY": "the command needs the axis idle",
    "SYSTEMERROR": "the device has a critical system error",
}
#: rejections the manual says to retry as they are
TRANSIENT_REJECTIONS = frozenset({"AGAIN"})

Kind = Literal["reply", "info", "alert"]


def lrc(body: bytes) -> int:
    """The LRC of a message body (the bytes after the type character, before ':')."""
    return (-sum(body)) & 0xFF


def encode_command(
    device: int,
    axis: int,
    command: str,
    *,
    message_id: int | None = None,
    checksum: bool = False,
) -> bytes:
    """``/device axis [id] command[:CC]\\n`` as bytes (ASCII)."""
    parts = [str(device), str(axis)]
    if message_id is not None:
        if not 0 <= message_id <= MAX_MESSAGE_ID:
            raise ValueError(f"message id {message_id} outside 0-{MAX_MESSAGE_ID}")
        parts.append(str(message_id))
    parts.append(command)
    body = " ".join(parts).encode("ascii")
    if checksum:
        body += b":" + f"{lrc(body):02X}".encode("ascii")
    return b"/" + body + b"\n"


@dataclass(frozen=True)
class ZaberLine:
    """One line from a Zaber device, parsed once.

    ``kind``: reply (``@``), info (``#``) or alert (``!``). ``flag`` (OK/RJ)
    only on replies; ``status`` (BUSY/IDLE) and ``warning`` on replies and
    alerts; ``data`` is the rest (a rejection's reason, a value, an info
    text). ``message_id`` is None when the command carried none.
    """

    kind: Kind
    device: int
    axis: int
    message_id: int | None
    flag: str | None
    status: str | None
    warning: str
    data: str
    text: str

    @property
    def rejected(self) -> bool:
        return self.flag == "RJ"

    @property
    def busy(self) -> bool:
        return self.status == "BUSY"

    @property
    def values(self) -> list[str]:
        """The data split on spaces (a device-wide ``get`` gives one value per axis)."""
        return self.data.split()

    def integer(self) -> int:
        """The data as one integer (microsteps, device units); ProtocolError otherwise."""
        try:
            return int(self.data)
        except ValueError:
            raise ProtocolError(f"expected an integer in {self.text!r}") from None

    def number(self) -> float:
        try:
            return float(self.data)
        except ValueError:
            raise ProtocolError(f"expected a number in {self.text!r}") from None


_KINDS: dict[str, Kind] = {"@": "reply", "#": "info", "!": "alert"}


def _split_checksum(text: str) -> str:
    """The message without its checksum, verified (FrameError when it does not add up)."""
    body = text[1:]
    # A checksum is a colon and two hex digits at the very end; an info text may
    # hold other colons.
    if len(body) >= 3 and body[-3] == ":" and all(c in "0123456789ABCDEFabcdef" for c in body[-2:]):
        payload, given = body[:-3], int(body[-2:], 16)
        if (sum(payload.encode("ascii")) + given) & 0xFF:
            raise FrameError(
                f"bad checksum in {text!r} (expected {lrc(payload.encode('ascii')):02X})"
            )
        return text[0] + payload
    return text


def parse_line(raw: bytes | str) -> ZaberLine:
    """One line (reply, info or alert) → :class:`ZaberLine`.

    A line that is none of them, or is malformed, or whose checksum does not
    add up, is a :class:`~drivers.errors.FrameError`: on a serial line that is
    a garbled reply, and the bus owner asks again (transient).
    """
    if isinstance(raw, bytes):
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise FrameError(f"non-ASCII bytes in a reply: {raw!r}") from None
    else:
        text = raw.strip()
    kind = _KINDS.get(text[:1])
    if kind is None:
        raise FrameError(f"not a Zaber reply, info or alert line: {text!r}")
    text_full = text
    text = _split_checksum(text)
    tokens = text[1:].split(" ")
    try:
        device, axis = int(tokens[0]), int(tokens[1])
    except (IndexError, ValueError):
        raise FrameError(f"no device and axis numbers in {text_full!r}") from None
    rest = tokens[2:]
    message_id: int | None = None
    if kind == "reply":
        if rest and rest[0].isdigit():
            message_id = int(rest.pop(0))
        if len(rest) < 3 or rest[0] not in ("OK", "RJ") or rest[1] not in ("BUSY", "IDLE"):
            raise FrameError(f"malformed reply {text_full!r}")
        return ZaberLine(
            kind, device, axis, message_id, rest[0], rest[1], rest[2], " ".join(rest[3:]), text_full
        )
    if kind == "info":
        if rest and rest[0].isdigit() and len(rest) > 1:
            message_id = int(rest.pop(0))
        return ZaberLine(
            kind, device, axis, message_id, None, None, NO_WARNING, " ".join(rest), text_full
        )
    # alert: !dd a STATUS WARNING [data]
    if len(rest) < 2 or rest[0] not in ("BUSY", "IDLE"):
        raise FrameError(f"malformed alert {text_full!r}")
    return ZaberLine(
        kind, device, axis, None, None, rest[0], rest[1], " ".join(rest[2:]), text_full
    )


def describe_flag(flag: str) -> str:
    """``FS (stalled and stopped)``; an unknown flag is named as it came."""
    meaning = WARNING_FLAGS.get(flag)
    return f"{flag} ({meaning})" if meaning else f"{flag} (warning flag unknown to this driver)"


def describe_rejection(reason: str) -> str:
    meaning = REJECTION_REASONS.get(reason)
    return f"{reason} ({meaning})" if meaning else f"{reason or 'no reason given'}"


def parse_warnings(line: ZaberLine) -> list[str]:
    """The flags of a ``warnings`` reply: ``02 FS WR`` → ``["FS", "WR"]``."""
    values = line.values
    if not values:
        raise ProtocolError(f"empty 'warnings' reply {line.text!r}")
    try:
        count = int(values[0])
    except ValueError:
        raise ProtocolError(f"'warnings' reply without a count: {line.text!r}") from None
    flags = values[1:]
    if len(flags) != count:
        raise ProtocolError(
            f"'warnings' reply counts {count} flags but lists {len(flags)}: {line.text!r}"
        )
    return flags
