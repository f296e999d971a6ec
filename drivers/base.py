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

from drivers.errors import CompensationNotHeld, DeviceError, StageError, TravelLimitError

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

    @property
    def resolution_mm(self) -> float:
        """mm of one step of a reading (an ADC count), the estimator's floor; 0.0: unknown."""
        return 0.0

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


# -- the stage contract -----------------------------------------------------------
#: a stage's event sink: called with one dict per event, ``{"event": kind,
#: "device": stage name, ...fields}`` (see :class:`Stage`, "Events")
EventSink = Callable[[dict[str, Any]], None]

#: the events a stage reports through its sink, and what each means; orthod
#: writes them to the run's events.jsonl as they come
STAGE_EVENTS: Mapping[str, str] = {
    "position_lost": "the controller can no longer vouch for its position (an alarm, a stop "
    "that could not decelerate, mark_position_lost); field reason (str), optionally alarm",
    "homed": "a homing cycle completed: the position is re-established",
    "stage_recovery": "recovery has begun; fields action (the controller's command), reason",
    "stage_recovered": "the stage accepts moves again after an alarm; fields alarm, action, "
    "position_lost (bool), message",
    "stage_stopped": "a stop completed; fields held (bool: decelerated, position kept), state",
    "stop_failed": "the stop after a failed move failed too; fields error, after (the "
    "move's error)",
    "limit_switch_pressed": "after an alarm a limit switch is still pressed and the stage "
    "was left locked (no unlock into a re-alarm); fields pins, alarm, message",
    "warning": "what the operator should know though nothing failed (an unlock without "
    "homing); fields reason, message",
}


@dataclass(frozen=True)
class AxisLimits:
    """What the controller allows on one axis, in neutral terms (None: it does not say).

    ``step_mm``: the axis moves in whole multiples of it (a stepper's step, a
    microstep); ``max_rate_mm_min``: the controller moves no faster (it clamps
    a higher feed); ``accel_mm_s2``: its acceleration; ``box_mm``: the
    (min, max) in machine coordinates, mm, outside which it refuses or alarms
    on a move (soft limits, ``limit.min``/``limit.max``, ``axis_minimum``/
    ``axis_maximum``); None when it enforces none.
    """

    step_mm: float | None = None
    max_rate_mm_min: float | None = None
    accel_mm_s2: float | None = None
    box_mm: tuple[float, float] | None = None


@dataclass(frozen=True)
class StageLimits:
    """What a stage controller allows, per axis (:class:`AxisLimits`), and the words to say it.

    orthod checks a campaign against these before anything moves (a position
    tolerance finer than a step, a ``travel_mm`` outside the box, a feed
    above the max rate), in neutral words; the controller's own names come
    only from these fields, which the driver fills:

    - ``controller``: what to call it (``"GRBL"``; default "the controller");
    - ``source``: where the numbers were read (``"GRBL $100-$102 of the
      connected controller"``), quoted with the step;
    - ``rate_settings``: per axis, the setting that holds the max rate
      (``("$110", "$111", "$112")``), quoted with the rate; None: none named;
    - ``box_name``: what the box is called (``"GRBL's soft-limit box"``);
    - ``box_note``: the sentence after "on x, y", saying where the box comes
      from and what a move outside it does.
    """

    x: AxisLimits
    y: AxisLimits
    z: AxisLimits
    controller: str = "the controller"
    source: str = "read from the controller"
    rate_settings: tuple[str, str, str] | None = None
    box_name: str = "the controller's accepted box"
    box_note: str = "(its own travel limits); it refuses every move outside it"

    @classmethod
    def uniform(cls, axis: AxisLimits, **words: Any) -> StageLimits:
        """The same limits on x, y and z (``words``: the text fields)."""
        return cls(x=axis, y=axis, z=axis, **words)

    def axis(self, name: str) -> AxisLimits:
        """The limits of axis ``name`` (``"x"``, ``"y"``, ``"z"``)."""
        return {"x": self.x, "y": self.y, "z": self.z}[name]

    @property
    def axes(self) -> tuple[AxisLimits, AxisLimits, AxisLimits]:
        return (self.x, self.y, self.z)

    @property
    def step_mm(self) -> Vec3 | None:
        """Every axis's step, when every axis has one; else None."""
        steps = [a.step_mm for a in self.axes]
        if any(v is None for v in steps):
            return None
        return vec3(v for v in steps if v is not None)

    @property
    def box_mm(self) -> dict[str, tuple[float, float]] | None:
        """The box of every axis that has one (None when none has)."""
        box: dict[str, tuple[float, float]] = {
            n: a.box_mm for n, a in zip(AXES, self.axes, strict=True) if a.box_mm is not None
        }
        return box or None


