"""Two-pass runs on the simulated bench: results.json reports drift and reversal."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from orthod.campaign.runner import execute
from orthod.config import load_campaign

RATES = {"a": 0.003, "b": -0.002, "c": 0.004}  # mm/min


def _edit(path: Path, sim: dict) -> None:
    data = yaml.safe_load(path.read_text())
    for key, value in sim.items():
        data["sim"].setdefault(key, {}).update(value)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _run(workdir: Path, sim: dict, acquisition: dict) -> dict:
    _edit(workdir / "bench-sim.yaml", sim)
    camp = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    camp["acquisition"].update(acquisition)
    (workdir / "campaign-demo.yaml").write_text(yaml.safe_dump(camp, sort_keys=False))
    out = execute(load_campaign(workdir / "campaign-demo.yaml"), output_dir=workdir / "runs")
    assert out.status == "completed"
    return json.loads((out.run_dir / "results.json").read_text())


def test_a_two_pass_demo_run_recovers_the_benchs_drift_and_a_closed_loop_reversal_of_zero(
    workdir: Path,
) -> None:
    res = _run(
        workdir,
        {"sensors": {"noise_sd_mm": 0.002, "sample_period_s": 0.1, "drift_mm_per_min": RATES}},
        {"passes": 2},
    )
    for name, truth in RATES.items():
        d = res["drift"][name]
        assert 0 < d["u_mm_per_min"] < 0.0015
        assert abs(d["rate_mm_per_min"] - truth) < 3 * d["u_mm_per_min"], (name, d)
    for name, line in res["lines"].items():
        # the rulers close the loop within 1 µm from either side: no reversal to speak of
        assert abs(line["reversal_mm"]) < 3 * line["reversal_u_mm"] + 0.001, (name, line)
    truth = {"xy": 89.85, "xz": 90.12, "yz": 89.93}
    for pair, a in res["angles"].items():
        assert abs(a["angle_deg"] - truth[pair]) < 2 * a["U_deg"]
        assert a["u_drift_deg"] < 0.1 * a["u_deg"]
    assert res["method"]["drift"]["estimated"] is True


def test_an_open_loop_stage_shows_its_backlash_as_reversal(workdir: Path) -> None:
    res = _run(
        workdir,
        {
            "stage": {"backlash_mm": 0.006, "positioning_sd_mm": 0.0},
            "sensors": {"noise_sd_mm": 0.002},
        },
        {"passes": 2, "position_tolerance_mm": 0.02},
    )
    for name, line in res["lines"].items():
        # back minus out at the same target: the carriage lags 3 µm behind each way
        assert line["reversal_mm"] == pytest.approx(0.006, abs=3 * line["reversal_u_mm"] + 3e-4), (
            name
        )
