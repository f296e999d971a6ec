"""``POST /v1/stage/move``: a target in a frame → a checked stage command → a landing.

Planning (:func:`plan_move`) is pure: the target, the frame and, for the
orthogonal frame, a run's compensation transform give the stage command,
checked against the bench's travel before anything moves. Execution
(:func:`move_closed_loop`) runs on the bench worker and lands on the
encoders as a campaign point does.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.base import AXES, Bench, outside_travel, vec3
from drivers.errors import DeviceError
from orthod.campaign.positioning import Positioner
from orthod.daemon.errors import Invalid

#: closed-loop moves: "in position" per docs/reference.md §5
MOVE_TOLERANCE_MM = 0.001
MOVE_MAX_CORRECTIONS = 5
MOVE_APPROACH_MM = 0.05  # backlash take-up, as a campaign's default approach_mm


@dataclass(frozen=True)
class MovePlan:
    """A checked move: the stage command for a target in a frame (mm)."""

    to_mm: tuple[float, float, float]
    frame: str
    compensation: str | None
    command_mm: tuple[float, float, float]


def plan_move(
    to_mm: tuple[float, float, float],
    frame: str,
    command_for: Callable[[np.ndarray], np.ndarray] | None,
    compensation: str | None,
    travel_mm: dict[str, tuple[float, float]],
) -> MovePlan:
    """The stage command for a target, checked against travel before anything moves.

    ``frame: stage``: ``to_mm`` is the command (machine coordinates, mm).
    ``frame: orthogonal``: ``to_mm`` is r in O-XGH of run ``compensation``,
    origin at the stage's machine zero, and the command is
    ``command_for(r)`` = C·r, that run's transform
    (:meth:`orthod.machine.transform.RunCompensation.command_for`).
    """
    target = np.asarray(to_mm, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise Invalid("to_mm: expected three finite numbers (mm)", field="to_mm")
    if frame == "orthogonal":
        if command_for is None:
            raise Invalid(
                "compensation: frame orthogonal needs the id of a run whose results "
                "hold a compensation",
                field="compensation",
            )
        command = np.asarray(command_for(target), dtype=float)
    elif frame == "stage":
        command = target
    else:
        raise Invalid(f"frame: {frame!r} is not stage or orthogonal", field="frame")
    after = " (after compensation)" if frame == "orthogonal" else ""
    outside = outside_travel(command, travel_mm)
    if outside:
        axis, value, (lo, hi) = outside[0]
        raise Invalid(
            f"target {axis}={value:.4f} mm{after} is outside travel_mm.{axis} "
            f"[{lo:g}, {hi:g}]; nothing was moved",
            axis=axis,
            value=float(value),
            limits=[lo, hi],
        )
    return MovePlan(
        to_mm=vec3(target),
        frame=frame,
        compensation=compensation if frame == "orthogonal" else None,
        command_mm=vec3(command),
    )


def move_closed_loop(bench: Bench, plan: MovePlan) -> dict[str, Any]:
    """Move to the plan's command, then correct on the encoders (if any) until within
    MOVE_TOLERANCE_MM per axis, as a campaign point does. Machine coordinates, mm."""
    stage = bench.stage
    if stage is None:
        raise DeviceError("the bench has no stage", device=bench.name)
    stage.connect()  # recovers from an earlier alarm (soft reset, then $H or $X)
    step = stage.step_mm()
    landing = Positioner(
        stage,
        bench.encoders,
        # a stepper lands on whole steps: no finer than one of them
        tolerance_mm=max(MOVE_TOLERANCE_MM, *(step or (0.0,))),
        max_corrections=MOVE_MAX_CORRECTIONS,
        approach_mm=MOVE_APPROACH_MM,
    ).move_to(np.asarray(plan.command_mm, dtype=float))
    enc, error = landing.encoders_mm, landing.error_mm
    return {
        "frame": plan.frame,
        "to_mm": list(plan.to_mm),
        "compensation": plan.compensation,
        "command_mm": list(plan.command_mm),
        "in_position": landing.in_position,
        "corrections": landing.corrections,
        "error_mm": None if error is None else [float(v) for v in error],
        "encoders": None if enc is None else dict(zip(AXES, (float(v) for v in enc), strict=True)),
        "stage": dict(zip(AXES, (float(v) for v in stage.position()), strict=True)),
    }
