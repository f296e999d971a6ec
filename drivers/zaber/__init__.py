"""``zaber``: Zaber motion controllers and integrated stages over Zaber's ASCII protocol.

Serial at 115200 8N1 (or ``socket://`` for the TCP variants). In four parts,
each one job, all following Zaber's ASCII protocol manual
(https://www.zaber.com/protocol-manual?protocol=ASCII):

- :mod:`drivers.zaber.protocol`: commands out (message ids, optional LRC
  checksums) and one typed record per incoming line (:func:`parse_line`:
  replies, info, alerts); warning flags and rejection reasons by meaning.
- :mod:`drivers.zaber.settings`: an axis's own settings as a model of its
  motion (:class:`ZaberAxisSettings`): microstep grid, limits, speed and
  acceleration in device units and mm.
- :mod:`drivers.zaber.session`: one command, one reply paired by id
  (:class:`ZaberSession`), rejections as typed errors.
- :mod:`drivers.zaber.stage`: the stage (:class:`ZaberStage`): connect,
  home, move, stop (``stop``; ``estop`` only as the last resort).
- :mod:`drivers.zaber.config`: the bench-file settings (:class:`ZaberConfig`),
  registered in :mod:`drivers.registry`.

The names below are importable from ``drivers.zaber`` itself: the light
parts only (no transport), so that loading a bench file, which imports
:mod:`drivers.zaber.config` and so this package, opens no serial library.
The session and the stage are imported from their modules
(``from drivers.zaber.stage import ZaberStage``).
"""

from drivers.zaber.config import ZaberAxisConfig, ZaberConfig
from drivers.zaber.protocol import (
    REJECTION_REASONS,
    WARNING_FLAGS,
    ZaberLine,
    encode_command,
    lrc,
    parse_line,
    parse_warnings,
)
from drivers.zaber.settings import ZaberAxisSettings, accel_data, speed_data, zaber_limits

__all__ = [
    "REJECTION_REASONS",
    "WARNING_FLAGS",
    "ZaberAxisConfig",
    "ZaberAxisSettings",
    "ZaberConfig",
    "ZaberLine",
    "accel_data",
    "encode_command",
    "lrc",
    "parse_line",
    "parse_warnings",
    "speed_data",
    "zaber_limits",
]
