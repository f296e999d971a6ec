"""Trajectories given by ``positions_mm`` (explicit distances along the direction)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from orthod.campaign.plan import build_plan
from orthod.config import CampaignConfig, trajectory_point_count
from orthod.daemon.runs import planned_points
from orthod.report.run import complete_trajectories
from orthod.store import read_samples

# end-weighted: more points near the ends, where they fix the direction best
POS = [0.0, 0.4, 0.8, 3.6, 6.8, 7.2, 7.6]


def _campaign(workdir, trajs=None, **acq):
    data = {
        "name": "pos",
        "bench": "bench-sim.yaml",
        "trajectories": trajs
        or [
            {"name": "x", "direction": "x", "start_mm": [21.2, 25, 25], "positions_mm": POS},
            {"name": "y", "direction": "y", "start_mm": [25, 21.2, 25], "positions_mm": POS},
            {
                "name": "z",
                "direction": "z",
                "start_mm": [25, 25, 21.2],
                "step_mm": 1.2,
                "points": 7,
            },
        ],
        "acquisition": {"settle_s": 0.1, "samples_per_point": 2, **acq},
    }
    path = workdir / "c.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_plan_places_each_point_at_its_distance_along_the_direction():
    c = CampaignConfig.model_validate(
        {
            "name": "p",
            "trajectories": [
                {"name": "a", "direction": [1, 1, 0], "start_mm": [1, 2, 3], "positions_mm": POS},
                {"name": "b", "direction": "y", "step_mm": 0.5, "points": 4},
            ],
        }
    )
    plan = build_plan(c)
    a, b = plan.trajectories
    d = np.array([1, 1, 0]) / np.sqrt(2)
    got = np.array([p.target for p in a.points])
    assert got == pytest.approx(np.array([1, 2, 3]) + np.outer(POS, d))
    assert [p.index for p in a.points] == list(range(len(POS)))
    assert c.trajectories[0].n_points == 7 and c.trajectories[0].span_mm == pytest.approx(7.6)
    assert c.trajectories[1].offsets_mm == pytest.approx((0.0, 0.5, 1.0, 1.5))
    assert [p.target[1] for p in b.points] == pytest.approx([2, 2.5, 3, 3.5])
    # the stored form (exclude_none) round-trips and is counted by the dict readers
    dumped = c.model_dump(mode="json", exclude_none=True)
    assert "step_mm" not in dumped["trajectories"][0]
    assert CampaignConfig.model_validate(dumped) == c
    assert [trajectory_point_count(t) for t in dumped["trajectories"]] == [7, 4]
    assert planned_points(dumped) == 11  # the daemon's progress total


@pytest.mark.parametrize(
    ("traj", "must"),
    [
        ({"positions_mm": [0, 1, 1, 2]}, "positions_mm[2] = 1 is not greater than positions_mm[1]"),
        ({"positions_mm": [0, 2, 1]}, "positions_mm must increase"),
        ({"positions_mm": [0, 1]}, "at least 3"),
        (
            {"positions_mm": [-1, 0, 1]},
            "trajectories[1].positions_mm[0]: Input should be greater than or equal to 0",
        ),
        ({"positions_mm": [0, 1, 2], "step_mm": 0.3}, "not both"),
        ({"positions_mm": [0, 1, 2], "points": 3}, "also gives points"),
        ({"step_mm": 0.3}, "needs step_mm and points, or positions_mm (missing: points)"),
        ({}, "missing: step_mm, points"),
    ],
)
def test_bad_positions_are_refused_naming_the_trajectory(workdir, cli, traj, must):
    trajs = [
        {"name": "x", "direction": "x", "start_mm": [21.2, 25, 25], "step_mm": 0.3, "points": 5},
        {"name": "y", "direction": "y", **traj},
    ]
    _campaign(workdir, trajs)
    code, _out, err = cli("check", "c.yaml")
    assert code == 2, err
    assert "Traceback" not in err
    assert "trajectories[1]" in err and must in err, err


def test_check_run_resume_and_report_take_positions(workdir, cli):
    _campaign(workdir)
    code, out, err = cli("check", "c.yaml")
    assert code == 0, err
    assert "x: 7 points from (21.200, 25.000, 25.000) to (28.800, 25.000, 25.000)" in out
    # a point placed beyond the sensors' range is found before anything moves
    trajs = yaml.safe_load((workdir / "c.yaml").read_text())["trajectories"]
    trajs[0]["positions_mm"] = [*POS, 14.0]
    _campaign(workdir, trajs)
    code, _out, err = cli("check", "c.yaml")
    assert code == 2 and "trajectories[0]" in err and "point 7" in err, err

    _campaign(workdir)
    assert cli("run", "c.yaml")[0] == 0
    (run,) = list((workdir / "runs").iterdir())
    results = json.loads((run / "results.json").read_text())
    assert results["lines"]["x"]["points"] == 7
    assert results["lines"]["x"]["travel_mm"] == pytest.approx(7.6, abs=2e-3)
    rows = read_samples(run / "samples.csv")
    xs = sorted(r.cmd[0] for r in rows if r.trajectory == "x")
    assert xs == pytest.approx([21.2 + p for p in POS])

    # cut the run short after 16 points (x and y complete): the report counts a line as
    # complete by its positions_mm, and --resume acquires the rest at their positions
    lines = (run / "samples.csv").read_text().splitlines(keepends=True)
    (run / "samples.csv").write_text("".join(lines[:17]))
    (run / "results.json").unlink()
    assert cli("report", str(run))[0] == 0
    html = (run / "report.html").read_text()
    assert "the angles above are from its complete lines" in html
    stored = yaml.safe_load((run / "campaign.yaml").read_text())
    assert complete_trajectories(stored, read_samples(run / "samples.csv")) == ["x", "y"]
    code, _out, err = cli("run", "c.yaml", "--resume", str(run))
    assert code == 0, err
    rows = read_samples(run / "samples.csv")
    assert len(rows) == 21 and len({(r.trajectory, r.index) for r in rows}) == 21
    assert sorted(r.cmd[2] for r in rows if r.trajectory == "z") == pytest.approx(
        [21.2 + 1.2 * k for k in range(7)]
    )
    assert sorted(r.cmd[1] for r in rows if r.trajectory == "y") == pytest.approx(
        [21.2 + p for p in POS]
    )
    assert json.loads((run / "results.json").read_text())["lines"]["y"]["points"] == 7
    # other positions are another campaign
    trajs = yaml.safe_load((workdir / "c.yaml").read_text())["trajectories"]
    trajs[1]["positions_mm"] = [0.0, 1.0, 2.0]
    _campaign(workdir, trajs)
    code, _out, err = cli("run", "c.yaml", "--resume", str(run))
    assert code == 2 and "differs" in err
