"""In-process simulated devices on the physical model.

They implement the interfaces of :mod:`drivers.base` and behave like the
hardware: moves take time (on a virtual clock when ``time_scale`` is 0),
targets outside travel are refused, sensors go out of range, readings are
quantised.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from drivers.base import (
    AXES,
    Bench,
    Clock,
    DisplacementSensors,
    LinearEncoders,
    Stage,
    StageLimits,
    Vec3,
    vec3,
)
from drivers.errors import MoveStopped
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.steps import lround


class SimClock(Clock):
    """Virtual time: ``sleep`` advances it; with time_scale > 0 it also really sleeps."""

    def __init__(self, time_scale: float = 0.0) -> None:
        self.time_scale = time_scale
        self._t = 0.0
        self._lock = threading.Lock()

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        if self.time_scale > 0:
            time.sleep(seconds * self.time_scale)
        with self._lock:
            self._t += seconds

    def advance_to(self, t: float) -> None:
        """Time passed without the bench doing anything (a run stopped and resumed):
        move virtual time on to ``t`` s at once. Never goes back."""
        with self._lock:
            self._t = max(self._t, t)


class SimSensors(DisplacementSensors):
    def __init__(self, model: BenchModel, clock: Clock) -> None:
        self.model = model
        self.clock = clock

    def read(self) -> dict[str, float]:
        self.clock.sleep(self.model.cfg.sensors.read_time_s)
        return self.model.raw_to_mm(self.model.read_raw())


class SimEncoders(LinearEncoders):
    def __init__(self, model: BenchModel) -> None:
        self.model = model

    def read(self) -> dict[str, float]:
        return dict(zip(AXES, (float(v) for v in self.model.read_encoders_mm()), strict=True))


class SimStage(Stage):
    """The simulated physical stage, driven in-process (no controller protocol).

    Its limits are those its controller (``sim.stage.controller``) would
    report for it, as the wire simulator of that controller does.
    """

    name = "sim-stage"
    controller_name = "simulated controller"
    position_name = "commanded position"
    can_home = True

    def __init__(self, model: BenchModel, clock: Clock) -> None:
        self.model = model
        self.clock = clock
        self.travel_mm = model.travel
        self.feed_mm_min = model.cfg.stage.feed_mm_min
        self.stopped = 0  # how many times stop() was called (tests and events read it)
        self._halt = threading.Event()

    def connect(self) -> None:
        pass

    def home(self) -> None:
        """Move to ``sim.stage.home_mm`` (the simulated switches' position)."""
        self.move_to(vec3(self.model.cfg.stage.home_mm))
        self.emit_event("homed")

    def limits(self) -> StageLimits:
        """What ``sim.stage.controller`` reports for this stage (sim_backends.controllers)."""
        return self.model.cfg.stage.controller_limits()

    def step_mm(self) -> Vec3:
        """One step (mm) of every axis: ``1 / sim.stage.steps_per_mm``."""
        step = 1.0 / self.model.cfg.stage.steps_per_mm
        return (step, step, step)

    def move_to(self, target: Vec3) -> None:
        self.check_target(target)
        self._halt.clear()
        start = self.model.actual.copy()
        # A stepper controller lands on whole steps (docs/reference.md §7), as the wire GRBL does.
        spm = self.model.cfg.stage.steps_per_mm
        duration = self.model.move(vec3(lround(float(t) * spm) / spm for t in target))
        if getattr(self.clock, "time_scale", 0.0) <= 0:
            self.clock.sleep(duration)
            return
        # In real time a move can be stopped part-way, like feed hold on the controller.
        elapsed = 0.0
        while elapsed < duration:
            step = min(0.01, duration - elapsed)
            self.clock.sleep(step)
            elapsed += step
            if self._halt.is_set():
                self.model.halt(start, elapsed / duration)
                raise MoveStopped("motion stopped (feed hold)", device=self.name)

    def position(self) -> Vec3:
        c = self.model.commanded
        return (float(c[0]), float(c[1]), float(c[2]))

    def stop(self) -> None:
        self.stopped += 1
        self._halt.set()
        self.model.stop()


@dataclass
class SimBench(Bench):
    """A bench of simulated devices on one physical model (``model``)."""

    model: BenchModel = field(kw_only=True)

    def centre_sensors_at(self, work_centre_mm: Vec3) -> None:
        """The simulated operator re-mounts the sensors to read mid-range at
        ``work_centre_mm`` (unless the bench file fixes ``gauge_block.zero_at_mm``)."""
        self.model.centre_sensors_at(work_centre_mm)

    def resume_at(self, time_s: float) -> None:
        """Virtual time moves on to ``time_s`` at once (never back): the bench stood
        while the run was stopped."""
        if isinstance(self.clock, SimClock):
            self.clock.advance_to(time_s)
        self.model.resume_at()


def build_sim_bench(
    name: str, cfg: SimConfig, *, work_centre_mm: tuple[float, float, float] | None = None
) -> SimBench:
    """A whole simulated bench (sensors, encoders, stage) on one physical model.

    ``work_centre_mm``: see :class:`BenchModel` (where the sensors read mid-range
    when the bench file does not fix it).
    """
    clock = SimClock(cfg.time_scale)
    model = BenchModel(cfg, clock, work_centre_mm=work_centre_mm)
    bench = SimBench(
        name=name,
        sensors=SimSensors(model, clock),
        encoders=SimEncoders(model) if cfg.encoders.enabled else None,
        stage=SimStage(model, clock),
        clock=clock,
        sensor_resolution_mm=model.sensor_resolution_mm,
        model=model,
    )
    return bench
