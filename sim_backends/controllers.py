"""The controllers a simulated stage can be driven by (``sim.stage.controller``).

The simulated stage is a physical stage (``sim.stage``: travel, motor step,
top speed, acceleration, whether the controller enforces the travel as its
own limits). The controller is a choice, and each one here states what it
would report for that stage, in its own terms: :class:`SimController`.
``orthod check`` and ``run`` on a simulated bench check a campaign against
these limits; the wire simulator of the same controller
(:data:`sim_backends.wire.bench.WIRE_CONTROLLERS`) reports the same numbers
over its protocol.

Adding a simulated controller: one row in :data:`SIM_CONTROLLERS` here (its
limits for a physical stage) and one in ``WIRE_CONTROLLERS`` (its wire
emulator). A controller named in :data:`CONTROLLER_NAMES` but without a row
is refused when the bench file is loaded, naming what is available.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal, Protocol

from drivers.base import AxisLimits, StageLimits
from drivers.grbl.settings import GrblSettings
from drivers.zaber.settings import ZaberAxisSettings, accel_data, speed_data, zaber_limits

#: every controller a bench file may name under ``sim.stage.controller``
ControllerName = Literal["grbl", "zaber", "klipper"]
CONTROLLER_NAMES: tuple[str, ...] = ("grbl", "zaber", "klipper")


class SimStageConfig(Protocol):
    """The physical stage a controller's settings derive from (``sim.stage`` of a bench file).

    ``sim_backends.config.SimStageConfig`` (the settings model) has these
    fields; the model imports this table to validate ``controller``, so the
    table names only what it reads and imports no model.
    """

    @property
    def controller(self) -> ControllerName: ...
    @property
    def steps_per_mm(self) -> float:
        """Motor (micro)steps per mm, every axis."""
        ...

    @property
    def max_rate_mm_min(self) -> float: ...
    @property
    def accel_mm_s2(self) -> float: ...
    @property
    def soft_limits(self) -> bool: ...
    @property
    def travel_mm(self) -> Mapping[Literal["x", "y", "z"], tuple[float, float]]: ...


@dataclass(frozen=True)
class SimController:
    """One simulated controller: ``limits(stage)`` is what it reports for the physical
    stage ``stage`` (a :class:`~sim_backends.config.SimStageConfig`)."""

    limits: Callable[[SimStageConfig], StageLimits]


def grbl_settings(stage: SimStageConfig, *, homing_enabled: bool = False) -> GrblSettings:
    """The ``$$`` a GRBL driving this physical stage holds: $100-$102 = the motor
    steps per mm, $110-$112 its top speed, $120-$122 its acceleration, $130-$132
    the travel lengths, $20 whether it enforces them (over GRBL's negative
    machine space [-$13x, 0]), $22 homing."""
    lengths = tuple(hi - lo for lo, hi in (stage.travel_mm[a] for a in ("x", "y", "z")))
    return GrblSettings(
        steps_per_mm=(stage.steps_per_mm,) * 3,
        max_rate_mm_min=(stage.max_rate_mm_min,) * 3,
        accel_mm_s2=(stage.accel_mm_s2,) * 3,
        max_travel_mm=(lengths[0], lengths[1], lengths[2]),
        soft_limits=stage.soft_limits,
        homing_enabled=homing_enabled or stage.soft_limits,
    )


def _grbl_limits(stage: SimStageConfig) -> StageLimits:
    return grbl_settings(stage).limits(f"sim.stage.steps_per_mm {stage.steps_per_mm:g}")


def _klipper_limits(stage: SimStageConfig) -> StageLimits:
    """What the emulated Klipper (:func:`sim_backends.wire.klipper.klipper_config`) reports:
    one microstep = 1/steps_per_mm (configfile.settings), max_velocity and max_accel the
    stage's (Z the same), the box its travel (position_min/position_max, always enforced)."""
    axes = [
        AxisLimits(
            step_mm=1.0 / stage.steps_per_mm,
            max_rate_mm_min=stage.max_rate_mm_min,
            accel_mm_s2=stage.accel_mm_s2,
            box_mm=(float(lo), float(hi)),
        )
        for lo, hi in (stage.travel_mm[a] for a in ("x", "y", "z"))
    ]
    return StageLimits(
        x=axes[0],
        y=axes[1],
        z=axes[2],
        controller="Klipper",
        source=f"sim.stage.steps_per_mm {stage.steps_per_mm:g} (Klipper's rotation_distance / "
        "(full_steps_per_rotation × microsteps))",
        rate_settings=("max_velocity", "max_velocity", "max_z_velocity"),
        box_name="Klipper's axis_minimum/axis_maximum box",
        box_note="(position_min/position_max of its steppers); Klipper refuses a move "
        "outside it with 'Move out of range'",
    )


def zaber_axis_settings(stage: SimStageConfig) -> dict[str, ZaberAxisSettings]:
    """What each Zaber axis driving this physical stage reports: its microstep = the
    motor step, limit.min/max = the travel, maxspeed and accel = the top speed and
    acceleration, in device units (whole numbers, as the emulator holds them)."""
    step = 1.0 / stage.steps_per_mm
    return {
        a: ZaberAxisSettings(
            microstep_mm=step,
            limit_min=round(stage.travel_mm[a][0] / step),
            limit_max=round(stage.travel_mm[a][1] / step),
            maxspeed=speed_data(stage.max_rate_mm_min / 60.0, step),
            accel=accel_data(stage.accel_mm_s2, step),
        )
        for a in ("x", "y", "z")
    }


def _zaber_limits(stage: SimStageConfig) -> StageLimits:
    return zaber_limits(
        zaber_axis_settings(stage), f"sim.stage.steps_per_mm {stage.steps_per_mm:g} (microsteps)"
    )


#: controller name -> what it reports for a physical stage
SIM_CONTROLLERS: dict[str, SimController] = {
    "grbl": SimController(limits=_grbl_limits),
    "zaber": SimController(limits=_zaber_limits),
    "klipper": SimController(limits=_klipper_limits),
}


def sim_controller(name: str) -> SimController:
    """The simulated controller ``name``; ValueError naming the available ones."""
    try:
        return SIM_CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"controller {name!r} has no simulator yet (simulated: "
            f"{', '.join(sorted(SIM_CONTROLLERS))})"
        ) from None
