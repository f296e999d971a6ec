"""``dro-ascii``: a digital readout box reading the three rulers over RS-232.

The box answers the command ``R`` with one line::

    X+123.4567 Y-0.1230 Z+5.0000<LF>

in mm, with as many decimals as its resolution setting gives (3 at 1 µm,
4 at 0.1 µm). Anything else — a missing axis, a value without digits, a line
cut short — is an error, never a zero: a metrology reading that silently
becomes 0 is worse than no reading.
"""

from __future__ import annotations

import re
import time

from drivers.base import LinearEncoders
from drivers.bus import Bus
from drivers.dro_config import DroAsciiConfig
from drivers.errors import DeviceTimeout, ProtocolError

READ_COMMAND = b"R"
_NUMBER = r"([+-]?\d+(?:\.\d+)?)"
_LINE = re.compile(rf"X\s*{_NUMBER}\s+Y\s*{_NUMBER}\s+Z\s*{_NUMBER}")
MAX_LINE = 128  # a valid line is ~40 characters; a longer one is noise


def parse_dro_line(line: bytes) -> dict[str, float]:
    """``X+1.2345 Y-0.1230 Z+5.0000`` (CR/LF stripped) → mm per axis; ProtocolError if malformed."""
    try:
        text = line.decode("ascii").strip("\r\n")
    except UnicodeDecodeError:
        raise ProtocolError(f"non-ASCII reply {line!r}") from None
    m = _LINE.fullmatch(text.strip())
    if m is None:
        raise ProtocolError(f"malformed DRO line {text!r} (expected 'X±n.nnnn Y±n.nnnn Z±n.nnnn')")
    return {"x": float(m.group(1)), "y": float(m.group(2)), "z": float(m.group(3))}


class DroAscii(LinearEncoders):
    """The rulers as one DRO reads them; positions in mm (stage machine frame)."""

    def __init__(self, bus: Bus, *, name: str = "encoders") -> None:
        self.bus = bus
        self.name = name

    @classmethod
    def from_config(cls, cfg: DroAsciiConfig, bus: Bus, *, name: str = "encoders") -> DroAscii:
        del cfg  # the DRO has no settings beyond its bus
        return cls(bus, name=name)

    def _reply(self, bus: Bus) -> dict[str, float]:
        started = time.monotonic()
        line = bus.read_line(bus.timeout_s, device=self.name)
        if line is None:
            partial = bus.pending_partial()
            if not partial:
                raise DeviceTimeout(f"no reply within {bus.timeout_s:g} s")
            bus.log_rx(partial, device=self.name, note="partial line")
            # transient: a cut line is the ASCII form of a corrupt frame: retry
            raise ProtocolError(
                f"partial line {partial!r} (no LF within {time.monotonic() - started:.3f} s)",
                transient=True,
            )
        if len(line) > MAX_LINE:
            raise ProtocolError(f"line of {len(line)} bytes is not a DRO reading")
        try:
            return parse_dro_line(line)
        except ProtocolError as err:
            # no CRC on this link: a garbled line is retried
            raise ProtocolError(
                err.reason, device=err.device, bus=err.bus, request=err.request, transient=True
            ) from None

    def read(self) -> dict[str, float]:
        """Position in mm per axis, from one ``R`` request."""
        return self.bus.request(READ_COMMAND, self._reply, device=self.name, describe="'R'")
