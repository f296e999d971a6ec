"""The emulated GRBL 1.1 board's constants and EEPROM: its banner, its codes, its ``$$``.

From gnea/grbl: the banner is report.c's ``report_init_message``; the
messages are report.c's ``report_feedback_message`` texts; the 500 ms after
an alarm line is report.c's ``report_alarm_message`` (``delay_ms(500)``); the
override commands, limits and steps are config.h's ``CMD_*_OVR_*`` and
``*_OVERRIDE*`` defaults (also doc/markdown/commands.md); the error
and alarm numbers are ``doc/csv/error_codes_en_US.csv`` and
``alarm_codes_en_US.csv``; the planner holds 15 blocks (what ``$I`` reports
in ``[OPT:V,15,128]``); the status-report refresh counts are report.c's
``REPORT_WCO_REFRESH_*`` and ``REPORT_OVR_REFRESH_*``. The ``$$`` table
follows ``doc/markdown/settings.md``'s numbering; ``$20=1`` needs ``$22=1``
(``error:10``), so no board powers up that way. Power-up in Alarm when
``$22=1`` is main.c's ``HOMING_INIT_LOCK``.
"""

from __future__ import annotations

from dataclasses import dataclass

VERSION = "1.1h"
BANNER = f"Grbl {VERSION} ['$' for help]"
BOOT_S = 0.05  # wall seconds from the port opening (DTR reset) to the banner
UNLOCK_MSG = "[MSG:'$H'|'$X' to unlock]"
RESET_MSG = "[MSG:Reset to continue]"
CHECK_LIMITS_MSG = "[MSG:Check Limits]"
#: report_alarm_message's delay after ``ALARM:N`` (wall seconds: the firmware's
#: own time); in a critical alarm a reset received meanwhile is discarded
ALARM_REPORT_DELAY_S = 0.5
#: travel off a pressed limit switch before it lets go (mm along its axis)
SWITCH_RELEASE_MM = 0.1
# config.h: real-time override bytes and their limits (percent)
CMD_FEED_OVR_RESET, CMD_FEED_OVR_COARSE_PLUS, CMD_FEED_OVR_COARSE_MINUS = 0x90, 0x91, 0x92
CMD_FEED_OVR_FINE_PLUS, CMD_FEED_OVR_FINE_MINUS = 0x93, 0x94
CMD_RAPID_OVR_RESET, CMD_RAPID_OVR_MEDIUM, CMD_RAPID_OVR_LOW = 0x95, 0x96, 0x97
CMD_SPINDLE_OVR = range(0x99, 0x9E)  # reset, coarse +/−, fine +/−
FEED_OVR_MIN, FEED_OVR_MAX = 10, 200
SPINDLE_OVR_MIN, SPINDLE_OVR_MAX = 10, 200
RAPID_OVR_MEDIUM, RAPID_OVR_LOW = 50, 25
PLANNER_BLOCKS = 15
AXIS_LETTERS = "XYZ"

# GRBL 1.1 error and alarm codes used here (gnea/grbl doc/csv)
ERR_INVALID_STATEMENT = 3
ERR_SETTING_DISABLED = 5
ERR_NOT_IDLE = 8
ERR_LOCKED = 9
ERR_SOFT_LIMIT_NEEDS_HOMING = 10
ERR_JOG_TRAVEL = 15
ALARM_HARD_LIMIT = 1
ALARM_SOFT_LIMIT = 2
ALARM_ABORT_CYCLE = 3
ALARM_HOMING_RESET = 6
ALARM_HOMING_APPROACH = 9
CRITICAL = (ALARM_HARD_LIMIT, ALARM_SOFT_LIMIT)

# how often a status report carries WCO and Ov, idle and busy (grbl's interface
# document, "Real-time Status Reports": WCO every 10 to 30 reports, Ov every 10 to 20)
WCO_IDLE, WCO_BUSY, OVR_IDLE, OVR_BUSY = 10, 30, 10, 20


@dataclass(frozen=True)
class BoardSettings:
    """The emulated board's EEPROM at power-up (``$$``). Per-axis values apply to x, y, z."""

    steps_per_mm: float = 1000.0  # $100–$102
    max_rate_mm_min: float = 1000.0  # $110–$112
    accel_mm_s2: float = 50.0  # $120–$122
    max_travel_mm: tuple[float, float, float] | None = None  # $130–$132; default travel lengths
    soft_limits: bool = False  # $20
    homing_enabled: bool = True  # $22: power-up in Alarm, $H available
    homing_seek_mm_min: float = 500.0  # $25
    homing_pulloff_mm: float = 1.0  # $27
    status_mask: int = 1  # $10: 1 MPos, 0 WPos (+ WCO)
    reset_on_open: bool = False  # an Arduino that reboots when the port opens (DTR)


def eeprom(board: BoardSettings, lengths: tuple[float, ...]) -> dict[int, float]:
    """``$$`` as the board's EEPROM holds it (settings.md numbering); ``lengths``: $130–$132, mm."""
    if board.soft_limits and not board.homing_enabled:
        raise ValueError("GRBL refuses $20=1 without $22=1 (error:10)")
    values: dict[int, float] = {
        0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: board.status_mask,
        11: 0.010, 12: 0.002, 13: 0, 20: int(board.soft_limits), 21: 0,
        22: int(board.homing_enabled), 23: 0, 24: 25.0, 25: board.homing_seek_mm_min,
        26: 250, 27: board.homing_pulloff_mm, 30: 1000, 31: 0, 32: 0,
    }  # fmt: skip
    for i in range(3):
        values[100 + i] = board.steps_per_mm
        values[110 + i] = board.max_rate_mm_min
        values[120 + i] = board.accel_mm_s2
        values[130 + i] = float(lengths[i])
    return values


def format_setting(n: int, v: float) -> str:
    """GRBL prints integer settings bare and the others with 3 decimals."""
    if n in (0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 30, 31, 32):
        return str(int(v))
    return f"{v:.3f}"
