"""``orthod check``: a campaign's plan with every problem found and its duration; moves nothing.

It joins the pieces that each know one thing — the plan's points
(:mod:`orthod.campaign.plan`), the controller's limits
(:mod:`orthod.campaign.stage_limits`) and the time model
(:mod:`orthod.campaign.timing`) — so that none of them imports another's
caller (the plan is data; the checks and the clock read it).
"""

from __future__ import annotations

import numpy as np

from orthod.campaign.plan import (
    CommandFor,
    Plan,
    build_plan,
    check_sensor_ranges,
    check_travel,
    sampling_warnings,
    work_centre,
)
from orthod.campaign.stage_limits import check_stage_limits, limits_of_sim
from orthod.campaign.timing import set_duration, timing_of_bench
from orthod.config import BenchConfig, CampaignConfig


def check_campaign(
    campaign: CampaignConfig, bench: BenchConfig, command_for: CommandFor | None = None
) -> Plan:
    """The plan with every problem found and a duration estimate; moves nothing.

    With ``command_for`` every check applies to the commands C·t (docs/reference.md §4)."""
    plan = build_plan(campaign, command_for)
    if bench.travel_mm is not None:
        plan.problems.extend(check_travel(plan, bench.travel_mm))
    else:
        plan.notes.append(
            "travel_mm is the controller's own box: every point is checked against it "
            "when the controller answers (orthod check reads it, run checks at its start)"
        )
    if bench.sim is not None:
        from drivers.analog import HGC_MODELS
        from sim_backends.bench import BenchModel, predict_readings_mm

        model = BenchModel(bench.sim, work_centre_mm=work_centre(plan))
        half = HGC_MODELS[bench.sim.sensors.model][1]
        plan.problems.extend(
            check_sensor_ranges(plan, lambda q: predict_readings_mm(model, np.asarray(q)), half)
        )
        read_time = bench.sim.sensors.read_time_s
        module_period: float | None = bench.sim.sensors.sample_period_s

        limits = limits_of_sim(bench)
        assert limits is not None
        problems, warnings = check_stage_limits(campaign, plan, bench, limits)
        plan.problems.extend(problems)
        plan.warnings.extend(warnings)
    else:
        plan.notes.append(
            "sensor ranges are predicted at the start of the run from a first reading "
            "at the first point; the step grid and the controller's own limits are read "
            "from the controller"
        )
        if bench.sensors is None:  # BenchConfig refuses a hardware bench without sensors
            raise ValueError(f"bench {bench.name!r} has no sensors")
        module_period = None

    timing = timing_of_bench(bench, campaign)
    set_duration(plan, campaign, bench, timing)  # until: decided: the rounds' maximum
    read_time = timing.read_s
    plan.warnings.extend(
        sampling_warnings(campaign, bench, read_time, bench.sample_period_s, module_period)
    )
    return plan
