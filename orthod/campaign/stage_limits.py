"""What the stage controller itself allows, checked before anything moves (docs/reference.md §5).

GRBL moves in whole steps (``$100``–``$102``), clamps F to ``$110``–``$112``
and, with ``$20=1``, keeps every target inside its machine space
[−``$13x``, 0]. A campaign whose ``position_tolerance_mm`` is finer than one
step of an axis it moves can never be met; a bench whose ``travel_mm`` leaves
the soft-limit box alarms on the first move outside it. Both are refused
(exit 2) naming the axis, the step or both boxes; a feed above an axis's max
rate only warns (GRBL runs at the max rate).

The limits come from the connected controller's ``$$`` on a hardware bench
(:func:`limits_of_stage`), from the ``sim.stage`` keys on a simulated one
(:func:`limits_of_sim`), so ``check`` and ``run`` agree with the wire GRBL.
Lengths in mm, rates in mm/min, machine coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.base import AXES, Stage, Vec3
from orthod.campaign.plan import Plan
from orthod.config import BenchConfig, CampaignConfig

Box = dict[str, tuple[float, float]]


@dataclass(frozen=True)
class StageLimits:
    """The controller's step, rate limits and soft-limit box (None: no soft limits)."""

    step_mm: Vec3
    max_rate_mm_min: Vec3 | None
    soft_box: Box | None
    source: str  # where they were read, for messages


def limits_of_sim(bench: BenchConfig) -> StageLimits | None:
    """The simulated bench's controller (``sim.stage``): what its wire GRBL reports."""
    if bench.sim is None:
        return None
    st = bench.sim.stage
    step = 1.0 / st.steps_per_mm
    box: Box | None = None
    if st.soft_limits:
        box = {a: (-(hi - lo), 0.0) for a, (lo, hi) in st.travel_mm.items()}
    return StageLimits(
        step_mm=(step, step, step),
        max_rate_mm_min=(st.max_rate_mm_min,) * 3,
        soft_box=box,
        source=f"sim.stage.steps_per_mm {st.steps_per_mm:g}",
    )


def limits_of_stage(stage: Stage | None) -> StageLimits | None:
    """A connected GRBL's ``$$`` (None for a stage that reports no settings)."""
    settings_of = getattr(stage, "controller_settings", None)
    if settings_of is None:
        return None
    s = settings_of()
    return StageLimits(
        step_mm=s.step_mm,
        max_rate_mm_min=s.max_rate_mm_min,
        soft_box=s.soft_limit_box(),
        source="GRBL $100-$102 of the connected controller",
    )


def moved_axes(plan: Plan) -> list[int]:
    """Axes whose coordinate changes over the points the campaign visits."""
    pts = np.array([p.target for p in plan.all_targets()])
    return [i for i in range(3) if float(np.ptp(pts[:, i])) > 1e-9]


def _box_text(box: Box) -> str:
    return "{" + ", ".join(f"{a}: [{lo:g}, {hi:g}]" for a, (lo, hi) in box.items()) + "}"


def check_stage_limits(
    campaign: CampaignConfig, plan: Plan, bench: BenchConfig, limits: StageLimits
) -> tuple[list[str], list[str]]:
    """(problems, warnings): the step grid, the soft-limit box, the feed against the rates."""
    problems: list[str] = []
    warnings: list[str] = []
    tol = campaign.acquisition.position_tolerance_mm
    axes = moved_axes(plan)
    for i in axes:
        step = limits.step_mm[i]
        if tol < step * (1 - 1e-9):
            problems.append(
                f"acquisition.position_tolerance_mm {tol:g} mm is finer than one step of axis "
                f"{AXES[i]} ({step:.6g} mm = 1/{1 / step:g} steps/mm, {limits.source}): the "
                f"controller moves in whole steps; set it to at least {step:.6g} mm"
            )
    travel = {a: tuple(v) for a, v in bench.travel_mm.items()}
    if limits.soft_box is not None:
        outside = [
            a
            for a in AXES
            if travel[a][0] < limits.soft_box[a][0] - 1e-9
            or travel[a][1] > limits.soft_box[a][1] + 1e-9
        ]
        if outside:
            problems.append(
                f"stage travel_mm {_box_text(travel)} leaves GRBL's soft-limit box "  # type: ignore[arg-type]
                f"{_box_text(limits.soft_box)} on {', '.join(outside)} ($20=1: machine space "
                "[-$13x, 0], MPos -$27 after homing); every move outside it is ALARM:2. "
                "Set travel_mm inside the box"
            )
    if limits.max_rate_mm_min is not None:
        feed = bench.feed_mm_min
        for i in axes:
            rate = limits.max_rate_mm_min[i]
            if feed > rate * (1 + 1e-9):
                warnings.append(
                    f"stage feed_mm_min {feed:g} is above axis {AXES[i]}'s max rate "
                    f"{rate:g} mm/min ($11{i}): GRBL moves it at {rate:g} mm/min"
                )
    return problems, warnings


def check_controller(campaign: CampaignConfig, plan: Plan, bench: BenchConfig) -> None:
    """``orthod check`` on a hardware bench: read the controller's ``$$`` (opening
    its port gently; nothing moves, unlocks or resets) and add what it forbids to
    ``plan``. An unreachable controller is a note: ``run`` checks again."""
    from drivers.errors import DeviceError
    from orthod.campaign.bench_access import open_bench
    from orthod.campaign.timing import controller_settings, set_duration, timing_of_bench

    try:
        with open_bench(bench) as hw:
            limits = limits_of_stage(hw.stage)
            # the duration again, with the controller's own rates and accelerations
            timing = timing_of_bench(bench, campaign, controller_settings(hw.stage))
            set_duration(plan, campaign, bench, timing)
    except DeviceError as exc:
        plan.notes.append(
            f"the controller's settings could not be read ({exc}); the step grid and "
            "soft limits are checked when the run starts"
        )
        return
    if limits is None:
        return
    problems, warnings = check_stage_limits(campaign, plan, bench, limits)
    plan.problems.extend(problems)
    plan.warnings.extend(warnings)
