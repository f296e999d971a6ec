"""``orthod check``: a campaign's plan with every problem found and its duration; moves nothing.

It joins the pieces that each know one thing — the plan's points
(:mod:`orthod.campaign.plan`), the readings the bench's nominal geometry
predicts (:mod:`orthod.campaign.nominal`), the controller's limits
(:mod:`orthod.campaign.stage_limits`) and the time model
(:mod:`orthod.campaign.timing`) — so that none of them imports another's
caller (the plan is data; the checks and the clock read it).
"""

from __future__ import annotations

from orthod.campaign.nominal import nominal_bench, range_problems
from orthod.campaign.plan import (
    CommandFor,
    Plan,
    build_plan,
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
    # the readings from the bench's nominal geometry (orthod.campaign.nominal), both
    # kinds of bench: the simulator is a backend, not a model planning consults
    nominal = nominal_bench(bench, centre_mm=work_centre(plan))
    plan.problems.extend(range_problems(plan, nominal))
    if bench.sim is not None:
        module_period: float | None = bench.sim.sensors.sample_period_s

        limits = limits_of_sim(bench)
        assert limits is not None
        problems, warnings = check_stage_limits(campaign, plan, bench, limits)
        plan.problems.extend(problems)
        plan.warnings.extend(warnings)
    else:
        plan.notes.append(
            "sensor ranges predicted with the sensors centred at the work centre "
            f"({', '.join(f'{v:.4f}' for v in nominal.zero_mm)}) mm; the run predicts them "
            "again from a first reading at the first point; the step grid and the "
            "controller's own limits are read from the controller"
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
