"""A Zaber axis's own settings as a model of its motion: microstep grid, limits, speed, acceleration.

From Zaber's ASCII protocol manual (https://www.zaber.com/protocol-manual?protocol=ASCII):

- Positions (``pos``, ``limit.min``, ``limit.max``, ``move abs``) are whole
  microsteps; the length of one microstep is the stage's (its datasheet, and
  the bench file's ``microstep_mm``). A target off the grid goes to the
  nearest microstep.
- ``maxspeed`` is in device units: speed [microsteps/s] = maxspeed / 1.6384
  (manual, "Physical Units": velocity; FW6 manual, ``maxspeed``: "the actual
  speed is calculated as maxspeed / 1.6384 microsteps/sec").
- ``accel`` is in device units: acceleration [microsteps/s²] = accel × 10000
  / 1.6384 (Zaber's "Set Acceleration" reference for A- and X-Series
  firmware 6, https://www.zaber.com/wiki/T-Series/Commands/Set_Acceleration/
  A-Series_Motorized_Devices: "= 10000 * Data / 1.6384 microsteps/s^2"; the
  ASCII ``accel`` setting is the same quantity). 0 means infinite
  acceleration (the manual's ``accel`` entry).
- A move runs a trapezoid from rest to rest at ``accel`` up to ``maxspeed``
  (or a triangle when too short to reach it); ``stop`` decelerates at
  ``accel`` and keeps the position.

Timing bounds follow docs/reference.md §5 for every stage: a move's wait is
its trapezoidal duration × 1.5 + 5 s; a stop's wait is the deceleration from
full speed + 1 s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from drivers.base import AXES, AxisLimits, StageLimits

#: device units of velocity per microstep/s (manual, "Physical Units")
VELOCITY_UNITS = 1.6384
#: microsteps/s² per device unit of acceleration (10000 / 1.6384)
ACCEL_MICROSTEPS_S2 = 10000.0 / 1.6384
#: an acceleration of 0 is infinite: bound the time model with this instead
INFINITE_ACCEL_MM_S2 = 1e9


def speed_data(mm_s: float, microstep_mm: float) -> int:
    """``maxspeed`` device units for a speed in mm/s (rounded to whole units)."""
    return max(1, round(mm_s / microstep_mm * VELOCITY_UNITS))


def accel_data(mm_s2: float, microstep_mm: float) -> int:
    """``accel`` device units for an acceleration in mm/s² (whole units, at least 1)."""
    return max(1, round(mm_s2 / microstep_mm / ACCEL_MICROSTEPS_S2))


@dataclass(frozen=True)
class ZaberAxisSettings:
    """What one axis reports (device units) and its microstep length (mm).

    ``limit_min``/``limit_max``: microsteps; ``maxspeed``, ``accel``: device
    units (see the module docstring); ``resolution``: microsteps per full step.
    """

    microstep_mm: float
    limit_min: int
    limit_max: int
    maxspeed: int
    accel: int
    resolution: int | None = None

    @property
    def limits_mm(self) -> tuple[float, float]:
        """The axis's travel (limit.min, limit.max) in mm."""
        return (self.limit_min * self.microstep_mm, self.limit_max * self.microstep_mm)

    @property
    def speed_mm_s(self) -> float:
        """``maxspeed`` in mm/s."""
        return self.maxspeed / VELOCITY_UNITS * self.microstep_mm

    @property
    def accel_mm_s2(self) -> float:
        """``accel`` in mm/s² (0, infinite, as a large finite bound)."""
        if self.accel <= 0:
            return INFINITE_ACCEL_MM_S2
        return self.accel * ACCEL_MICROSTEPS_S2 * self.microstep_mm

    def to_microsteps(self, mm: float) -> int:
        """The nearest microstep to ``mm`` (halves away from zero, like the devices' own rounding)."""
        q = mm / self.microstep_mm
        return math.floor(abs(q) + 0.5) * (1 if q >= 0 else -1)

    def to_mm(self, microsteps: int) -> float:
        return microsteps * self.microstep_mm

    def move_time_s(self, distance_mm: float) -> float:
        """Trapezoid from rest to rest over ``distance_mm`` at maxspeed and accel."""
        d = abs(distance_mm)
        if d <= 0:
            return 0.0
        v = max(self.speed_mm_s, 1e-12)
        a = self.accel_mm_s2
        if d >= v * v / a:
            return d / v + v / a
        return 2.0 * math.sqrt(d / a)

    def move_timeout_s(self, distance_mm: float) -> float:
        """docs/reference.md §5: the wait for the end of a move is its duration × 1.5 + 5 s."""
        return self.move_time_s(distance_mm) * 1.5 + 5.0

    def stop_timeout_s(self) -> float:
        """A stop's wait: deceleration from maxspeed at accel, + 1 s."""
        return self.speed_mm_s / self.accel_mm_s2 + 1.0

    def home_timeout_s(self) -> float:
        """Homing runs at most the whole travel, twice (to the sensor, then the offset), + 10 s."""
        span = abs(self.limit_max - self.limit_min) * self.microstep_mm
        return max(30.0, 2.0 * self.move_time_s(span) * 1.5 + 10.0)


def zaber_limits(settings: Mapping[str, ZaberAxisSettings], source: str) -> StageLimits:
    """Every axis's settings as the stage contract's neutral limits, in Zaber's words:
    step = the microstep, rate = ``maxspeed``, acceleration = ``accel``, the box =
    ``limit.min``..``limit.max`` (mm). ``source`` says where they were read."""
    x, y, z = (
        AxisLimits(
            step_mm=s.microstep_mm,
            max_rate_mm_min=s.speed_mm_s * 60.0,
            accel_mm_s2=s.accel_mm_s2 if s.accel > 0 else None,
            box_mm=s.limits_mm,
        )
        for s in (settings[a] for a in AXES)
    )
    return StageLimits(
        x=x,
        y=y,
        z=z,
        controller="Zaber",
        source=source,
        rate_settings=("maxspeed", "maxspeed", "maxspeed"),
        box_name="the Zaber axes' limits",
        box_note="(limit.min..limit.max of each device, × microstep_mm); a target beyond "
        "them is refused before it is sent",
    )
