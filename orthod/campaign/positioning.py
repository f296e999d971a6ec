"""Closed-loop positioning of a stage on its rulers, with backlash take-up.

One mechanism for every move that must land where it was asked to: a
campaign's points (the sequencer) and the daemon's stage moves. Positions in
machine coordinates (O-XYZ), mm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.base import AXES, LinearEncoders, Stage, vec3


def within(err_mm: np.ndarray, tolerance_mm: float) -> bool:
    """Every axis within tolerance; rulers count in decimal steps, so exactly
    1.0 µm off must not read as 1.0000000000012 µm and cost a correction."""
    return float(np.max(np.abs(err_mm))) <= tolerance_mm + 1e-9


@dataclass(frozen=True)
class Landing:
    """Where a closed-loop move ended."""

    encoders_mm: np.ndarray | None  # None: the bench has no rulers (open loop)
    corrections: int
    error_mm: np.ndarray | None  # target − encoders
    tolerance_mm: float

    @property
    def in_position(self) -> bool:
        return self.error_mm is None or within(self.error_mm, self.tolerance_mm)


class Positioner:
    """Moves one stage, remembering the last command and direction of each axis.

    ``on_correction(attempt, error_mm, command_mm)`` is told of every
    correction move; ``check()`` runs after every move (the sequencer raises
    there when the run was aborted).
    """

    def __init__(
        self,
        stage: Stage,
        encoders: LinearEncoders | None,
        *,
        tolerance_mm: float,
        max_corrections: int,
        approach_mm: float,
        on_correction: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
        check: Callable[[], None] | None = None,
    ) -> None:
        self.stage = stage
        self.encoders = encoders
        self.tolerance_mm = tolerance_mm
        self.max_corrections = max_corrections
        self.approach_mm = approach_mm
        self.on_correction = on_correction
        self.check = check or (lambda: None)
        self.command = np.asarray(stage.position(), dtype=float)
        self.direction = np.zeros(3)

    def read_encoders(self) -> np.ndarray | None:
        if self.encoders is None:
            return None
        r = self.encoders.read()
        return np.array([r[a] for a in AXES], dtype=float)

    def goto(self, command: np.ndarray) -> None:
        """Move, taking up backlash: an axis that would reverse first goes
        ``approach_mm`` past the command and then comes back the usual way."""
        command = np.asarray(command, dtype=float)
        delta = np.sign(command - self.command)
        reverse = (delta != 0) & (delta == -self.direction)
        if reverse.any() and self.approach_mm > 0:
            pre = command.copy()
            pre[reverse] -= self.approach_mm * self.direction[reverse]
            for i, axis in enumerate(AXES):
                lo, hi = self.stage.travel_mm[axis]
                pre[i] = min(max(pre[i], lo), hi)
            self.stage.move_to(vec3(pre))
            self.check()
            delta = np.sign(command - pre)
        self.stage.move_to(vec3(command))
        self.check()
        self.direction = np.where(delta != 0, delta, self.direction)
        self.command = command.copy()

    def approach_from(self, travel: np.ndarray) -> None:
        """From here on, approach the axes ``travel`` moves along travelling as it does.

        For a pass that starts where the stage stands now, ``approach_mm`` or more
        before its first point: the move onto that point takes up the backlash
        in the pass's direction, so it is not a reversal to be undone.
        """
        travel = np.asarray(travel, dtype=float)
        moving = np.abs(travel) > 1e-12
        self.direction = np.where(moving, np.sign(travel), self.direction)

    def move_to(self, target: np.ndarray, *, correct: bool = True) -> Landing:
        """Go to ``target``; then, with rulers, correct until within tolerance
        (at most ``max_corrections`` moves)."""
        target = np.asarray(target, dtype=float)
        self.goto(target)
        enc = self.read_encoders()
        if enc is None or not correct:
            err = None if enc is None else target - enc
            return Landing(enc, 0, err, self.tolerance_mm)
        command = target.copy()
        step = self.stage.step_mm()
        attempt = 0
        while attempt < self.max_corrections and not within(target - enc, self.tolerance_mm):
            err = target - enc
            if step is None:
                new_command = command + err
            else:
                # The controller moves in whole steps: correct by whole steps of each
                # axis, on the step grid (a fraction of a step would not move at all).
                grid = np.asarray(step, dtype=float)
                new_command = np.round((command + err) / grid) * grid
                if np.allclose(new_command, command, rtol=0.0, atol=1e-12):
                    break  # less than half a step off: nothing a step could improve
            attempt += 1
            command = new_command
            if self.on_correction is not None:
                self.on_correction(attempt, err, command)
            self.goto(command)
            enc = self.read_encoders()
        return Landing(enc, attempt, target - enc, self.tolerance_mm)
