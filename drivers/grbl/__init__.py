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

- :mod:`drivers.grbl.config`: its bench-file section (:class:`GrblConfig`),
  registered in :mod:`drivers.registry`.

The names below are importable from ``drivers.grbl`` itself: the light
parts only (no transport), so that loading a bench file, which imports
:mod:`drivers.grbl.config` and so this package, opens no serial library.
The session and the stage are imported from their modules
(``from drivers.grbl.stage import GrblStage``).
"""

from drivers.grbl.config import GrblConfig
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
from drivers.grbl.settings import MPOS_ROUNDING_MM, GrblSettings, move_timeout_s

__all__ = [
    "ALARM_CODES",
    "BANNER_PREFIX",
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
    "GrblConfig",
    "GrblLine",
    "GrblSettings",
    "GrblStatus",
    "classify_line",
    "move_timeout_s",
    "parse_status",
]
