"""The uncertainty budget, the scale factors' uncertainty and tilt intervals, and
straightness against its noise floor — on campaigns acquired from the simulated
devices (virtual clock), analysed by the estimator directly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from simcampaign import CONFIGS, acquire, demo_configs

from orthod.estimate.analysis import analyze
from orthod.estimate.budget import tilt_interval_deg
from orthod.estimate.settings import AnalysisConfig
from orthod.estimate.straightness import min_zone_width, unit_noise_floor

SEEDS = range(50)


@pytest.fixture(scope="module")
def campaigns() -> list[tuple[dict, np.ndarray]]:
    """50 demo campaigns, each on a bench with its own beam tilts (within ±4°)."""
    rng = np.random.default_rng(20261216)
    out = []
    for seed in SEEDS:
        campaign, bench = demo_configs(seed=1000 + seed)
        assert bench.sim is not None
        bench.sim.sensors.tilt_deg = {
            s: (float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4))) for s in "abc"
        }
        trajs, resolution, k_true = acquire(campaign, bench)
        out.append((analyze(trajs, campaign.analysis, resolution_mm=resolution).to_json(), k_true))
    return out


def test_every_scale_factor_has_an_uncertainty_and_its_tilt_interval_covers_the_truth(
    campaigns: list[tuple[dict, np.ndarray]],
) -> None:
    covered, resolved = [], 0
    for results, k_true in campaigns:
        cal = results["calibration"]
        for i, ax in enumerate("uvw"):
            k, u, U = (
                cal[key][ax] for key in ("scale_factors", "scale_factor_u", "scale_factor_U")
            )
            assert 0 < u < 0.01 and pytest.approx(2 * u) == U
            truth = math.degrees(math.acos(1.0 / k_true[i]))
            iv = tilt_interval_deg(k, U)
            covered.append(iv is not None and iv[0] <= truth <= iv[1])
            # results.json gives the interval only where it excludes 0°, else its bound
            if iv is not None and iv[0] > 0:
                resolved += 1
                assert cal["tilt_interval_deg"][ax] == pytest.approx(list(iv))
                assert ax not in cal["tilt_upper_bound_deg"]
            elif iv is not None:
                assert ax not in cal["tilt_interval_deg"]
                assert cal["tilt_upper_bound_deg"][ax] == pytest.approx(iv[1])
            else:
                assert ax in cal["below_one"]
    coverage = float(np.mean(covered))
    assert coverage >= 0.90, coverage
    # both kinds occur: tilts of a few degrees resolved, near-zero ones bounded
    assert 0 < resolved < len(covered)


def test_budget_components_add_in_quadrature_to_u(
    campaigns: list[tuple[dict, np.ndarray]],
) -> None:
    for results, _ in campaigns:
        budget = results["uncertainty_budget"]
        assert list(budget["pairs"]) == list(results["angles"])
        for pair, b in budget["pairs"].items():
            rows = b["components"]
            total = math.sqrt(sum(r["u_deg"] ** 2 for r in rows))
            u = results["angles"][pair]["u_deg"]
            assert total == pytest.approx(u, rel=0.01)
            assert b["u_deg"] == pytest.approx(total, rel=1e-12)
            assert sum(r["share"] for r in rows) == pytest.approx(1.0)
            names = [r["name"] for r in rows]
            assert names[:2] == ["sensor noise (line fit)", "scale calibration"]
            assert {"artifact (gauge-block face squareness)", "encoders (resolution)"} <= set(names)


def test_type_b_inputs_are_their_own_rows_and_still_add_up() -> None:
    campaign, bench = demo_configs(seed=7)
    trajs, resolution, _ = acquire(campaign, bench)
    cfg = AnalysisConfig.model_validate(
        {
            "artifact": {"face_squareness_deg": 0.01},
            "encoders": {"resolution_mm": 0.0001},
            "sensors": {"linearity_mm": 0.002, "scale_rel": 0.001},
        }
    )
    results = analyze(trajs, cfg, resolution_mm=resolution).to_json()
    for pair, b in results["uncertainty_budget"]["pairs"].items():
        rows = {r["name"]: r for r in b["components"]}
        art = rows["artifact (gauge-block face squareness)"]
        assert art["type"] == "B" and art["u_input"] == pytest.approx(0.01)
        # a face-squareness error shears the frame: of the order of itself per pair
        assert 0.002 < art["u_deg"] < 0.02
        assert art["sensitivity_deg_per_unit"] == pytest.approx(art["u_deg"] / 0.01)
        assert rows["sensor linearity"]["u_deg"] > 0
        assert rows["encoders (resolution)"]["u_deg"] > 0
        # the calibration measures each sensor's scale: a scale error cancels
        assert rows["sensor scale"]["u_deg"] < 1e-6
        total = math.sqrt(sum(r["u_deg"] ** 2 for r in rows.values()))
        assert total == pytest.approx(results["angles"][pair]["u_deg"], rel=0.01)


def test_straightness_on_the_simulated_bench_is_noise_limited() -> None:
    """The demo bench's axes are straight to 0.5 µm; 10 µm sensors read 11–14 µm."""
    campaign, bench = demo_configs()
    trajs, resolution, _ = acquire(campaign, bench)
    results = analyze(trajs, campaign.analysis, resolution_mm=resolution).to_json()
    for name, line in results["lines"].items():
        su = line["straightness_u"]
        assert su["noise_limited"] is True, name
        assert su["noise_source"].startswith("repeatability")
        assert line["straightness_um"]["lsq"] == pytest.approx(
            line["straightness_mm"]["lsq"] * 1000
        )
        for plane in su["planes"].values():
            # 10 µm per read, 8 reads a point: 3.5 µm per point
            assert plane["noise_sd_mm"] == pytest.approx(0.01 / math.sqrt(8), rel=0.25)
            # 25 points of pure noise span about 4 sd
            assert 3.2 < plane["noise_floor_lsq_mm"] / plane["noise_sd_mm"] < 4.4
            assert plane["U_lsq_mm"] == pytest.approx(2 * plane["u_lsq_mm"])
        assert line["straightness_mm"]["lsq"] <= su["noise_floor_lsq_mm"] + su["U_lsq_mm"]


