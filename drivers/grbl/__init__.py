"""``grbl``: a three-axis stepper stage under a GRBL 1.1 controller (USB serial, 115200 8N1).

The driver in four parts, each one job, all following docs/reference.md §5
("GRBL, as the real firmware behaves"):

- :mod:`drivers.grbl.protocol`: the line protocol as a driver reads it —
  real-time bytes, every incoming line classified by its first character
  (:func:`classify_line`), status reports parsed (:func:`parse_status`),
  GRBL's error and alarm codes.
- :mod:`drivers.grbl.settings`: the controller's ``$$`` as a model of the
  machine (:class:`GrblSettings`): step grid, rate clamp, trapezoidal
  timing, soft-limit box.
- :mod:`drivers.grbl.session`: one session with the controller
  (:class:`GrblSession`): lines and their ``ok``, alarms as they pass, the
  gentle opening, the soft reset.
- :mod:`drivers.grbl.stage`: the stage (:class:`GrblStage`): recover, home,
  move, stop.

The names below are importable from ``drivers.grbl`` itself.
"""

from drivers.grbl.protocol import (
    ALARM_CODES,
    BANNER_PREFIX,
    CRITICAL_ALARMS,
    CYCLE_START,
    ERROR_CODES,
    FEED_HOLD,
    JOG_CANCEL,
    MOVING_STATES,
    POSITION_LOST_ALARMS,
    RESET_WINDOW_ALARMS,
    SOFT_RESET,
    STATUS_QUERY,
    GrblLine,
    GrblStatus,
    classify_line,
    parse_status,
)
from drivers.grbl.session import BANNER_BRIEF_S, BOOT_WAIT_S, EventHook, GrblSession
from drivers.grbl.settings import MPOS_ROUNDING_MM, GrblSettings, move_timeout_s
from drivers.grbl.stage import GrblStage, SoftLimitTargetError

__all__ = [
    "ALARM_CODES",
    "BANNER_BRIEF_S",
    "BANNER_PREFIX",
    "BOOT_WAIT_S",
    "CRITICAL_ALARMS",
    "CYCLE_START",
    "ERROR_CODES",
    "FEED_HOLD",
    "JOG_CANCEL",
    "MOVING_STATES",
    "MPOS_ROUNDING_MM",
    "POSITION_LOST_ALARMS",
    "RESET_WINDOW_ALARMS",
    "SOFT_RESET",
    "STATUS_QUERY",
    "EventHook",
    "GrblLine",
    "GrblSession",
    "GrblSettings",
    "GrblStage",
    "GrblStatus",
    "SoftLimitTargetError",
    "classify_line",
    "move_timeout_s",
    "parse_status",
]
