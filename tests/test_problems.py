"""Plan problems carry their field path as data (no reading it back from the message)."""

from __future__ import annotations

from pathlib import Path

from orthod.campaign.plan import build_plan, check_resolvable, check_travel, sampling_warnings
from orthod.campaign.problems import Problem, problem_bodies, problems_error
from orthod.config import BenchConfig, CampaignConfig, LoadedCampaign

TRAVEL = {"x": (0.0, 50.0), "y": (0.0, 50.0), "z": (0.0, 50.0)}


def _campaign(**acq: float) -> CampaignConfig:
    return CampaignConfig.model_validate(
        {
            "name": "t",
            "bench": "b.yaml",
            "trajectories": [
                {
                    "name": "x",
                    "direction": "x",
                    "start_mm": [10, 10, 10],
                    "step_mm": 1,
                    "points": 5,
                },
                # no start_mm: it starts where "x" does
                {"name": "y", "direction": "y", "step_mm": 1, "points": 5},
                {
                    "name": "z",
                    "direction": "z",
                    "start_mm": [10, 10, 47],
                    "step_mm": 1,
                    "points": 5,
                },
            ],
            "acquisition": {"approach_mm": 0.5, **acq},
        }
    )


def test_a_start_out_of_travel_names_the_start_it_inherits_and_a_line_leaving_names_the_line():
    campaign = _campaign()
    plan = build_plan(campaign)
    assert [(t.source, t.start_source) for t in plan.trajectories] == [(0, 0), (1, 0), (2, 2)]
    # x = 10 everywhere but along x: every line starts out of x's travel [12, 50]
    found = check_travel(plan, {**TRAVEL, "x": (12.0, 50.0)})
    assert [(p.path, p.field) for p in found] == [
        (("trajectories", 0, "start_mm"), "trajectories[0].start_mm"),
        (("trajectories", 0, "start_mm"), "trajectories[0].start_mm"),  # y's, from x's start
        (("trajectories", 2, "start_mm"), "trajectories[2].start_mm"),  # z's own start
        (("trajectories", 2), "trajectories[2]"),  # and z runs out of z's travel (51 > 50)
    ]
    assert found[1].message.startswith("trajectory 'y' approach point")
    # z runs from 47 to 51 (and its approach at 46.5 is inside): the line is the cause
    found = check_travel(plan, TRAVEL)
    assert [p.path for p in found] == [("trajectories", 2)]
    assert found[0].message.startswith("trajectory 'z' point 4 ")


def test_the_error_and_the_daemon_bodies_are_built_from_the_path(tmp_path: Path) -> None:
    campaign = _campaign()
    lines = {("trajectories",): 3, ("trajectories", 2): 9, ("trajectories", 2, "start_mm"): 10}
    loaded = LoadedCampaign(
        campaign=campaign,
        bench=BenchConfig.model_validate({"name": "b", "sim": {}}),
        path=tmp_path / "c.yaml",
        lines=lines,
    )
    problems = [
        Problem("at the start", ("trajectories", 2, "start_mm")),
        Problem("along the line", ("trajectories", 2)),
        Problem("the tolerance", ("acquisition", "position_tolerance_mm")),  # no line: none
    ]
    text = str(problems_error(loaded, problems, "2 problem(s)"))
    assert text.splitlines()[1:] == [
        f"{loaded.path}:10: trajectories[2].start_mm: at the start",
        f"{loaded.path}:9: trajectories[2]: along the line",
        f"{loaded.path}: acquisition.position_tolerance_mm: the tolerance",
    ]
    assert problem_bodies(problems[:1]) == [
        {"path": "trajectories[2].start_mm", "line": None, "reason": "at the start"}
    ]
    assert problem_bodies(problems[1:2], with_line=False) == [
        {"path": "trajectories[2]", "reason": "along the line"}
    ]


def test_resolution_and_sampling_findings_name_their_fields() -> None:
    bench = BenchConfig.model_validate({"name": "b", "sim": {"sensors": {"noise_sd_mm": 0.001}}})
    campaign = CampaignConfig.model_validate(
        {
            "name": "t",
            "bench": "b.yaml",
            "trajectories": [
                {
                    "name": "x",
                    "direction": "x",
                    "start_mm": [10, 10, 10],
                    "step_mm": 1,
                    "points": 5,
                },
                {"name": "y", "direction": "y", "step_mm": 0.001, "points": 3},
            ],
            "acquisition": {"settle_s": 0.01, "samples_per_point": 4},
        }
    )
    short = check_resolvable(campaign, bench)
    assert [p.path for p in short] == [("trajectories", 1)]
    assert "trajectory 'y' travels 0.002 mm" in short[0].message
    warned = sampling_warnings(campaign, bench, 0.002, 0.1, 0.1)
    assert [w.field for w in warned] == ["acquisition.settle_s"]
    warned = sampling_warnings(campaign, bench, 0.002, 0.0, None)
    assert [w.field for w in warned] == ["bench.sensors.sample_period_s"]
    assert warned[0].message.startswith("sensors.sample_period_s is 0: the 4 reads")
