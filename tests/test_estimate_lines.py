"""Line fits, rejection, angles and compensation on data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orthod.config import AnalysisConfig
from orthod.errors import EstimationError
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.angles import included_angle_deg
from orthod.estimate.correction_matrix import compensation_from_axes
from orthod.estimate.lines import fit_with_rejection
from sim_backends.bench import axes_from_angles, rotation_matrix


def _samples(
    axes: np.ndarray,
    offset: np.ndarray,
    step: float = 0.3,
    n: int = 25,
    noise: float = 0.0,
    seed: int = 0,
) -> list[TrajectorySamples]:
    rng = np.random.default_rng(seed)
    out = []
    for j, name in enumerate("xyz"):
        idx = np.arange(n)
        cmd = np.zeros((n, 3))
        cmd[:, j] = step * idx
        s = offset + cmd @ axes.T + rng.normal(0, noise, (n, 3))
        out.append(TrajectorySamples(name=name, index=idx, cmd=cmd, enc=None, s=s))
    return out


def test_noise_free_lines_far_from_origin_recover_angles_to_1e_9_deg() -> None:
    truth = {"xy": 88.7, "xz": 91.3, "yz": 84.2}
    axes = rotation_matrix((17.0, -31.0, 52.0)) @ axes_from_angles(
        truth["xy"], truth["xz"], truth["yz"]
    )
    res = analyze(_samples(axes, np.array([1000.0, -1000.0, 1000.0]))).to_json()
    for pair, angle in truth.items():
        assert abs(res["angles"][pair]["angle_deg"] - angle) < 1e-9
        assert res["angles"][pair]["deviation_deg"] == pytest.approx(angle - 90.0, abs=1e-9)


def test_included_angle_is_oriented_and_robust_near_0_and_180() -> None:
    a = np.array([1.0, 0.0, 0.0])
    tiny = 1e-9
    b = np.array([math.cos(tiny), math.sin(tiny), 0.0])
    assert included_angle_deg(a, b) == pytest.approx(math.degrees(tiny), rel=1e-9)
    assert included_angle_deg(a, -b) == pytest.approx(180 - math.degrees(tiny), abs=1e-12)


def test_two_planted_outliers_are_rejected_and_at_most_one_good_point() -> None:
    rng = np.random.default_rng(7)
    worst_good = 0
    for trial in range(50):
        t = 0.3 * np.arange(25)
        d = np.array([0.3, 0.9, -0.2])
        d /= np.linalg.norm(d)
        pts = 5.0 + np.outer(t, d) + rng.normal(0, 0.01, (25, 3))
        bad = rng.choice(25, size=2, replace=False)
        for i in bad:
            perp = np.cross(d, rng.normal(size=3))
            pts[i] += 0.1 * perp / np.linalg.norm(perp)
        fit = fit_with_rejection(pts, t)
        assert set(bad.tolist()) <= set(fit.rejected), trial
        worst_good = max(worst_good, len(set(fit.rejected) - set(bad.tolist())))
    assert worst_good <= 1


def test_paper_rule_drops_good_points_at_its_own_noise_level() -> None:
    # 0.02 mm fixed against 10 µm noise per sensor: the paper's rule cuts into good data
    dropped = 0
    for seed in range(20):
        res = analyze(
            _samples(np.eye(3), np.zeros(3), noise=0.01, seed=seed), AnalysisConfig(method="paper")
        ).to_json()
        dropped += sum(len(ln["rejected"]) for ln in res["lines"].values())
    assert dropped > 20
    assert res["method"]["scale_calibration"] == "none"


def test_compensation_inverts_the_axes_and_maps_each_axis_to_a_unit_step() -> None:
    axes = rotation_matrix((3.0, -2.0, 5.0)) @ axes_from_angles(89.2, 90.7, 88.9)
    comp = compensation_from_axes(axes)
    assert np.max(np.abs(comp.axes @ comp.matrix - np.eye(3))) < 1e-12
    assert np.max(np.abs(comp.matrix @ comp.axes - np.eye(3))) < 1e-12
    # O-XGH as seen from the measurement frame: each stage axis, expressed in
    # O-XGH and sent through C, is one unit step of that axis alone
    for j in range(3):
        in_xgh = comp.frame.T @ axes[:, j]
        np.testing.assert_allclose(comp.command_for(in_xgh), np.eye(3)[j], atol=1e-12)
    assert np.all(np.diag(comp.axes) > 0)
    assert (
        abs(comp.axes[1, 0]) < 1e-15
        and abs(comp.axes[2, 0]) < 1e-15
        and abs(comp.axes[2, 1]) < 1e-15
    )


def test_analyze_compensation_matches_the_true_axes() -> None:
    axes = rotation_matrix((2.0, 1.0, -3.0)) @ axes_from_angles(89.5, 90.2, 90.4)
    res = analyze(_samples(axes, np.array([3.0, 4.0, 5.0]))).to_json()
    m = np.array(res["compensation"]["axes"])
    expected = compensation_from_axes(axes).axes
    np.testing.assert_allclose(m, expected, atol=1e-12)
    np.testing.assert_allclose(m @ np.array(res["compensation"]["matrix"]), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("tilt_deg", [1e-6, 0.01, 0.3])
def test_nearly_coplanar_axes_get_no_compensation(tilt_deg: float) -> None:
    """Z within a fraction of a degree of the XY plane: no exact zero on the
    diagonal, but no usable C either — refused, not a huge matrix."""
    t = np.radians(tilt_deg)
    axes = np.column_stack([[1.0, 0, 0], [0, 1.0, 0], [np.cos(t), 0.0, np.sin(t)]])
    with pytest.raises(EstimationError, match="nearly coplanar"):
        compensation_from_axes(axes)


def test_a_stage_a_few_degrees_out_of_square_still_gets_its_compensation() -> None:
    t = np.radians(80.0)
    axes = np.column_stack([[1.0, 0, 0], [np.cos(t), np.sin(t), 0], [0.1, 0.1, 0.99]])
    comp = compensation_from_axes(axes / np.linalg.norm(axes, axis=0))
    assert np.allclose(comp.axes @ comp.matrix, np.eye(3))
