"""On a drifting bench with a 10 Hz module: two passes are unbiased and their U covers;
one pass carries the bias (drift rate × time per line) / travel."""

from __future__ import annotations

import math

import pytest

from orthod.study.monte_carlo import coverage_warnings, run_monte_carlo
from orthod.study.sensitivity import MonteCarloStudy, campaign_errors, summarize

RATES = {"a": 0.001, "b": 0.001, "c": -0.001}  # mm/min: 1 µm/min, xy's two add up
CAMPAIGNS = 2000  # coverage SE 0.47 %: 95 ± 1.5 % is a 3-SE band


def _study(passes: int) -> MonteCarloStudy:
    return MonteCarloStudy.model_validate(
        {
            "study": "monte-carlo",
            "campaigns": CAMPAIGNS,
            "seed": 5,
            "sim": {
                # straight guides: the truth is then the axes' own angle at any travel
                "stage": {"angles_deg": {"xy": 89.9, "xz": 90.1, "yz": 90.0}, "straightness_um": 0},
                "sensors": {
                    "model": "HG-C1030",
                    "noise_sd_mm": 0.01,
                    "sample_period_s": 0.1,
                    "drift_mm_per_min": RATES,
                },
            },
            "acquisition": {"settle_s": 0.2, "samples_per_point": 8, "passes": passes},
            "vary": {
                "sensor_tilt_deg": {"distribution": "uniform", "value": 5},
                "block_rotation_deg": {"distribution": "uniform", "value": 1},
            },
        }
    )


def test_two_passes_on_a_drifting_bench_are_unbiased_and_U_covers_95_percent() -> None:
    st = _study(2)
    errors = campaign_errors(st, st.analysis, CAMPAIGNS, seed=21)
    res = summarize(errors, ["x", "y", "z"])
    for pair, a in res.items():
        assert abs(a["bias_deg"]) < 0.005, (pair, a)
        assert abs(a["bias_deg"]) < 4 * a["bias_se_deg"] + 0.0015, (pair, a)
        assert a["rms_deg"] <= 1.1 * a["mean_u_deg"], (pair, a)
        assert 0.935 <= a["coverage"] <= 0.965, (pair, a["coverage"])
        assert 0 < a["mean_u_drift_deg"] < 0.05 * a["mean_u_deg"]  # symmetric passes
    # the drift rates themselves, estimated and covered by their own U
    est, u, tru = errors["drift_est"], errors["drift_u"], errors["drift_true"]
    z = (est - tru) / u
    assert abs(float(z.mean())) < 0.1
    assert 0.93 <= float((abs(z) <= 2).mean()) <= 0.97
    assert coverage_warnings(res, 2.0, CAMPAIGNS) == []


def test_one_pass_shows_the_drift_bias_predicted_and_the_study_warns() -> None:
    st = _study(1)
    doc = run_monte_carlo(st)
    # the same campaigns (same seed) without the drift: what the drift alone does
    still = st.sim.model_copy(
        update={"sensors": st.sim.sensors.model_copy(update={"drift_mm_per_min": 0.0})}
    )
    base = run_monte_carlo(st.model_copy(update={"sim": still}))
    line_min = doc["time_per_line_s"]["x"] / 60
    # 25 × (0.155 s move: 0.3 mm at 50 mm/s², a triangle; 0.2 s settle; 8 reads at 10 Hz)
    assert 26 < doc["time_per_line_s"]["x"] < 28
    travel = 0.3 * 24
    for pair, (s1, s2) in {"xy": ("a", "b"), "xz": ("a", "c"), "yz": ("b", "c")}.items():
        a = doc["angles"][pair]
        # x reads along u, y along v: drift in v tilts x towards +V, in u y towards +U
        simple = -math.degrees((RATES[s1] + RATES[s2]) * line_min / travel)
        assert a["bias_deg"] - base["angles"][pair]["bias_deg"] == pytest.approx(
            simple, abs=0.0004
        ), pair
        assert a["predicted_drift_bias_deg"] == pytest.approx(simple, abs=0.0004), pair
    xy = doc["angles"]["xy"]
    assert xy["bias_deg"] < -0.0055  # ≈ 2 µm/min × 0.40 min / 7.2 mm = 0.0064°
    assert "drift" not in doc


def test_the_study_warns_where_U_covers_less_than_it_claims(workdir, cli) -> None:
    """48 µm of travel for 10 µm sensors: the lines' directions are no longer
    near-normal and ±U covers far less than 95 % (issue 14's finding)."""
    (workdir / "short.yaml").write_text(
        "study: monte-carlo\ncampaigns: 400\nseed: 2\n"
        "sim: {stage: {straightness_um: 0}, sensors: {model: HG-C1030, noise_sd_mm: 0.01}}\n"
        "acquisition: {samples_per_point: 1}\n"
        "trajectories:\n"
        "  - {name: x, direction: x, step_mm: 0.002, points: 25}\n"
        "  - {name: y, direction: y, step_mm: 0.002, points: 25}\n"
    )
    code, _, err = cli("simulate", "short.yaml")
    assert code == 0, err
    assert "warning: pair xy: ±U (k = 2) covers the true angle in" in err
    assert "below its 95.4% target" in err