def test_a_bent_axis_is_not_noise_limited() -> None:
    """Straightness well above the noise (20 µm waves of 6 mm over 7.2 mm; 3.5 µm noise) is reported as such."""
    campaign, bench = demo_configs(
        stage={**_stage(), "straightness_um": 20.0, "straightness_period_mm": 6.0}
    )
    trajs, resolution, _ = acquire(campaign, bench)
    results = analyze(trajs, campaign.analysis, resolution_mm=resolution).to_json()
    flags = [ln["straightness_u"]["noise_limited"] for ln in results["lines"].values()]
    assert flags == [False, False, False]


def _stage() -> dict:
    import yaml

    return yaml.safe_load((CONFIGS / "bench-sim.yaml").read_text())["sim"]["stage"]


def test_noise_floor_min_zone_agrees_with_the_exact_hull() -> None:
    """The floor's small-angle minimum zone equals the exact rotating-calipers width."""
    t = np.linspace(0.0, 7.2, 25)
    floor = unit_noise_floor(t)
    rng = np.random.default_rng(3)
    widths = []
    for _ in range(400):
        y = rng.normal(size=25) * 1e-3
        a = np.column_stack([np.ones_like(t), t])
        y = y - a @ np.linalg.lstsq(a, y, rcond=None)[0]
        widths.append(min_zone_width(t, y) / 1e-3)
    assert floor.mz_mean == pytest.approx(float(np.mean(widths)), rel=0.05)
    assert floor.mz_mean < floor.lsq_mean


def test_a_two_pass_run_has_a_drift_row_and_still_adds_up() -> None:
    from test_estimate_drift import _campaign

    results = analyze(
        _campaign(np.random.default_rng(5), drift_mm_min=(0.002, -0.001, 0.0015))
    ).to_json()
    assert "drift" in results
    for pair, b in results["uncertainty_budget"]["pairs"].items():
        rows = {r["name"]: r for r in b["components"]}
        drift = rows["drift"]
        assert drift["type"] == "A" and set(drift["u_input"]) == {"u", "v", "w"}
        assert drift["u_deg"] == pytest.approx(results["angles"][pair]["u_drift_deg"], abs=1e-12)
        total = math.sqrt(sum(r["u_deg"] ** 2 for r in rows.values()))
        assert total == pytest.approx(results["angles"][pair]["u_deg"], rel=0.01)
