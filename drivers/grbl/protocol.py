"""GRBL 1.1's line protocol, as a driver reads it: real-time bytes, line classes, status reports.

GRBL answers every line it is sent with ``ok`` or ``error:N``, and pushes
other lines at any time: ``ALARM:N``, ``[MSG:…]`` and friends, the banner
``Grbl 1.1h ['$' for help]`` after a reset, and ``<Idle|MPos:…|FS:…>`` in
answer to the real-time byte ``?``. Every incoming line is classified by its
first character (:func:`classify_line`), as GRBL 1.1's interface document
prescribes; a status report is parsed by :func:`parse_status`. The error and
alarm codes are gnea/grbl's own tables; which alarms are critical (GRBL
answers no ``?`` until a soft reset) and which lose the position follow
docs/reference.md §5 ("GRBL, as the real firmware behaves").
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.base import Vec3
from drivers.errors import ProtocolError

# Real-time bytes: acted on by GRBL the moment they arrive, outside the line buffer.
STATUS_QUERY = b"?"
FEED_HOLD = b"!"
CYCLE_START = b"~"
SOFT_RESET = b"\x18"
JOG_CANCEL = b"\x85"

BANNER_PREFIX = "Grbl "

#: alarms after which GRBL answers nothing but a soft reset (docs/reference.md §5)
CRITICAL_ALARMS = frozenset({1, 2, 3, 10})
#: alarms GRBL reports with a 500 ms delay, then "[MSG:Reset to continue]", and
#: only then listens for a reset (report.c report_alarm_message; protocol.c)
RESET_WINDOW_ALARMS = frozenset({1, 2})
#: alarms after which GRBL says the position is not guaranteed (re-home)
POSITION_LOST_ALARMS = frozenset({1, 3, 6, 7, 8, 9, 10})
#: states in which the board is moving for someone: never reset it
MOVING_STATES = frozenset({"Run", "Jog", "Hold", "Home"})

#: GRBL 1.1 error codes (doc/csv/error_codes_en_US.csv of gnea/grbl)
ERROR_CODES: dict[int, str] = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    3: "'$' system command was not recognized or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle is not enabled via settings ($22)",
    6: "minimum step pulse time must be greater than 3 µs",
    7: "EEPROM read failed; reset and restored to default values",
    8: "'$' command cannot be used unless GRBL is idle",
    9: "G-code locked out during alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "max characters per line exceeded; line was not executed",
    12: "'$' setting value exceeds the maximum step rate supported",
    13: "safety door detected as opened and door state initiated",
    14: "build info or startup line exceeded EEPROM line length limit",
    15: "jog target exceeds machine travel; command ignored",
    16: "jog command with no '=' or contains prohibited G-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid G-code command found in block",
    21: "more than one G-code command from same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    23: "G-code command in block requires an integer value",
    24: "two G-code commands that both require the use of the XYZ axis words were detected",
    25: "a G-code word was repeated in the block",
    26: "a G-code command requires XYZ axis words in the block, but none were detected",
    27: "N line number value is not within the valid range of 1 - 9,999,999",
    28: "a G-code command is missing some required P or L value words",
    29: "GRBL supports six work coordinate systems G54-G59; G59.1-G59.3 are not supported",
    30: "G53 requires either a G0 seek or G1 feed motion mode to be active",
    31: "there are unused axis words in the block and G80 motion mode cancel is active",
    32: "a G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane",
    33: "the motion command has an invalid target",
    34: "a G2 or G3 arc, traced with the radius definition, had a mathematical error",
    35: "a G2 or G3 arc, traced with the offset definition, is missing the IJK offset word",
    36: "there are unused, leftover G-code words that aren't used by any command in the block",
    37: "G43.1 dynamic tool length offset cannot apply an offset to an axis other than its configured axis",
    38: "tool number greater than max supported value",
}

#: GRBL 1.1 alarm codes (doc/csv/alarm_codes_en_US.csv of gnea/grbl)
ALARM_CODES: dict[int, str] = {
    1: "hard limit triggered; machine position is likely lost, re-homing is highly recommended",
    2: "G-code motion target exceeds machine travel (soft limit); position retained, may be unlocked",
    3: "reset while in motion; position cannot be guaranteed, re-homing is highly recommended",
    4: "probe fail: the probe is not in the expected initial state before the probe cycle",
    5: "probe fail: the probe did not contact the workpiece within the programmed travel",
    6: "homing fail: reset during active homing cycle",
    7: "homing fail: safety door was opened during active homing cycle",
    8: "homing fail: cycle failed to clear limit switch when pulling off (check pull-off, wiring)",
    9: "homing fail: could not find limit switch within search distance",
    10: "homing fail: could not find the second limit switch for self-squaring",
}


# -- incoming lines -------------------------------------------------------------
@dataclass(frozen=True)
class GrblLine:
    """One line from GRBL. ``kind``: ok, error, alarm, status, message, banner, setting, other."""

    kind: str
    text: str
    code: int | None = None


def _code(text: str, prefix: str) -> int | None:
    rest = text[len(prefix) :]
    return int(rest) if rest.isdigit() else None


def classify_line(text: str) -> GrblLine:
    """Classify by the first character, as GRBL 1.1's interface document prescribes."""
    first = text[:1]
    if first == "o" and text == "ok":
        return GrblLine("ok", text)
    if first == "e" and text.startswith("error:"):
        return GrblLine("error", text, _code(text, "error:"))
    if first == "A" and text.startswith("ALARM:"):
        return GrblLine("alarm", text, _code(text, "ALARM:"))
    if first == "<" and text.endswith(">"):
        return GrblLine("status", text)
    if first == "[" and text.endswith("]"):
        return GrblLine("message", text)
    if first == "G" and text.startswith(BANNER_PREFIX):
        return GrblLine("banner", text)
    if first == "$":
        return GrblLine("setting", text)  # $N=value and $N=… lines of a '$$' dump
    return GrblLine("other", text)


@dataclass(frozen=True)
class GrblStatus:
    """A parsed ``<State|MPos:x,y,z|…>`` report; positions in mm."""

    state: str  # Idle, Run, Hold, Jog, Alarm, Door, Check, Home, Sleep
    substate: int | None = None
    mpos: Vec3 | None = None
    wpos: Vec3 | None = None
    wco: Vec3 | None = None
    fields: dict[str, str] = field(default_factory=dict)


def _vec3(text: str, where: str) -> Vec3:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts[:3])
    except ValueError:
        raise ProtocolError(f"bad coordinates {text!r} in {where}") from None
    if len(values) != 3:
        raise ProtocolError(f"expected three coordinates in {where}, got {text!r}")
    return values


def parse_status(text: str) -> GrblStatus:
    """``<Idle|MPos:1.000,2.000,3.000|FS:0,0|WCO:0.000,0.000,0.000>`` → GrblStatus."""
    if not (text.startswith("<") and text.endswith(">")):
        raise ProtocolError(f"not a status report: {text!r}")
    parts = text[1:-1].split("|")
    state, _, sub = parts[0].partition(":")
    fields = {}
    for part in parts[1:]:
        key, _, value = part.partition(":")
        fields[key] = value
    return GrblStatus(
        state=state,
        substate=int(sub) if sub.isdigit() else None,
        mpos=_vec3(fields["MPos"], text) if "MPos" in fields else None,
        wpos=_vec3(fields["WPos"], text) if "WPos" in fields else None,
        wco=_vec3(fields["WCO"], text) if "WCO" in fields else None,
        fields=fields,
    )
