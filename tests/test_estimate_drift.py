"""Drift and reversal estimated jointly with the lines, on synthetic two-pass data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orthod.config import AnalysisConfig
from orthod.errors import EstimationError
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.batch import analyze_batch
from orthod.estimate.drift import fit_drift
from sim_backends.bench import axes_from_angles

ANGLES = (89.9, 90.1, 89.95)
POINT_S = 1.06  # one point: a 0.3 mm move, 0.2 s settle, 8 reads 0.1 s apart


def _campaign(
    rng: np.random.Generator,
    *,
    drift_mm_min=(0.0, 0.0, 0.0),
    reversal_mm=(0.0, 0.0, 0.0),
    noise=0.002,
    passes=2,
    points=25,
    step=0.3,
) -> list[TrajectorySamples]:
    """Three axis lines out (and back) on a stage at ANGLES, times as a bench takes them.

    The readings drift linearly with time; on the way back each line's points
    stand ``reversal_mm[j]`` further along that line's axis.
    """
    axes = axes_from_angles(*ANGLES)
    k = np.array([1.004, 1.0, 1.008])
    rate = np.asarray(drift_mm_min, float)
    out, clock = [], 5.0
    for j, name in enumerate("xyz"):
        idx = np.arange(points)
        order = np.concatenate([idx, idx[::-1]]) if passes == 2 else idx
        pas = np.concatenate([np.zeros(points), np.ones(points)]) if passes == 2 else None
        cmd = np.full((len(order), 3), 25.0)
        cmd[:, j] += step * order
        times = clock + POINT_S * np.arange(1, len(order) + 1)
        clock = times[-1] + 3.0
        disp = (cmd - 25.0) @ axes.T
        if pas is not None:
            disp = disp + np.outer(pas, axes[:, j] * reversal_mm[j])
        s = k * disp + np.outer(times / 60, rate) + rng.normal(0, noise, disp.shape)
        out.append(
            TrajectorySamples(
                name=name,
                index=order,
                cmd=cmd,
                enc=cmd.copy(),
                s=s,
                time_s=times,
                pass_=None if pas is None else pas.astype(int),
            )
        )
    return out


def test_drift_rates_are_recovered_within_their_uncertainty() -> None:
    rate = (0.004, -0.003, 0.002)  # mm/min
    res = analyze(_campaign(np.random.default_rng(3), drift_mm_min=rate)).to_json()
    assert res["method"]["drift"] == {
        "mode": "auto",
        "passes": 2,
        "estimated": True,
        "reversals_removed": True,
    }
    for name, truth in zip("abc", rate, strict=True):
        d = res["drift"][name]
        assert 0 < d["u_mm_per_min"] < 0.002  # 2 µm noise, 25 points × 7.2 mm, 3 lines
        assert abs(d["rate_mm_per_min"] - truth) < 3 * d["u_mm_per_min"], (name, d)
    truth = dict(zip(("xy", "xz", "yz"), ANGLES, strict=True))
    for pair, a in res["angles"].items():
        assert abs(a["angle_deg"] - truth[pair]) < 3 * a["u_deg"]
        assert 0 <= a["u_drift_deg"] < a["u_deg"]


def test_drift_uncertainty_is_calibrated_over_many_trials() -> None:
    """z = (δ̂ − δ)/u over 4000 synthetic runs is standard normal."""
    rng = np.random.default_rng(7)
    base = _campaign(rng, noise=0.0, drift_mm_min=(0.001, -0.001, 0.001))
    b = 4000
    pts = [t.s[None] + rng.normal(0, 0.003, (b, *t.s.shape)) for t in base]
    fit = fit_drift(
        pts,
        [t.travel() for t in base],
        [t.time_s / 60 for t in base],
        [t.passes for t in base],
    )
    z = (fit.rate - np.array([0.001, -0.001, 0.001])) / fit.rate_u()
    assert np.all(np.abs(z.mean(axis=0)) < 0.06)
    assert np.all(np.abs(z.std(axis=0) - 1) < 0.04)
    assert np.all(np.abs(np.mean(np.abs(z) <= 2, axis=0) - 0.954) < 0.012)


def test_reversal_is_reported_along_each_line_after_drift_removal() -> None:
    rev = (0.004, -0.002, 0.0)
    res = analyze(
        _campaign(np.random.default_rng(5), drift_mm_min=(0.002, 0.002, -0.002), reversal_mm=rev)
    ).to_json()
    for name, truth in zip("xyz", rev, strict=True):
        line = res["lines"][name]
        assert line["points"] == 50 and line["passes"] == 2
        assert 0 < line["reversal_u_mm"] < 0.001
        assert abs(line["reversal_mm"] - truth) < 3 * line["reversal_u_mm"], (name, line)
        assert len(line["reversal_vector_mm"]) == 3


def test_a_reversal_left_out_of_the_model_would_pass_for_drift() -> None:
    """Why the reversal is a parameter: the return pass is later in time."""
    trajs = _campaign(np.random.default_rng(9), reversal_mm=(0.01, 0.01, 0.01), noise=0.0005)
    res = analyze(trajs).to_json()
    for name in "abc":
        d = res["drift"][name]
        assert abs(d["rate_mm_per_min"]) < 3 * d["u_mm_per_min"]  # no drift found
    # a model with one offset per line (no reversal) reads the offset as a rate
    times = [t.time_s / 60 for t in trajs]
    fit = fit_drift(
        [t.s[None] for t in trajs],
        [t.travel() for t in trajs],
        times,
        [np.zeros(len(t.index)) for t in trajs],
    )
    assert np.max(np.abs(fit.rate)) > 0.005


def test_two_passes_cancel_a_drift_a_single_pass_turns_into_angle_bias() -> None:
    rate = np.array([0.001, 0.001, -0.001])
    rng = np.random.default_rng(1)
    one = analyze(_campaign(rng, drift_mm_min=rate, noise=0.0, passes=1)).to_json()
    two = analyze(_campaign(rng, drift_mm_min=rate, noise=0.0, passes=2)).to_json()
    assert "drift" not in one and one["method"]["drift"]["estimated"] is False
    # x line along U picks up rate_b·(time per mm) in V, y rate_a in U: xy closes by their sum
    per_mm = POINT_S / 60 / 0.3  # min per mm of travel
    predicted = {
        "xy": -(rate[0] + rate[1]) * per_mm,
        "xz": -(rate[0] + rate[2]) * per_mm,
        "yz": -(rate[1] + rate[2]) * per_mm,
    }
    truth = dict(zip(("xy", "xz", "yz"), ANGLES, strict=True))
    for pair, bias in predicted.items():
        got = math.radians(one["angles"][pair]["angle_deg"] - truth[pair])
        assert got == pytest.approx(bias, rel=0.03, abs=1e-6), pair
        assert abs(two["angles"][pair]["angle_deg"] - truth[pair]) < 1e-6


def test_single_pass_runs_are_analysed_as_before_and_estimate_says_why_not() -> None:
    trajs = _campaign(np.random.default_rng(2), passes=1)
    plain = analyze(trajs).to_json()
    without_times = analyze(
        [TrajectorySamples(t.name, t.index, t.cmd, t.enc, t.s) for t in trajs]
    ).to_json()
    assert plain["angles"] == without_times["angles"]
    assert "drift" not in plain and "reversal_mm" not in plain["lines"]["x"]
    with pytest.raises(EstimationError, match=r"one pass.*passes: 2"):
        analyze(trajs, AnalysisConfig(drift="estimate")).to_json()


def test_drift_none_on_two_passes_removes_reversals_only() -> None:
    trajs = _campaign(
        np.random.default_rng(4), drift_mm_min=(0.002, 0, 0), reversal_mm=(0.003, 0, 0)
    )
    res = analyze(trajs, AnalysisConfig(drift="none")).to_json()
    assert "drift" not in res
    assert res["method"]["drift"]["estimated"] is False
    assert "reversal_mm" in res["lines"]["x"]
    assert "u_drift_deg" not in res["angles"]["xy"]


def test_batch_estimator_matches_the_single_run_one_with_two_passes() -> None:
    rng = np.random.default_rng(12)
    trials = [
        _campaign(rng, drift_mm_min=(0.002, -0.001, 0.003), reversal_mm=(0.002, 0.001, 0.0))
        for _ in range(20)
    ]
    # a gross error in a return pass of some trials
    for tr in trials[::3]:
        tr[1].s[40, 0] += 0.05
    scalar = np.array(
        [[a["angle_deg"] for a in analyze(t).to_json()["angles"].values()] for t in trials]
    )
    first = trials[0]
    batch = analyze_batch(
        [np.stack([t[j].s for t in trials]) for j in range(3)],
        [np.stack([t[j].travel() for t in trials]) for j in range(3)],
        [np.stack([t[j].enc for t in trials]) for j in range(3)],
        calibrate=True,
        times_min=[t.time_s / 60 for t in first],
        passes=[t.passes for t in first],
        drift=True,
    )
    assert np.degrees(batch.angles_rad) == pytest.approx(scalar, abs=1e-9)
    assert batch.drift is not None and batch.drift.rate.shape == (20, 3)
