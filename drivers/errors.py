"""Typed errors raised by devices, real and simulated.

Every error names the device it concerns (``device``) and, where there is
one, the bus (``bus``) and the request that failed, so that the message a
user sees says where to look. ``transient`` errors may be retried by the
bus owner; the others fail at once.
"""

from __future__ import annotations

from typing import Any


class DeviceError(Exception):
    """A device or its transport failed (exit 1: hardware).

    The root of the device layer's errors. It cannot derive from
    :class:`orthod.errors.OrthodError`: ``drivers`` imports nothing of
    ``orthod`` (and the estimator, which raises OrthodErrors, nothing of
    ``drivers``); ``orthod``'s entry points map both families to exit codes.

    ``transient`` (given at construction; default: the class's) marks an
    error the bus owner may retry.
    """

    transient: bool = False
    exit_code = 1

    def __init__(
        self,
        message: str,
        *,
        device: str = "",
        bus: str = "",
        request: str = "",
        transient: bool | None = None,
    ) -> None:
        self.device = device
        self.bus = bus
        self.request = request
        self.reason = message
        if transient is not None:
            self.transient = transient
        super().__init__(self._compose())

    def _compose(self) -> str:
        where = []
        if self.device:
            where.append(f"device {self.device!r}")
        if self.bus:
            where.append(f"bus {self.bus!r}")
        if self.request:
            where.append(f"request {self.request}")
        prefix = (", ".join(where) + ": ") if where else ""
        return prefix + self.reason


class TransportError(DeviceError):
    """The port could not be opened, or the link dropped."""


class PortBusy(TransportError):
    """Another process holds the port (it was opened exclusively). Not retried."""


class DeviceTimeout(DeviceError):
    """No (complete) reply within the timeout. Transient."""

    transient = True


class FrameError(DeviceError):
    """A reply arrived but is corrupt (bad CRC, wrong length). Transient."""

    transient = True


class ProtocolError(DeviceError):
    """A reply is well framed but makes no sense (wrong echo, malformed line)."""


class ModbusExceptionError(DeviceError):
    """The slave answered with a Modbus exception response."""

    def __init__(self, code: int, message: str = "", **kw: Any) -> None:
        self.code = code
        text = message or f"Modbus exception {code} ({MODBUS_EXCEPTIONS.get(code, 'unknown')})"
        # Exception 6 (slave device busy) is the one the standard says to retry.
        super().__init__(text, transient=code == 6, **kw)


MODBUS_EXCEPTIONS = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "slave device failure",
    5: "acknowledge",
    6: "slave device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target device failed to respond",
}


class SensorOutOfRange(DeviceError):
    """A displacement sensor is outside its measuring range (or in alarm).

    Never a number: the reading is refused rather than clipped.
    """

    def __init__(
        self,
        message: str,
        *,
        sensor: str = "",
        readings: dict[str, float | None] | None = None,
        **kw: Any,
    ) -> None:
        self.sensor = sensor
        #: mm per sensor, None for those out of range (so callers can show the rest)
        self.readings = readings
        super().__init__(message, **kw)


class StageError(DeviceError):
    """The stage controller refused a command or reported an error.

    The stage family, from :class:`drivers.base.Stage` of any controller:

    - :class:`CommandRejected`: a command refused, nothing moved because of it;
    - :class:`MoveStopped`: a move ended early because ``stop()`` was called;
    - :class:`StageAlarm` and its kinds (limit, stall, homing, no reference,
      motor driver, emergency stop): the controller stopped on its own;
    - :class:`TravelLimitError`: a target outside ``travel_mm``, refused
      before anything was sent.

    Messages use the controller's own words (its codes, its setting names):
    only the driver knows them.
    """


class CommandRejected(StageError):
    """The controller refused a command (GRBL ``error:N``, Zaber ``RJ``, a Klipper error).

    ``code`` is the controller's own code or reason word (``9``, ``"BADDATA"``);
    the message says what it means. Nothing moved because of that command.
    """

    def __init__(self, code: int | str, message: str, **kw: Any) -> None:
        self.code = code
        super().__init__(message, **kw)


class MoveStopped(StageError):
    """A move (or homing) ended early because ``Stage.stop()`` was called.

    Where the controller decelerates to a stop it keeps its position; where it
    could not, the stage has reported a ``position_lost`` event before raising.
    """


class StageAlarm(StageError):
    """The stage controller raised an alarm: it stopped on its own (limit, abort during
    motion, ...) and refuses moves until the stage recovers (``connect`` or ``home``).

    ``code``: the controller's own alarm code or word (GRBL ``1``, Zaber ``"FS"``);
    ``axis``: the axis it concerns (``"x"``, ``"y"``, ``"z"``), "" when the
    controller does not say; ``position_lost``: the controller can no longer
    vouch for its position (re-home before trusting it). Kinds by meaning are
    the subclasses below; a driver raises the most specific one it knows.
    """

    #: the class's default for ``position_lost``
    loses_position: bool = False

    def __init__(
        self,
        code: int | str,
        message: str,
        *,
        axis: str = "",
        position_lost: bool | None = None,
        **kw: Any,
    ) -> None:
        self.code = code
        self.axis = axis
        self.position_lost = self.loses_position if position_lost is None else position_lost
        super().__init__(message, **kw)


class LimitAlarm(StageAlarm):
    """A limit switch tripped, or a target left the controller's own box (soft limits)."""


class StallAlarm(StageAlarm):
    """An axis stalled, lost steps or left its following-error band: its position is lost."""

    loses_position = True


class HomingAlarm(StageAlarm):
    """The homing cycle failed (switch not found, not cleared, interrupted)."""

    loses_position = True


class NotReferencedAlarm(StageAlarm):
    """The controller has no reference position (never homed, or lost it): home first."""

    loses_position = True


class DriverAlarm(StageAlarm):
    """A motor driver is disabled or in fault (over-temperature, over-current, supply)."""


class EmergencyStopAlarm(StageAlarm):
    """The controller is in emergency stop or shut down; it needs a restart to move again."""

    loses_position = True


class TravelLimitError(StageError):
    """A target lies outside the stage's configured travel; nothing was sent."""

    def __init__(self, axis: str, value: float, limits: tuple[float, float], **kw: Any) -> None:
        self.axis = axis
        self.value = value
        self.limits = limits
        super().__init__(
            f"target {axis}={value:.4f} mm is outside travel_mm.{axis} "
            f"[{limits[0]:g}, {limits[1]:g}]",
            **kw,
        )


class CompensationNotHeld(StageError):
    """The controller cannot hold a skew correction of its own (GRBL, Zaber): the G-code
    has to carry the compensation instead (``orthod compensate``)."""
