"""The uncertainty is calibrated: ±U covers the truth at its stated rate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orthod.config import AnalysisConfig
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.uncertainty import shortest_interval
from orthod.study.sensitivity import MonteCarloStudy, campaign_errors, summarize
from sim_backends.bench import axes_from_angles


def _bench(angle: float, noise: float) -> dict:
    """The paper's sensors; straight guides, so that the truth is the axes' own angle."""
    return {
        "stage": {
            "angles_deg": {"xy": angle, "xz": angle, "yz": angle},
            "straightness_um": 0.0,
        },
        "sensors": {"model": "HG-C1030", "noise_sd_mm": noise},
    }


def _study(angle: float, campaigns: int = 3000) -> MonteCarloStudy:
    return MonteCarloStudy.model_validate(
        {
            "study": "monte-carlo",
            "campaigns": campaigns,
            "sim": _bench(angle, 0.01),
            "acquisition": {"samples_per_point": 1},
            "vary": {
                "sensor_tilt_deg": {"distribution": "uniform", "value": 10},
                "block_rotation_deg": {"distribution": "uniform", "value": 2},
            },
        }
    )


@pytest.mark.parametrize("angle", [90.0, 82.7])
def test_closed_form_U_covers_the_truth_95_percent_of_campaigns(angle: float) -> None:
    st = _study(angle)
    res = summarize(campaign_errors(st, st.analysis, st.campaigns, seed=11), ["x", "y", "z"])
    for pair, a in res.items():
        assert a["true_deg"] == pytest.approx(angle, abs=1e-9)
        assert 0.935 <= a["coverage"] <= 0.965, (pair, a["coverage"])
        # and the estimator is unbiased at the noise floor despite 10° sensor tilts
        assert abs(a["bias_deg"]) < max(0.005, 3 * a["bias_se_deg"])
        assert a["rms_deg"] < 1.1 * a["mean_u_deg"]


def test_paper_method_is_thrown_by_sensor_tilt_where_orthod_is_not() -> None:
    st = MonteCarloStudy.model_validate(
        {
            "study": "monte-carlo",
            "sim": _bench(82.7, 0.001),
            "acquisition": {"samples_per_point": 1},
            "vary": {"sensor_tilt_deg": {"distribution": "uniform", "value": 10}},
        }
    )
    paper = summarize(
        campaign_errors(st, AnalysisConfig(method="paper"), 500, seed=2), ["x", "y", "z"]
    )
    ours = summarize(campaign_errors(st, st.analysis, 500, seed=2), ["x", "y", "z"])
    for pair in paper:
        # tilts up to 10° scatter the paper's angles far beyond the noise floor
        assert paper[pair]["rms_deg"] > 5 * ours[pair]["rms_deg"], pair
        assert ours[pair]["rms_deg"] < 1.1 * ours[pair]["mean_u_deg"]
        # the simulated bench lands each line's first point (a short move after the
        # approach) with another lateral offset than the rest: ≈ 0.0013° at 7.2 mm,
        # seen by the in-process simulation alike, and far below its 10 µm noise floor
        assert abs(ours[pair]["bias_deg"]) < max(0.002, 3 * ours[pair]["bias_se_deg"])


def _campaign(noise: float, seed: int, angles=(89.0, 90.5, 88.0)) -> list[TrajectorySamples]:
    rng = np.random.default_rng(seed)
    axes = axes_from_angles(*angles)
    k = np.array([1.01, 1.0, 1.015])
    out = []
    for j, name in enumerate("xyz"):
        idx = np.arange(25)
        cmd = np.zeros((25, 3))
        cmd[:, j] = 0.3 * idx
        s = k * (cmd @ axes.T) + rng.normal(0, noise, (25, 3))
        out.append(TrajectorySamples(name=name, index=idx, cmd=cmd, enc=cmd.copy(), s=s))
    return out


def test_monte_carlo_and_closed_form_agree() -> None:
    trajs = _campaign(0.01, seed=5)
    cfg = AnalysisConfig(uncertainty={"method": "monte-carlo", "trials": 20000, "seed": 1})
    res = analyze(trajs, cfg).to_json()
    for pair, a in res["angles"].items():
        assert a["u_deg"] == pytest.approx(a["u_closed_form_deg"], rel=0.04), pair
        # Gaussian output: shortest 95 % half-width ≈ 1.96 u
        assert a["U_deg"] == pytest.approx(1.96 * a["u_deg"], rel=0.04), pair
        lo, hi = a["coverage_interval_deg"]
        assert lo < a["angle_deg"] < hi
    assert res["method"]["uncertainty"]["method"] == "monte-carlo"


def test_closed_form_matches_the_textbook_formula_without_calibration() -> None:
    # isotropic σ: u(θ)² = σ²/Σt² for each of the two lines
    trajs = _campaign(0.01, seed=9, angles=(90.0, 90.0, 90.0))
    res = analyze(trajs, AnalysisConfig(scale_calibration="none")).to_json()
    sigma = np.mean(list(res["method"]["uncertainty"]["noise_sd_mm"].values()))
    t = 0.3 * np.arange(25)
    expect = math.degrees(math.sqrt(2 * sigma**2 / np.sum((t - t.mean()) ** 2)))
    for a in res["angles"].values():
        assert a["u_deg"] == pytest.approx(expect, rel=0.15)


def test_type_b_inputs_enter_only_when_given() -> None:
    trajs = _campaign(0.01, seed=4)
    base = analyze(trajs).to_json()
    sq = analyze(trajs, AnalysisConfig(artifact={"face_squareness_deg": 0.05})).to_json()
    for pair in base["angles"]:
        u0, u1 = base["angles"][pair]["u_deg"], sq["angles"][pair]["u_deg"]
        assert math.sqrt(u1**2 - u0**2) == pytest.approx(0.05, rel=0.1)
    # a sensor scale error is what the encoder calibration removes ...
    sc = analyze(trajs, AnalysisConfig(sensors={"scale_rel": 0.01})).to_json()
    for pair in base["angles"]:
        assert sc["angles"][pair]["u_deg"] == pytest.approx(base["angles"][pair]["u_deg"], rel=1e-3)
    # ... and what it costs without the calibration
    nc0 = analyze(trajs, AnalysisConfig(scale_calibration="none")).to_json()
    nc = analyze(
        trajs, AnalysisConfig(scale_calibration="none", sensors={"scale_rel": 0.01})
    ).to_json()
    # xy near 89°: dθ = cosθ·sinθ·(ε_v − ε_u), u = √2·0.01·|cosθ sinθ| rad
    added = math.sqrt(nc["angles"]["xy"]["u_deg"] ** 2 - nc0["angles"]["xy"]["u_deg"] ** 2)
    # (to ±35 %: the fitted lines' own ~1 mrad scatter moves the lever cosθ·sinθ ≈ 17 mrad)
    c, s = math.cos(math.radians(89.0)), math.sin(math.radians(89.0))
    assert added == pytest.approx(math.degrees(math.sqrt(2) * 0.01 * c * s), rel=0.35)


def test_shortest_interval_of_a_skewed_sample() -> None:
    x = np.concatenate([np.zeros(95), np.full(5, 10.0)])
    assert shortest_interval(x, 0.95) == (0.0, 0.0)
    lo, hi = shortest_interval(np.random.default_rng(0).normal(size=200000), 0.95)
    assert hi - lo == pytest.approx(2 * 1.96, rel=0.01)


def test_sensor_linearity_adds_like_reading_noise_across_the_lines() -> None:
    trajs = _campaign(0.0, seed=2, angles=(90.0, 90.0, 90.0))
    cfg = AnalysisConfig(scale_calibration="none", sensors={"linearity_mm": 0.004})
    res = analyze(trajs, cfg).to_json()
    # noise-free lines: all of u is the linearity term, √(2·u_lin²/Σt²) per angle
    t = 0.3 * np.arange(25)
    expect = math.degrees(math.sqrt(2 * 0.004**2 / np.sum((t - t.mean()) ** 2)))
    for a in res["angles"].values():
        assert a["u_deg"] == pytest.approx(expect, rel=0.02)
    assert res["method"]["type_b"]["sensor_linearity_mm"] == 0.004
    assert (
        analyze(trajs, AnalysisConfig(scale_calibration="none")).to_json()["angles"]["xy"]["u_deg"]
        < 1e-4
    )
