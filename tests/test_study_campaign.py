"""A Monte Carlo study of a given campaign on its simulated bench."""

from __future__ import annotations

import json
from pathlib import Path

from orthod.study import load_study


def test_study_takes_its_defaults_from_the_campaign_and_its_bench(workdir: Path, cli):
    (workdir / "mc.yaml").write_text(
        "study: monte-carlo\ncampaign: campaign-demo.yaml\ncampaigns: 400\n"
        "sensors: {noise_sd_mm: 0.005}\n"
    )
    study = load_study(workdir / "mc.yaml")
    assert study.stage.angles_deg == {"xy": 89.85, "xz": 90.12, "yz": 89.93}
    assert study.sensors.model == "HG-C1030"
    assert study.sensors.noise_sd_mm == 0.005  # the study's own key wins
    assert study.samples_per_point == 8
    assert [(t.name, t.points, t.step_mm) for t in study.trajectories] == [
        ("x", 25, 0.3),
        ("y", 25, 0.3),
        ("z", 25, 0.3),
    ]
    code, out, err = cli("simulate", "mc.yaml", "--json")
    assert code == 0, err
    doc = json.loads(out)
    for pair, truth in study.stage.angles_deg.items():
        a = doc["angles"][pair]
        assert a["true_deg"] == truth
        assert abs(a["bias_deg"]) < 4 * a["bias_se_deg"] + 1e-4
        assert 0.9 < a["coverage"] <= 1.0


def test_a_campaign_on_hardware_cannot_be_simulated(workdir: Path, cli):
    (workdir / "hw.yaml").write_text(
        "name: hw\nbench: bench-hardware-example.yaml\ntrajectories:\n"
        "  - {name: x, direction: x, start_mm: [20, 20, 20], step_mm: 0.3, points: 25}\n"
        "  - {name: y, direction: y, step_mm: 0.3, points: 25}\n"
    )
    (workdir / "mc.yaml").write_text("study: monte-carlo\ncampaign: hw.yaml\n")
    code, _, err = cli("simulate", "mc.yaml")
    assert code == 2
    assert "mc.yaml:2: campaign" in err and "not simulated" in err
