"""orthod's nominal bench geometry: readings as a function of the commanded point.

Known answers by hand, the margin against the simulator's true readings
(the simulator is the test's reference, never the check's), and the check's
problems on both kinds of bench.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from orthod.campaign.check import check_campaign
from orthod.campaign.nominal import NominalBench, nominal_bench, range_problems
from orthod.campaign.plan import build_plan, work_centre
from orthod.config import BenchConfig, CampaignConfig, load_bench, load_campaign
from sim_backends.bench import BenchModel

ROOT = Path(__file__).resolve().parents[1]


def _campaign(start_x: float, points: int = 25, bench: object = None) -> CampaignConfig:
    return CampaignConfig.model_validate(
        {
            "name": "t",
            "bench": bench,
            "trajectories": [
                {
                    "name": "x",
                    "direction": "x",
                    "start_mm": [start_x, 25, 25],
                    "step_mm": 0.3,
                    "points": points,
                },
                {
                    "name": "y",
                    "direction": "y",
                    "start_mm": [25, 21.4, 25],
                    "step_mm": 0.3,
                    "points": 25,
                },
            ],
        }
    )


def test_readings_are_the_offset_from_the_zero_and_a_spot_off_its_face_misses() -> None:
    nb = NominalBench(
        {"a": 5.0, "b": 5.0, "c": 5.0},
        (25.0, 25.0, 25.0),
        "by hand",
        block_mm=(30.0, 30.0, 30.0),
        misalignment_rad=0.0,
    )
    assert nb.readings_mm((28.0, 24.0, 25.5)).tolist() == [3.0, -1.0, 0.5]
    # 16 mm along y: a's and c's spots are 16 mm from their faces' centres, past 15
    r = nb.readings_mm((25.0, 41.0, 25.0))
    assert math.isnan(r[0]) and r[1] == 16.0 and math.isnan(r[2])
    # the zero from a first reading: (−3.6, +0.1, 0) at (21.4, 25, 25) puts it at (25, 24.9, 25)
    z = nb.zeroed_at((21.4, 25.0, 25.0), (-3.6, 0.1, 0.0)).zero_mm
    assert z == pytest.approx((25.0, 24.9, 25.0), abs=1e-12)


def test_the_shipped_bench_states_its_zero_and_misalignment() -> None:
    nb = nominal_bench(load_bench(ROOT / "configs" / "bench-sim.yaml"), centre_mm=(1.0, 2.0, 3.0))
    assert nb.zero_mm == (25.0, 25.0, 25.0)  # sim.gauge_block.zero_at_mm beats the centre
    assert nb.half_range_mm == {"a": 5.0, "b": 5.0, "c": 5.0}  # HG-C1030
    # block rotation 0.4 + 0.3 + 0.5°, axis deviations (−0.15, 0.12, −0.07)° root-sum-square
    assert nb.misalignment_rad == pytest.approx(
        math.radians(1.2 + math.sqrt(0.15**2 + 0.12**2 + 0.07**2))
    )
    assert nb.straightness_mm == pytest.approx(3 * math.sqrt(2) * 0.0005)
    # 4 mm from the zero along x: 4 × (0.02451 + 1/cos φ − 1) + 0.0021 mm
    # the most tilted beam is c's, (0.7, −0.9)°, and its face turns by the misalignment
    phi = math.atan(math.hypot(math.tan(math.radians(0.7)), math.tan(math.radians(-0.9))))
    phi += nb.misalignment_rad
    expect = 4 * (nb.misalignment_rad + 1 / math.cos(phi) - 1) + nb.straightness_mm
    assert nb.margin_mm((29.0, 25.0, 25.0)) == pytest.approx(expect)
    assert 0.09 < expect < 0.11


def _tilted_bench(seed: int) -> BenchConfig:
    rng = np.random.default_rng(seed)
    data = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())
    sim = data["sim"]
    sim["stage"]["angles_deg"] = {k: float(90 + rng.uniform(-0.5, 0.5)) for k in ("xy", "xz", "yz")}
    sim["stage"]["rotation_deg"] = rng.uniform(-0.5, 0.5, 3).tolist()
    sim["stage"]["straightness_um"] = 2.0
    sim["gauge_block"]["rotation_deg"] = rng.uniform(-1.5, 1.5, 3).tolist()
    sim["gauge_block"]["face_squareness_deg"] = float(rng.uniform(-0.3, 0.3))
    sim["sensors"]["tilt_deg"] = {s: rng.uniform(-2, 2, 2).tolist() for s in "abc"}
    sim["sensors"]["model"] = "HG-C1050"
    return BenchConfig.model_validate(data)


@pytest.mark.parametrize("seed", range(6))
def test_the_simulators_true_readings_stay_within_the_margin(seed: int) -> None:
    bench = _tilted_bench(seed)
    assert bench.sim is not None
    nb = nominal_bench(bench)
    model = BenchModel(bench.sim)
    rng = np.random.default_rng(100 + seed)
    worst = 0.0
    for q in np.asarray(nb.zero_mm) + rng.uniform(-12, 12, (400, 3)):
        true, nominal = model.true_readings_mm(q), nb.readings_mm(q)
        hit = np.isfinite(nominal)
        # where nominal says the spot stays on its face (margin kept), so it does
        assert np.isfinite(true[hit]).all()
        err = float(np.max(np.abs(true[hit] - nominal[hit]), initial=0.0))
        assert err <= nb.margin_mm(q), (q, err, nb.margin_mm(q))
        worst = max(worst, err / nb.margin_mm(q))
    assert worst > 0.2  # the bound is not loose by orders of magnitude


def test_check_finds_a_line_within_the_margin_of_the_range_on_a_simulated_bench() -> None:
    bench = load_bench(ROOT / "configs" / "bench-sim.yaml")
    # x from 20.1 (approach 20.05) to 27.3: a reads −4.95 mm at the approach point, inside
    # ±5 mm but within the 0.12 mm margin; the other end (+2.3) is well inside
    plan = check_campaign(_campaign(20.1), bench)
    (problem,) = [p.message for p in plan.problems if "sensor a" in p.message]
    assert "approach point" in problem and "predicted at -4.950 mm" in problem
    assert "less the 0.1" in problem and "(and " in problem  # approach and point 0 both
    assert check_campaign(_campaign(21.4), bench).problems == []


def test_check_predicts_ranges_on_a_hardware_bench_centred_at_the_work_centre() -> None:
    bench = load_bench(ROOT / "configs" / "bench-hardware-example.yaml")  # HG-C1050: ±15 mm
    fits = check_campaign(_campaign(11.0, points=60), bench)  # 17.7 mm + approach: ±8.9
    assert not [p for p in fits.problems if "sensor" in p.message]
    assert any("centred at the work centre" in n for n in fits.notes)
    plan = build_plan(_campaign(11.0, points=110))  # 32.7 mm: no centring fits ±15 mm
    nb = nominal_bench(bench, centre_mm=(27.35, 25.0, 25.0))
    problems = range_problems(plan, nb)
    # 1° assumed (hardware states none): margin 0.01745 × 16.4 mm = 0.286 mm, so the
    # approach point, points 0-5 (x ≤ 12.5) and 104-109 (x ≥ 42.2) are out: 13 of 111
    assert [p.message for p in problems] == [
        "trajectory 'x' approach point (10.9500, 25.0000, 25.0000): sensor a predicted at "
        "-16.400 mm, outside its range ±15 mm less the 0.286 mm the prediction may be off "
        "by (and 12 more of its 111 targets)"
    ]


@pytest.mark.parametrize(
    "campaign", ["campaign-demo.yaml", "campaign-paper-table4.yaml", "campaign-decide.yaml"]
)
def test_the_shipped_campaigns_readings_agree_with_the_simulator(campaign: str) -> None:
    """Every target of a shipped campaign: the nominal reading is the simulator's true
    one within the margin, and within 0.1 mm (the campaigns stay near the zero)."""
    loaded = load_campaign(ROOT / "configs" / campaign)
    assert loaded.bench.sim is not None
    plan = build_plan(loaded.campaign)
    centre = work_centre(plan)
    nb = nominal_bench(loaded.bench, centre_mm=centre)
    model = BenchModel(loaded.bench.sim, work_centre_mm=centre)
    for p in plan.all_targets():
        true, nominal = model.true_readings_mm(np.asarray(p.target)), nb.readings_mm(p.target)
        assert np.isfinite(true).all() and np.isfinite(nominal).all()
        err = float(np.max(np.abs(true - nominal)))
        assert err <= min(nb.margin_mm(p.target), 0.1), (p.label, err)
