"""The device interfaces orthod talks to.

Units: every length is in mm, every position in stage machine coordinates
(O-XYZ) for stages and encoders, and in each sensor's own reading for
displacement sensors. A reading that is not a valid number raises one of
the errors of :mod:`drivers.errors`; no device ever returns a clipped or
made-up value.
"""

from __future__ import annotations

import contextlib
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from drivers.errors import TravelLimitError

Axis = Literal["x", "y", "z"]
SensorName = Literal["a", "b", "c"]
AXES: tuple[Axis, Axis, Axis] = ("x", "y", "z")
SENSOR_NAMES: tuple[SensorName, SensorName, SensorName] = ("a", "b", "c")
Vec3 = tuple[float, float, float]


def vec3(values: Iterable[float]) -> Vec3:
    """Three floats from any sequence of three numbers (ValueError otherwise)."""
    x, y, z = (float(v) for v in values)
    return (x, y, z)


#: a target this close outside a travel limit counts as on it (rounding of mm values)
TRAVEL_TOLERANCE_MM = 1e-9


def outside_travel(
    target: Iterable[float], travel_mm: Mapping[str, tuple[float, float]]
) -> list[tuple[str, float, tuple[float, float]]]:
    """(axis, value, limits) of every coordinate of ``target`` (mm, machine
    coordinates) outside ``travel_mm``: the one travel rule, used by the stage
    itself, the campaign's pre-flight check and the daemon's move planning."""
    out: list[tuple[str, float, tuple[float, float]]] = []
    for axis, value in zip(AXES, target, strict=True):
        lo, hi = travel_mm[axis]
        if not lo - TRAVEL_TOLERANCE_MM <= value <= hi + TRAVEL_TOLERANCE_MM:
            out.append((axis, float(value), (lo, hi)))
    return out


def along_axes(per_axis: Iterable[float], unit: Iterable[float]) -> float:
    """The largest value along the unit vector ``unit`` that keeps every axis under its
    own limit in ``per_axis`` (a controller's per-axis rate or acceleration, as GRBL's
    planner limits them: planner.c, limit_value_by_axis_maximum); inf along no axis."""
    out = math.inf
    for limit, u in zip(per_axis, unit, strict=True):
        if abs(u) > 1e-12:
            out = min(out, limit / abs(u))
    return out


def move_time_s(
    start: Iterable[float],
    target: Iterable[float],
    feed_mm_min: float,
    max_rate_mm_min: Iterable[float] | None = None,
    accel_mm_s2: Iterable[float] | None = None,
) -> float:
    """Duration (s) of one straight move from rest to rest: the feed clamped to the
    axes' max rates along the move, and a trapezoidal speed profile at the axes'
    acceleration along it (a triangle when the move is too short to reach the
    rate). Without accelerations, length / rate. mm, mm/min, mm/s²."""
    a0, b0 = tuple(start), tuple(target)
    length = math.dist(a0, b0)
    if length <= 0:
        return 0.0
    unit = tuple((t - s) / length for s, t in zip(a0, b0, strict=True))
    rate = feed_mm_min
    if max_rate_mm_min is not None:
        rate = min(rate, along_axes(max_rate_mm_min, unit))
    v = rate / 60.0
    if accel_mm_s2 is None:
        return length / v
    return float(trapezoid_s(length, v, along_axes(accel_mm_s2, unit)))


def trapezoid_s(length: Any, v: Any, a: Any) -> Any:
    """Time (s) to travel ``length`` (mm) from rest to rest at top speed ``v`` (mm/s)
    and acceleration ``a`` (mm/s²): L/v_peak + v_peak/a with v_peak = min(v, √(L·a))
    (a triangle, 2√(L/a), when the move is too short to reach v). Floats or numpy
    arrays alike (the min written without a branch)."""
    reach = (length * a) ** 0.5
    peak = 0.5 * (v + reach - abs(v - reach))
    return length / peak + peak / a


class Clock:
    """Wall-clock time. Simulated benches substitute a virtual clock."""

    def now(self) -> float:
        """Seconds, monotonic."""
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class DisplacementSensors(ABC):
    """Sensors A, B, C read together (one request on their bus).

    ``read`` returns mm per sensor name. A sensor outside its range raises
    :class:`drivers.errors.SensorOutOfRange` naming it.
    """

    names: tuple[str, ...] = SENSOR_NAMES

    @abstractmethod
    def read(self) -> dict[str, float]: ...

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the transport (the bus owner closes shared ports)."""


class LinearEncoders(ABC):
    """The stage's grating rulers, one per axis, read together."""

    axes: tuple[str, ...] = AXES

    @abstractmethod
    def read(self) -> dict[str, float]:
        """Position in mm per axis."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the transport."""


class Stage(ABC):
    """A three-axis positioning stage commanded in machine coordinates (mm)."""

    travel_mm: Mapping[str, tuple[float, float]]
    feed_mm_min: float
    name: str = "stage"

    def check_target(self, target: Vec3) -> None:
        """Refuse a target outside ``travel_mm`` before anything is sent."""
        outside = outside_travel(target, self.travel_mm)
        if outside:
            axis, value, limits = outside[0]
            raise TravelLimitError(axis, value, limits, device=self.name)

    def step_mm(self) -> Vec3 | None:
        """One motor step of each axis (mm), where the stage moves in whole steps; else None."""
        return None

    @abstractmethod
    def connect(self) -> None:
        """Bring the controller to a state where it accepts moves."""

    @abstractmethod
    def home(self) -> None:
        """Run the homing cycle; blocks until done."""

    @abstractmethod
    def move_to(self, target: Vec3) -> None:
        """Absolute move; returns once the controller reports idle at the target."""

    @abstractmethod
    def position(self) -> Vec3:
        """The controller's own idea of its position (not the rulers')."""

    @abstractmethod
    def stop(self) -> None:
        """Stop motion at once (feed hold + reset). Safe to call from any thread."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the transport."""


@dataclass
class Bench:
    """Everything one bench has: built from a bench file, closed as one."""

    name: str
    sensors: DisplacementSensors | None
    encoders: LinearEncoders | None
    stage: Stage | None
    clock: Clock = field(default_factory=Clock)
    #: resolution of one sensor reading in mm (ADC step), for the estimator's floor
    sensor_resolution_mm: float = 0.0
    #: called once each on close, after the devices (the bus owners close their ports)
    closers: list[Callable[[], None]] = field(default_factory=list)

    def centre_sensors_at(self, work_centre_mm: Vec3) -> None:
        """Prepare the bench for a campaign whose points centre on ``work_centre_mm``
        (machine coordinates, mm).

        On hardware the operator mounts the sensors to read mid-range there
        before the run, and there is nothing to do. A simulated bench
        (:class:`sim_backends.devices.SimBench`) does what the operator would.
        """

    def resume_at(self, time_s: float) -> None:
        """A stopped run resumes, its rows going on from ``time_s`` (s since its start).

        A real bench lived on meanwhile and there is nothing to do. A simulated
        bench's clock moves on to ``time_s`` (:class:`sim_backends.devices.SimBench`),
        so that it drifts on and draws fresh noise rather than replaying its seed.
        """

    def close(self) -> None:
        for dev in (self.sensors, self.encoders, self.stage):
            if dev is not None:
                try:
                    dev.close()
                except Exception:  # closing must never mask the error that got us here
                    pass
        for closer in self.closers:
            with contextlib.suppress(Exception):
                closer()

    def __enter__(self) -> Bench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
