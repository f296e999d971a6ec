"""Encoder-referenced scale calibration (docs/reference.md §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orthod.config import AnalysisConfig
from orthod.errors import EstimationError
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.calibration import fit_scale_calibration
from sim_backends.bench import axes_from_angles, rotation_matrix

K_TRUE = np.array([1.0 / math.cos(math.radians(8.0)), 0.997, 1.0 / math.cos(math.radians(3.0))])


def _campaign(directions, k=K_TRUE, noise=0.0, seed=0, angles=(89.4, 90.3, 88.8)):
    rng = np.random.default_rng(seed)
    faces = rotation_matrix((1.5, -2.0, 0.7))  # face normals (columns): orthonormal
    axes = axes_from_angles(*angles)
    trajs = []
    for j, d in enumerate(directions):
        d = np.asarray(d, float) / np.linalg.norm(d)
        idx = np.arange(25)
        cmd = np.array([10.0, 10.0, 10.0]) + np.outer(0.3 * idx, d)
        enc = np.round(cmd / 1e-4) * 1e-4
        s = k * ((cmd - 10.0) @ axes.T @ faces) + rng.normal(0, noise, (25, 3))
        trajs.append(TrajectorySamples(name="xyz"[j], index=idx, cmd=cmd, enc=enc, s=s))
    return trajs, axes


def test_planted_scale_factors_are_recovered_from_axis_trajectories() -> None:
    trajs, _ = _campaign(np.eye(3))
    cal = fit_scale_calibration(
        [t.s for t in trajs], [t.enc for t in trajs], [np.ones(25, bool)] * 3
    )
    np.testing.assert_allclose(cal.factors, K_TRUE, rtol=1e-6)
    tilt = cal.tilt_deg()
    assert tilt["u"] == pytest.approx(8.0, abs=1e-3)
    assert tilt["w"] == pytest.approx(3.0, abs=1e-3)
    assert "v" not in tilt  # k < 1 is a gain error, not a tilt


def test_planted_scale_factors_are_recovered_from_virtual_trajectories() -> None:
    dirs = [[1.0, 0.1, 0.05], [0.08, 1.0, -0.1], [0.1, -0.05, 1.0]]
    trajs, axes = _campaign(dirs)
    res = analyze(trajs, AnalysisConfig(scale_calibration="encoder")).to_json()
    got = res["calibration"]["scale_factors"]
    np.testing.assert_allclose([got["u"], got["v"], got["w"]], K_TRUE, rtol=1e-6)
    # the angles of the virtual lines are then true to encoder rounding
    true_dirs = [axes @ np.array(d) / np.linalg.norm(axes @ np.array(d)) for d in dirs]
    true_xy = math.degrees(math.acos(true_dirs[0] @ true_dirs[1]))
    assert res["angles"]["xy"]["angle_deg"] == pytest.approx(true_xy, abs=1e-5)


def test_calibration_removes_the_cosine_error_of_tilted_sensors() -> None:
    trajs, _ = _campaign(np.eye(3))
    plain = analyze(trajs, AnalysisConfig(scale_calibration="none")).to_json()
    cal = analyze(trajs).to_json()  # auto: encoders present
    assert cal["method"]["scale_calibration"] == "encoder"
    for pair, truth in zip(("xy", "xz", "yz"), (89.4, 90.3, 88.8), strict=True):
        assert abs(cal["angles"][pair]["angle_deg"] - truth) < 1e-5
    assert (
        max(
            abs(plain["angles"][p]["angle_deg"] - t)
            for p, t in zip(("xy", "xz", "yz"), (89.4, 90.3, 88.8), strict=True)
        )
        > 0.01
    )


def test_encoder_mode_without_encoders_is_a_clear_error() -> None:
    trajs, _ = _campaign(np.eye(3))
    no_enc = [TrajectorySamples(t.name, t.index, t.cmd, None, t.s) for t in trajs]
    with pytest.raises(EstimationError, match="scale_calibration: encoder needs encoder"):
        analyze(no_enc, AnalysisConfig(scale_calibration="encoder")).to_json()
    res = analyze(no_enc).to_json()  # auto: quietly off
    assert res["method"]["scale_calibration"] == "none"
    assert "calibration" not in res


def test_two_trajectories_cannot_calibrate_three_sensors() -> None:
    trajs, _ = _campaign(np.eye(3))
    with pytest.raises(EstimationError, match="three independent stage directions"):
        analyze(trajs[:2], AnalysisConfig(scale_calibration="encoder")).to_json()
    assert analyze(trajs[:2]).to_json()["method"]["scale_calibration"] == "none"


def test_calibration_uses_only_the_points_the_rejection_kept() -> None:
    trajs, _ = _campaign(np.eye(3), noise=0.002, seed=3)
    s = trajs[0].s.copy()
    s[5] += np.array([0.0, 0.2, 0.0])  # a gross error across the x line
    trajs[0] = TrajectorySamples("x", trajs[0].index, trajs[0].cmd, trajs[0].enc, s)
    res = analyze(trajs).to_json()
    assert 5 in res["lines"]["x"]["rejected"]
    got = res["calibration"]["scale_factors"]
    np.testing.assert_allclose([got["u"], got["v"], got["w"]], K_TRUE, rtol=2e-3)


def test_two_trajectories_with_jittery_encoders_skip_the_calibration() -> None:
    # closed-loop positioning leaves ~µm encoder jitter across each line: the
    # encoder positions then span 3-D, the commanded trajectories do not
    rng = np.random.default_rng(3)
    trajs = []
    for j, name in enumerate("xy"):
        idx = np.arange(25)
        cmd = np.full((25, 3), 20.0)
        cmd[:, j] += 0.3 * idx
        enc = np.round((cmd + rng.normal(0, 0.0005, cmd.shape)) / 1e-4) * 1e-4
        s = (enc - 20.0) * 1.001 + rng.normal(0, 0.002, cmd.shape)
        trajs.append(TrajectorySamples(name=name, index=idx, cmd=cmd, enc=enc, s=s))
    res = analyze(trajs).to_json()
    assert res["method"]["scale_calibration"] == "none"
    assert "span 2" in res["method"]["scale_calibration_note"]
    assert abs(res["angles"]["xy"]["angle_deg"] - 90.0) < 4 * res["angles"]["xy"]["u_deg"]
    with pytest.raises(EstimationError, match="three independent stage directions"):
        analyze(trajs, AnalysisConfig(scale_calibration="encoder")).to_json()
