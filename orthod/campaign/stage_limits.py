"""What the stage controller itself allows, checked before anything moves (docs/reference.md §5).

A stage states its limits through the stage contract
(:class:`drivers.base.StageLimits`: per axis a step, a max rate, an
acceleration and the box it accepts moves in). A campaign whose
``position_tolerance_mm`` is finer than one step of an axis it moves can
never be met; a bench whose ``travel_mm`` leaves the controller's box is
refused on the first move outside it. Both are refused (exit 2) naming the
axis, the step or both boxes; a feed above an axis's max rate only warns
(the controller moves at its max rate). The controller's own names for
these come from the driver (the limits' text fields), never from here.

The limits come from the connected controller on a hardware bench
(:meth:`drivers.base.Stage.limits`), from the simulated stage and the
controller it is driven by on a simulated one (:func:`limits_of_sim`), so
``check`` and ``run`` agree with the wire simulators. Lengths in mm, rates
in mm/min, machine coordinates.
"""

from __future__ import annotations

import numpy as np

from drivers.base import AXES, Stage, StageLimits
from orthod.campaign.plan import Plan, check_travel
from orthod.campaign.problems import Problem, stage_field
from orthod.config import BenchConfig, CampaignConfig

Box = dict[str, tuple[float, float]]


def limits_of_sim(bench: BenchConfig) -> StageLimits | None:
    """The simulated bench's controller (``sim.stage``): what its wire simulator reports."""
    if bench.sim is None:
        return None
    return bench.sim.stage.controller_limits()


def limits_of_stage(stage: Stage | None) -> StageLimits | None:
    """What a connected stage's controller states (None: no stage, or it states none)."""
    return stage.limits() if stage is not None else None


def moved_axes(plan: Plan) -> list[int]:
    """Axes whose coordinate changes over the points the campaign visits."""
    pts = np.array([p.target for p in plan.all_targets()])
    return [i for i in range(3) if float(np.ptp(pts[:, i])) > 1e-9]


def _box_text(box: Box) -> str:
    return "{" + ", ".join(f"{a}: [{lo:g}, {hi:g}]" for a, (lo, hi) in box.items()) + "}"


def check_stage_limits(
    campaign: CampaignConfig, plan: Plan, bench: BenchConfig, limits: StageLimits | None
) -> tuple[list[Problem], list[Problem]]:
    """(problems, warnings): the step grid, the controller's box, the feed against the rates.

    ``limits`` None: the controller states none (only a travel left to it is a
    problem then). A bench whose ``travel_mm`` is left to the controller has
    every point checked against the controller's box instead.
    """
    problems: list[Problem] = []
    warnings: list[Problem] = []
    travel_field = stage_field(bench, "travel_mm")
    if limits is None:
        if bench.travel_mm is None:
            problems.append(
                Problem(
                    "stage travel_mm: not given, and the controller states no box it accepts "
                    "moves in; give travel_mm in the bench file",
                    travel_field,
                )
            )
        return problems, warnings
    tol = campaign.acquisition.position_tolerance_mm
    axes = moved_axes(plan)
    for i in axes:
        step = limits.axes[i].step_mm
        if step is not None and tol < step * (1 - 1e-9):
            problems.append(
                Problem(
                    f"acquisition.position_tolerance_mm {tol:g} mm is finer than one step of "
                    f"axis {AXES[i]} ({step:.6g} mm = 1/{1 / step:g} steps/mm, {limits.source}): "
                    f"the controller moves in whole steps; set it to at least {step:.6g} mm",
                    ("acquisition", "position_tolerance_mm"),
                )
            )
    box = limits.box_mm
    if bench.travel_mm is None:
        missing = [a for a in AXES if box is None or a not in box]
        if missing:
            problems.append(
                Problem(
                    f"stage travel_mm: not given, and {limits.controller} states no box it "
                    f"accepts moves in on {', '.join(missing)}; give travel_mm in the bench file",
                    travel_field,
                )
            )
        elif box is not None:
            problems.extend(check_travel(plan, box))
    elif box is not None:
        travel: Box = dict(bench.travel_mm)
        outside = [
            a
            for a in AXES
            if a in box and (travel[a][0] < box[a][0] - 1e-9 or travel[a][1] > box[a][1] + 1e-9)
        ]
        if outside:
            problems.append(
                Problem(
                    f"stage travel_mm {_box_text(travel)} leaves {limits.box_name} "
                    f"{_box_text(box)} on {', '.join(outside)} {limits.box_note}. "
                    "Set travel_mm inside the box",
                    travel_field,
                )
            )
    feed = bench.feed_mm_min
    for i in axes:
        rate = limits.axes[i].max_rate_mm_min
        if rate is not None and feed > rate * (1 + 1e-9):
            setting = f" ({limits.rate_settings[i]})" if limits.rate_settings else ""
            warnings.append(
                Problem(
                    f"stage feed_mm_min {feed:g} is above axis {AXES[i]}'s max rate "
                    f"{rate:g} mm/min{setting}: {limits.controller} moves it at {rate:g} mm/min",
                    stage_field(bench, "feed_mm_min"),
                )
            )
    return problems, warnings


def check_controller(campaign: CampaignConfig, plan: Plan, bench: BenchConfig) -> None:
    """``orthod check`` on a hardware bench: read the controller's limits (opening
    its port gently; nothing moves, unlocks or resets) and add what they forbid
    to ``plan``. An unreachable controller is a note: ``run`` checks again."""
    from drivers.errors import DeviceError
    from orthod.campaign.bench_access import open_bench
    from orthod.campaign.timing import set_duration, timing_of_bench

    try:
        with open_bench(bench) as hw:
            limits = limits_of_stage(hw.stage)
            # the duration again, with the controller's own rates and accelerations
            timing = timing_of_bench(bench, campaign, limits)
            set_duration(plan, campaign, bench, timing)
    except DeviceError as exc:
        plan.notes.append(
            f"the controller's settings could not be read ({exc}); the step grid and "
            "soft limits are checked when the run starts"
        )
        return
    problems, warnings = check_stage_limits(campaign, plan, bench, limits)
    plan.problems.extend(problems)
    plan.warnings.extend(warnings)