@dataclass(frozen=True)
class FirmwareCompensation:
    """A skew correction a controller applies to every move itself (Klipper's
    ``skew_correction``, Marlin's M852), in the factors of docs/reference.md §9:
    the controller sends a G-code position r to x − y·xy − z·(xz − xy·yz),
    y − z·yz, z (dimensionless factors).

    ``profile``: the name the controller keeps them under ("" when none);
    ``clear_hint``: how to take them out of force, in the controller's words.
    """

    xy: float
    xz: float
    yz: float
    profile: str = ""
    clear_hint: str = ""

    def factors(self) -> dict[str, float]:
        return {"xy": self.xy, "xz": self.xz, "yz": self.yz}


class Stage(ABC):
    """A three-axis positioning stage commanded in machine coordinates (O-XYZ, mm).

    The one contract every stage controller implements (GRBL, Zaber, Klipper,
    the simulator); orthod uses nothing else of a stage and never asks what it
    is. Implement the four abstract methods; every capability below them has a
    declared default for a controller that lacks it — override the ones the
    controller has.

    Attributes the driver sets (usually from its
    :class:`drivers.settings.StageSettings`): ``travel_mm`` (per axis (lo, hi),
    mm: orthod keeps every target inside; a driver whose settings declare
    ``travel_from_controller`` and whose section leaves it out provides the
    controller's own box here, e.g. a property reading :meth:`limits` on first
    use), ``feed_mm_min`` (the feed of every move), ``name`` (the device name
    in errors and events);
    ``controller_name`` (class attribute: the controller's name, e.g.
    ``"GRBL"``), ``position_name`` (what :meth:`position` is in the
    controller's words, e.g. ``"GRBL MPos"``).

    Threads: :meth:`stop` may be called from any thread (a signal handler, the
    daemon's abort) while another thread is in :meth:`move_to` or
    :meth:`home`; everything else is called from one thread at a time.

    Errors: only the :mod:`drivers.errors` family — :class:`~drivers.errors.TravelLimitError`
    (target outside ``travel_mm``, nothing sent), :class:`~drivers.errors.CommandRejected`,
    :class:`~drivers.errors.MoveStopped` (a move ended by ``stop``),
    :class:`~drivers.errors.StageAlarm` and its kinds (limit, stall, homing,
    no reference, driver, emergency stop), :class:`~drivers.errors.DeviceTimeout`,
    :class:`~drivers.errors.TransportError`; an alarm raised once stays
    raised for every move until :meth:`connect` or :meth:`home` recovers.

    Events: what a run's events should say (recoveries, lost and re-established
    positions, stops) goes to the sink set with :meth:`set_event_sink`, via
    :meth:`emit_event`; the kinds are :data:`STAGE_EVENTS`. A sink's failure
    never changes what the stage does.
    """

    travel_mm: Mapping[str, tuple[float, float]]
    feed_mm_min: float
    name: str = "stage"
    #: the controller's name in messages ("GRBL", "Zaber", "Klipper")
    controller_name: str = "stage controller"
    #: what :meth:`position` reports, in the controller's words (a title in ``devices read``)
    position_name: str = "controller position"
    #: whether :meth:`home` runs a homing cycle (False: it raises StageError)
    can_home: bool = False

    _event_sink: EventSink | None = None

    # -- what every stage must do -------------------------------------------------
    @abstractmethod
    def connect(self) -> None:
        """Bring the controller to a state where it accepts moves.

        Opens its session if needed, recovers from an alarm (and says so: a
        ``stage_recovered`` event), re-establishes a lost position by homing
        where it can and the settings ask for it (``home_on_start``, or after
        :meth:`mark_position_lost`). Never moves another program's motion:
        a controller found moving refuses with StageError and touches nothing.
        Idempotent: a second call on a ready stage does nothing.
        """

    @abstractmethod
    def move_to(self, target: Vec3) -> None:
        """Absolute move to ``target`` (machine coordinates, mm) at ``feed_mm_min``.

        Calls :meth:`check_target` before sending anything (and before any
        connect), connects if needed, and returns only once the controller
        reports itself stopped at the target (within its step grid). A
        :meth:`stop` meanwhile ends it with MoveStopped; an alarm with
        StageAlarm (the right kind, naming the axis where the controller says).
        """

    @abstractmethod
    def position(self) -> Vec3:
        """The controller's own idea of its position (machine coordinates, mm; not the
        rulers'). Never unlocks, resets, homes or moves the stage."""

    @abstractmethod
    def stop(self) -> None:
        """Stop motion now, decelerating so the controller keeps its position where it can.

        Safe from any thread and idempotent; returns once the stage is stopped
        (bounded by the deceleration + a margin), or at once when nothing of
        this process is moving (never disturb another program's controller).
        A move in progress in another thread raises MoveStopped there. Use the
        controller's emergency stop only as the last resort (a decelerating
        stop not answered), and then report ``position_lost``. Emits
        ``stage_stopped``.
        """

    # -- declared capabilities, with their defaults ------------------------------------
    def home(self) -> None:
        """Run the controller's homing cycle; blocks until done, then emits ``homed``.

        Default: the controller cannot home (``can_home`` False): StageError.
        A stop meanwhile ends it with MoveStopped.
        """
        raise StageError(
            f"the {self.controller_name} has no homing cycle orthod can run", device=self.name
        )

    def limits(self) -> StageLimits | None:
        """What the controller allows per axis (:class:`StageLimits`), read from it.

        May talk to the controller (open its port gently: nothing moves,
        unlocks or resets); raises a DeviceError when it cannot be read.
        Default: None, the controller states no limits (orthod then checks
        only ``travel_mm``).
        """
        return None

    def step_mm(self) -> Vec3 | None:
        """One step of each axis (mm), where the stage moves in whole steps; else None.

        Default: the step of :meth:`limits` when it can be read, else None.
        """
        try:
            limits = self.limits()
        except DeviceError:
            return None
        return limits.step_mm if limits is not None else None

    def mark_position_lost(self, reason: str) -> None:
        """Known from elsewhere (e.g. an earlier session's events) that the controller's
        position is not to be trusted: the next :meth:`connect` re-establishes it
        (homes) where it can, and ``position_lost`` is emitted with ``reason``.

        Default: a controller that keeps an absolute position through resets and
        stops (closed loop, absolute encoders) has nothing to re-establish; it
        only emits the event.
        """
        self.emit_event("position_lost", reason=reason)

    def set_event_sink(self, sink: EventSink | None) -> EventSink | None:
        """Send this stage's events to ``sink`` (None: nowhere); returns the previous sink,
        so that a caller can restore it."""
        previous = self._event_sink
        self._event_sink = sink
        return previous

    def emit_event(self, kind: str, **fields: Any) -> None:
        """Tell the sink of an event ``kind`` (a key of :data:`STAGE_EVENTS`) with
        ``fields``; ``device`` is this stage's name. A failing sink is ignored."""
        sink = self._event_sink
        if sink is None:
            return
        try:
            sink({"event": kind, "device": self.name, **fields})
        except Exception:  # a logging hook must not change what the stage does
            pass

    def firmware_compensation(self) -> FirmwareCompensation | None:
        """The skew correction the controller applies to every move now, read from it
        (may talk to it; nothing moves). Default: None, the controller applies none.

        With one in force, :meth:`position` and :meth:`move_to` stay in machine
        coordinates; orthod refuses a measurement through it unless it is the
        verification run (docs/reference.md §12).
        """
        return None

    def hold_compensation(
        self, factors: Mapping[str, float], *, profile: str, save: bool
    ) -> FirmwareCompensation:
        """Put a skew correction (``factors``: xy, xz, yz) in force in the controller, under
        the name ``profile``, persistently with ``save`` (which may restart the
        controller); returns what it then reads back. Nothing moves.

        Default: the controller cannot hold one: CompensationNotHeld.
        """
        raise CompensationNotHeld(
            f"the {self.controller_name} holds no skew correction of its own", device=self.name
        )

    def check_target(self, target: Vec3) -> None:
        """Refuse a target outside ``travel_mm`` before anything is sent (TravelLimitError)."""
        outside = outside_travel(target, self.travel_mm)
        if outside:
            axis, value, limits = outside[0]
            raise TravelLimitError(axis, value, limits, device=self.name)

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the transport the stage owns (the bus owner closes shared ports)."""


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
