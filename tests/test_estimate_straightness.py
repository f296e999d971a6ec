"""Residuals (σ, η) and straightness against LSQ and minimum-zone lines."""

from __future__ import annotations

import numpy as np
import pytest

from orthod.estimate.straightness import min_zone_width, reference_axes, straightness


def test_eta_reference_for_an_x_line_is_v_then_w() -> None:
    e1, e2 = reference_axes(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(e1, [0, 1, 0])
    np.testing.assert_allclose(e2, [0, 0, 1])
    pts = np.array([[0, 0.0, 0.0], [1, 0.01, 0.0], [2, 0.0, 0.02], [3, -0.03, 0.0], [4, 0.0, 0.0]])
    st = straightness(pts, np.zeros(3), np.array([1.0, 0, 0]))
    np.testing.assert_allclose(st.sigma_mm, [0, 0.01, 0.02, 0.03, 0], atol=1e-15)
    assert st.eta_deg[1] == pytest.approx(0.0)
    assert st.eta_deg[2] == pytest.approx(90.0)
    assert st.eta_deg[3] == pytest.approx(180.0)


def test_a_bow_has_lsq_and_min_zone_of_the_sagitta() -> None:
    # a circular bow of sagitta 5 µm over 7.2 mm, in the (d, e1) plane of an X line
    t = np.linspace(-3.6, 3.6, 25)
    sag = 0.005
    y = sag * (1 - (t / 3.6) ** 2)
    pts = np.column_stack([t, y - y.mean(), np.zeros_like(t)])
    st = straightness(pts, np.zeros(3), np.array([1.0, 0, 0]))
    # TLS line of a symmetric bow is parallel to the chord: both bands equal the sagitta
    assert st.plane1.lsq_mm == pytest.approx(sag, rel=1e-9)
    assert st.plane1.min_zone_mm == pytest.approx(sag, rel=1e-6)
    assert st.plane2.lsq_mm == 0.0


def test_min_zone_beats_lsq_for_a_tilted_step_and_never_exceeds_it() -> None:
    # a ramp with one side raised: the min-zone line follows the ramp better
    t = np.linspace(0, 10, 21)
    y = np.where(t < 5, 0.0, 0.004) + 0.0003 * t
    y = y - np.polyfit(t, y, 1)[0] * t
    assert min_zone_width(t, y) < np.ptp(y)
    rng = np.random.default_rng(1)
    for _ in range(200):
        pts = np.column_stack(
            [np.linspace(0, 7, 25), rng.normal(0, 0.01, 25), rng.normal(0, 0.01, 25)]
        )
        c = pts.mean(0)
        _, _, vt = np.linalg.svd(pts - c)
        st = straightness(pts, c, vt[0])
        assert st.plane1.min_zone_mm <= st.plane1.lsq_mm
        assert st.plane2.min_zone_mm <= st.plane2.lsq_mm
        assert st.min_zone_mm <= st.lsq_mm


def test_min_zone_of_points_on_two_parallel_lines_is_their_distance() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0, 0.5, 1.5, 2.5])
    y = 0.1 * t + np.array([0, 0, 0, 0, 0.02, 0.02, 0.02])
    assert min_zone_width(t, y) == pytest.approx(0.02 / np.sqrt(1 + 0.01), rel=1e-12)


def test_results_carry_residuals_and_straightness_per_line() -> None:
    from orthod.estimate.analysis import TrajectorySamples, analyze

    trajs = []
    for j, name in enumerate("xyz"):
        idx = np.arange(25)
        cmd = np.zeros((25, 3))
        cmd[:, j] = 0.3 * idx
        s = cmd.copy()
        # a 4 µm bow across each line
        k = (j + 1) % 3
        s[:, k] += 0.004 * (1 - ((idx - 12) / 12.0) ** 2)
        trajs.append(TrajectorySamples(name=name, index=idx + 1, cmd=cmd, enc=None, s=s))
    res = analyze(trajs).to_json()
    ln = res["lines"]["x"]
    assert ln["straightness_mm"]["lsq"] == pytest.approx(0.004, rel=1e-3)
    assert ln["straightness_mm"]["min_zone"] <= ln["straightness_mm"]["lsq"]
    assert len(ln["residuals"]["sigma_mm"]) == 25
    assert ln["residuals"]["index"][0] == 1
    assert all(0 <= e < 360 for e in ln["residuals"]["eta_deg"])


def test_min_zone_of_points_in_line_or_repeated_is_zero() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0, 1.0, 2.0])
    assert min_zone_width(t, 0.25 * t - 1.0) == 0.0  # one line: no 2-D hull
    assert min_zone_width(np.array([1.0, 1.0, 2.0]), np.array([0.5, 0.5, 0.5])) == 0.0


def test_min_zone_of_a_rectangle_of_points_is_its_short_side() -> None:
    # a 10 x 0.004 grid, every corner and edge point present: the band is the short side
    t, y = np.meshgrid(np.linspace(0.0, 10.0, 11), np.linspace(0.0, 0.004, 5))
    assert min_zone_width(t.ravel(), y.ravel()) == pytest.approx(0.004, rel=1e-9)
