"""GRBL's settings (``$$``) as a model of the machine: step grid, rate clamp, timing, soft limits.

The rules are docs/reference.md §5 ("GRBL, as the real firmware behaves"):

- Steps: GRBL moves in whole steps (``$100``–``$102``) and reports MPos to
  3 decimals; a move is at its target when every axis is within half a step
  + 0.0005 mm (:meth:`GrblSettings.at_target`).
- Timing: GRBL clamps F to ``$110``–``$112`` and accelerates at
  ``$120``–``$122``; a move's wait for Idle is its trapezoidal duration at
  that rate ×1.5 + 5 s (:meth:`GrblSettings.move_timeout_s`).
- Soft limits: with ``$20=1`` GRBL's machine space is [−``$13x``, 0] per
  axis (limits.c; :meth:`GrblSettings.soft_limit_box`).

``$$`` is read once per connection (:meth:`GrblSettings.parse`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

from drivers.base import AXES, AxisLimits, StageLimits, Vec3, along_axes, move_time_s
from drivers.errors import ProtocolError

#: at-target slack beyond half a step: MPos is reported to 3 decimals
MPOS_ROUNDING_MM = 0.0005

_SETTING = re.compile(r"^\$(\d+)\s*=\s*([-+]?[0-9.]+)")


@dataclass(frozen=True)
class GrblSettings:
    """What ``$$`` says, typed. Per-axis tuples are (x, y, z).

    Units: steps/mm, mm/min (rates), mm/s² (acceleration), mm (travel, pull-off).
    """

    steps_per_mm: Vec3  # $100–$102
    max_rate_mm_min: Vec3  # $110–$112
    accel_mm_s2: Vec3  # $120–$122
    max_travel_mm: Vec3  # $130–$132
    status_mask: int = 1  # $10: bit 0 set reports MPos, clear reports WPos
    soft_limits: bool = False  # $20
    homing_enabled: bool = False  # $22
    homing_seek_mm_min: float = 500.0  # $25
    homing_pulloff_mm: float = 1.0  # $27
    raw: Mapping[int, str] = field(default_factory=dict)

    @classmethod
    def parse(cls, lines: list[str], *, device: str = "stage") -> GrblSettings:
        """``$N=value`` lines of a ``$$`` dump (GRBL 1.1 settings.md numbering)."""
        raw: dict[int, str] = {}
        for text in lines:
            m = _SETTING.match(text)
            if m:
                raw[int(m.group(1))] = m.group(2)

        def num(n: int, default: float | None = None) -> float:
            if n not in raw:
                if default is None:
                    raise ProtocolError(f"'$$' did not report ${n}", device=device)
                return default
            try:
                return float(raw[n])
            except ValueError:
                raise ProtocolError(
                    f"'$$': ${n}={raw[n]!r} is not a number", device=device
                ) from None

        def vec(first: int, default: float | None = None) -> Vec3:
            return (num(first, default), num(first + 1, default), num(first + 2, default))

        steps = vec(100)
        if min(steps) <= 0:
            raise ProtocolError(f"'$$': steps/mm {steps} must be positive", device=device)
        return cls(
            steps_per_mm=steps,
            # GRBL 1.1 defaults.h (DEFAULTS_GENERIC) where a build leaves one out
            max_rate_mm_min=vec(110, 500.0),
            accel_mm_s2=vec(120, 10.0),
            max_travel_mm=vec(130, 200.0),
            status_mask=int(num(10, 1)),
            soft_limits=num(20, 0) != 0,
            homing_enabled=num(22, 0) != 0,
            homing_seek_mm_min=num(25, 500.0),
            homing_pulloff_mm=num(27, 1.0),
            raw=dict(raw),
        )

    @property
    def step_mm(self) -> Vec3:
        """One step of each axis, mm."""
        x, y, z = self.steps_per_mm
        return (1.0 / x, 1.0 / y, 1.0 / z)

    @property
    def reports_wpos(self) -> bool:
        return not (self.status_mask & 1)

    def soft_limit_box(self) -> dict[str, tuple[float, float]] | None:
        """GRBL's machine space with ``$20=1``: [−$13x, 0] per axis (limits.c); else None."""
        if not self.soft_limits:
            return None
        return {a: (-abs(t), 0.0) for a, t in zip(AXES, self.max_travel_mm, strict=True)}

    def limits(self, source: str) -> StageLimits:
        """These settings as the stage contract's neutral limits, in GRBL's words:
        step $100-$102, rate $110-$112, acceleration $120-$122, the soft-limit box.
        ``source`` says where they were read (quoted with the step)."""
        box = self.soft_limit_box()
        x, y, z = (
            AxisLimits(
                step_mm=step,
                max_rate_mm_min=rate,
                accel_mm_s2=accel,
                box_mm=box[a] if box is not None else None,
            )
            for a, step, rate, accel in zip(
                AXES, self.step_mm, self.max_rate_mm_min, self.accel_mm_s2, strict=True
            )
        )
        return StageLimits(
            x=x,
            y=y,
            z=z,
            controller="GRBL",
            source=source,
            rate_settings=("$110", "$111", "$112"),
            box_name="GRBL's soft-limit box",
            box_note="($20=1: machine space [-$13x, 0], MPos -$27 after homing); every "
            "move outside it is ALARM:2",
        )

    def at_target(self, position: Vec3, target: Vec3) -> bool:
        """Every axis within half a step + 0.0005 mm (MPos has 3 decimals)."""
        return all(
            abs(p - t) <= 0.5 * step + MPOS_ROUNDING_MM + 1e-9
            for p, t, step in zip(position, target, self.step_mm, strict=True)
        )

    def _limited(self, per_axis: Vec3, unit: tuple[float, ...]) -> float:
        """GRBL's planner: the largest value along ``unit`` that keeps every axis
        under its own limit (planner.c, limit_value_by_axis_maximum)."""
        return along_axes(per_axis, unit)

    def rate_mm_min(self, start: Vec3, target: Vec3, feed_mm_min: float) -> float:
        """The feed GRBL will really use for this move: F clamped to $11x along it."""
        length = math.dist(start, target)
        if length <= 0:
            return feed_mm_min
        unit = tuple((t - s) / length for s, t in zip(start, target, strict=True))
        return min(feed_mm_min, self._limited(self.max_rate_mm_min, unit))

    def accel_along(self, start: Vec3, target: Vec3) -> float:
        """Acceleration GRBL uses along this move, mm/s²."""
        length = math.dist(start, target)
        if length <= 0:
            return min(self.accel_mm_s2)
        unit = tuple((t - s) / length for s, t in zip(start, target, strict=True))
        return self._limited(self.accel_mm_s2, unit)

    def move_time_s(self, start: Vec3, target: Vec3, feed_mm_min: float) -> float:
        """Trapezoidal duration (from rest to rest) at the clamped rate and $12x."""
        return move_time_s(start, target, feed_mm_min, self.max_rate_mm_min, self.accel_mm_s2)

    def move_timeout_s(self, start: Vec3, target: Vec3, feed_mm_min: float) -> float:
        """docs/reference.md §5: the wait for Idle is the move's duration ×1.5 + 5 s."""
        return self.move_time_s(start, target, feed_mm_min) * 1.5 + 5.0

    def stop_timeout_s(self, feed_mm_min: float) -> float:
        """docs/reference.md §5: a feed hold's wait for Hold:0 — deceleration from the feed at $12x + 1 s."""
        v = min(feed_mm_min, max(self.max_rate_mm_min)) / 60.0
        return v / min(self.accel_mm_s2) + 1.0

    def home_timeout_s(self) -> float:
        """Homing seeks each axis over up to 1.5 × $13x at $25 (limits.c), plus pull-off."""
        seek = max(self.homing_seek_mm_min, 1e-6) / 60.0
        search = sum(1.5 * abs(t) for t in self.max_travel_mm) / seek
        return max(60.0, 1.5 * search + 10.0)


def move_timeout_s(start: Vec3, target: Vec3, feed_mm_min: float) -> float:
    """Without settings: length / feed × 1.5 + 5 s (no acceleration known)."""
    length = math.dist(start, target)
    return length / (feed_mm_min / 60.0) * 1.5 + 5.0
