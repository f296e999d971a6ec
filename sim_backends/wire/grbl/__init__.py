"""A GRBL 1.1 controller on a socket, moving the physical model.

Written from GRBL 1.1's own documentation and sources (gnea/grbl):
``doc/markdown/interface.md`` (the line protocol, push messages, status
reports), ``commands.md`` (``$`` commands, real-time bytes), ``settings.md``
(``$$`` numbering), ``doc/csv/error_codes_en_US.csv`` and
``alarm_codes_en_US.csv``, and ``grbl/protocol.c``, ``motion_control.c``
(``mc_reset``), ``limits.c``, ``planner.c``, ``report.c``, ``system.c``,
``main.c``. Each module's docstring says what it does and where each
behaviour comes from:

- :mod:`.board`: the board's constants (banner, messages, error and alarm
  numbers) and its EEPROM (:class:`BoardSettings`, the ``$$`` table).
- :mod:`.motion`: one planner block, a trapezoid from rest to rest, and a
  feed hold on it.
- :mod:`.machine`: the board without its link (:class:`GrblMachine`):
  whole steps, the planner on the model's clock, states and status reports,
  feed hold, soft reset, alarms.
- :mod:`.emulator`: the board on its line (:class:`GrblEmulator`):
  ``socket://127.0.0.1:PORT``, real-time bytes, lines, ``$`` commands,
  G-code (parsed by :mod:`sim_backends.wire.gcode`), homing, soft limits.

The names below are importable from ``sim_backends.wire.grbl`` itself.
"""

from sim_backends.wire.grbl.board import BANNER, BOOT_S, VERSION, BoardSettings
from sim_backends.wire.grbl.emulator import GrblEmulator
from sim_backends.wire.grbl.machine import GrblMachine

__all__ = ["BANNER", "BOOT_S", "VERSION", "BoardSettings", "GrblEmulator", "GrblMachine"]
