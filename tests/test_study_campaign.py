"""A Monte Carlo study of a given campaign on its simulated bench: the user's own bench."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from orthod.campaign.runner import execute
from orthod.config import load_campaign
from orthod.store import read_samples
from orthod.study.campaigns import simulate_campaigns
from orthod.study.sensitivity import load_study, run_study


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


TILTED_BENCH = {
    "name": "tilted",
    "sim": {
        "seed": 7,
        "stage": {
            "angles_deg": {"xy": 89.8, "xz": 90.15, "yz": 90.05},
            "rotation_deg": [0.5, -0.3, 1.0],
            "straightness_um": 0.5,
            "backlash_mm": 0.002,
            "positioning_sd_mm": 0.0,  # the landings then follow from the commands alone
        },
        "sensors": {
            "model": "HG-C1030",
            "noise_sd_mm": 0.0,
            "tilt_deg": {"a": [3.0, -2.0], "b": [2.5, 1.0], "c": [-1.5, 2.0]},
            "sample_period_s": 0.1,
            "drift_mm_per_min": {"a": 0.001, "b": -0.001, "c": 0.002},
        },
        "gauge_block": {"rotation_deg": [1.5, -1.0, 2.0], "face_squareness_deg": 0.01},
    },
}


def _tilted_campaign(workdir: Path) -> Path:
    write_yaml(workdir / "tilted-bench.yaml", TILTED_BENCH)
    return write_yaml(
        workdir / "tilted.yaml",
        {
            "name": "tilted",
            "bench": "tilted-bench.yaml",
            "trajectories": [
                {
                    "name": "x",
                    "direction": "x",
                    "start_mm": [21.4, 25, 25],
                    "step_mm": 0.3,
                    "points": 25,
                },
                {
                    "name": "y",
                    "direction": "y",
                    "start_mm": [25, 21.4, 25],
                    "step_mm": 0.3,
                    "points": 25,
                },
                {
                    "name": "z",
                    "direction": "z",
                    "start_mm": [25, 25, 21.4],
                    "step_mm": 0.3,
                    "points": 25,
                },
            ],
            "acquisition": {"settle_s": 0.2, "samples_per_point": 4, "passes": 2},
            "output": {"dir": "runs"},
        },
    )


def test_a_tilted_rotated_bench_reaches_the_study_whole_and_runs_as_in_process(workdir: Path):
    """Fixed beam tilts, block and stage rotation, straightness, backlash, the conversion
    period and drift all reach the study: its campaign is the in-process run's, row by row."""
    campaign = _tilted_campaign(workdir)
    (workdir / "mc.yaml").write_text("study: monte-carlo\ncampaign: tilted.yaml\ncampaigns: 10\n")
    study = load_study(workdir / "mc.yaml")
    loaded = load_campaign(campaign)
    assert study.sim == loaded.bench.sim
    assert study.acquisition == loaded.campaign.acquisition
    assert study.trajectories == loaded.campaign.trajectories

    run = execute(loaded, output_dir=workdir / "runs")
    assert run.status == "completed"
    rows = read_samples(run.run_dir / "samples.csv")
    sim = simulate_campaigns(
        study.sim, study.campaign_config(), study.plan(), np.random.default_rng(0), 2
    )
    step = sim.resolution_mm
    for j, name in enumerate(sim.names):
        mine = [r for r in rows if r.trajectory == name]
        assert [(r.index, r.pass_) for r in mine] == list(
            zip(sim.index[j], sim.passes[j], strict=True)
        )
        enc = np.array([r.enc for r in mine])
        assert np.array_equal(sim.encoders[j][0], enc)
        assert np.allclose(sim.time_s[j][0], [r.time_s for r in mine], atol=1e-9, rtol=0)
        diff = np.abs(sim.readings[j][0] - np.array([r.s for r in mine]))
        # the same ADC codes, but for a read landing within float noise of a code boundary
        assert diff.max() <= step
        assert np.mean(diff == 0) > 0.98

    # the truth: the stage's own angles (a whole-stage rotation changes none)
    truth = TILTED_BENCH["sim"]["stage"]["angles_deg"]
    assert np.degrees(sim.true_angles_rad) == pytest.approx(list(truth.values()), abs=1e-9)

    # and the study's analysis of that campaign is the run's own
    results = run.results
    assert results is not None
    (workdir / "mc0.yaml").write_text(
        "study: monte-carlo\ncampaign: tilted.yaml\ncampaigns: 10\nseed: 3\n"
    )
    doc = run_study(load_study(workdir / "mc0.yaml"))
    for pair, a in doc["angles"].items():
        assert a["true_deg"] == truth[pair]
        err = results.angles[pair].angle_deg - truth[pair]
        assert abs(a["bias_deg"] - err) < 2e-5, pair  # noise-free: every campaign alike
        assert a["sd_deg"] < 2e-5
    assert doc["passes"] == 2 and doc["sample_period_s"] == 0.1
    assert doc["time_per_line_s"]["x"] == pytest.approx(rows[49].time_s - rows[0].time_s, abs=1e-6)


def test_study_takes_its_defaults_from_the_campaign_and_its_bench(workdir: Path, cli):
    (workdir / "mc.yaml").write_text(
        "study: monte-carlo\ncampaign: campaign-demo.yaml\ncampaigns: 400\n"
        "sim: {sensors: {noise_sd_mm: 0.005}}\n"
    )
    study = load_study(workdir / "mc.yaml")
    assert study.sim.stage.angles_deg.model_dump() == {"xy": 89.85, "xz": 90.12, "yz": 89.93}
    assert study.sim.sensors.model == "HG-C1030"
    assert study.sim.sensors.noise_sd_mm == 0.005  # the study's own key wins
    assert study.sim.sensors.tilt_deg == {"a": (1.0, 0.5), "b": (-0.8, 0.6), "c": (0.7, -0.9)}
    assert study.acquisition.samples_per_point == 8
    assert [(t.name, t.points, t.step_mm) for t in study.trajectories] == [
        ("x", 25, 0.3),
        ("y", 25, 0.3),
        ("z", 25, 0.3),
    ]
    code, out, err = cli("simulate", "mc.yaml", "--json")
    assert code == 0, err
    doc = json.loads(out)
    for pair, truth in study.sim.stage.angles_deg.model_dump().items():
        a = doc["angles"][pair]
        assert a["true_deg"] == truth
        # the bench's guides are not straight (0.5 µm): a short line sees their slope
        assert abs(a["bias_deg"]) < 0.01
        assert 0.9 < a["coverage"] <= 1.0


def test_old_study_keys_say_where_they_went(workdir: Path, cli):
    (workdir / "mc.yaml").write_text(
        "study: monte-carlo\nsensors: {noise_sd_mm: 0.01}\nsamples_per_point: 4\n"
    )
    code, _, err = cli("simulate", "mc.yaml")
    assert code == 2
    assert "mc.yaml:2: sensors: moved: the simulated bench is now sim.sensors" in err
    assert "mc.yaml:3: samples_per_point: moved" in err and "acquisition.samples_per_point" in err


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
