"""The skew factor from a printed parallelogram: our own derivation
(orthod.machine.transform.skew_factor_from_lengths) against corners built
point by point, and the round trip through the export's square (the Klipper driver's
square_lengths, which the export uses)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.klipper.skew import square_lengths
from orthod.machine.transform import skew_factor_from_lengths, skew_transform
from sim_backends.wire.klipper.printer import skew_factor as emulator_skew_factor


def _parallelogram(angle_a_deg: float, ab: float, ad: float) -> tuple[float, float, float]:
    """(AC, BD, AD) measured on corners placed one by one: A at the origin, D on x,
    B at the angle A from AD, C = B + D."""
    a = np.zeros(2)
    d = np.array([ad, 0.0])
    th = math.radians(angle_a_deg)
    b = ab * np.array([math.cos(th), math.sin(th)])
    c = b + d
    return float(np.linalg.norm(c - a)), float(np.linalg.norm(d - b)), float(np.linalg.norm(d - a))


@pytest.mark.parametrize(
    ("angle", "ab", "ad"),
    [(90.0, 100.0, 100.0), (89.0, 100.0, 100.0), (91.5, 100.0, 100.0), (60.0, 80.0, 120.0)],
)
def test_the_factor_is_cot_a_of_corners_built_point_by_point(
    angle: float, ab: float, ad: float
) -> None:
    ac, bd, side = _parallelogram(angle, ab, ad)
    want = 1.0 / math.tan(math.radians(angle))
    assert skew_factor_from_lengths(ac, bd, side) == pytest.approx(want, abs=1e-12)
    # the Klipper emulator's own working (from coordinates) agrees
    assert emulator_skew_factor(ac, bd, side) == pytest.approx(want, abs=1e-12)


def test_a_square_printed_through_a_skewed_axis_pair() -> None:
    """A 100 mm square commanded on a machine whose Y axis leans by 0.3° (the
    firmware's model: a shear, Y moving tan(lean) in x per mm): the corners land
    where the axes take them; the factor the lengths give undoes it."""
    lean = math.radians(0.3)
    y_axis = np.array([math.tan(lean), 1.0])  # the machine's Y per mm, in the bed's frame
    corners = {
        k: v[0] * np.array([1.0, 0.0]) + v[1] * y_axis
        for k, v in {"A": (0, 0), "B": (0, 100), "C": (100, 100), "D": (100, 0)}.items()
    }
    ac = float(np.linalg.norm(corners["C"] - corners["A"]))
    bd = float(np.linalg.norm(corners["D"] - corners["B"]))
    ad = float(np.linalg.norm(corners["D"] - corners["A"]))
    f = skew_factor_from_lengths(ac, bd, ad)
    assert f == pytest.approx(math.tan(lean), abs=1e-12)  # cot(90° − lean)
    # the firmware's correction of the commanded point (0, 100) moves it back by the lean
    corrected = skew_transform({"xy": f, "xz": 0.0, "yz": 0.0}, np.array([0.0, 100.0, 0.0]))
    landed = corrected[0] * np.array([1.0, 0.0]) + corrected[1] * y_axis
    assert landed[0] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("factor", [0.0, 1e-4, -0.0123, 0.3])
def test_the_export_square_round_trips(factor: float) -> None:
    assert skew_factor_from_lengths(*square_lengths(factor, 100.0)) == pytest.approx(
        factor, abs=1e-12
    )


@pytest.mark.parametrize("lengths", [(100.0, 100.0, 0.0), (10.0, 10.0, 100.0), (300.0, 0.0, 100.0)])
def test_lengths_that_close_no_parallelogram_are_refused(
    lengths: tuple[float, float, float],
) -> None:
    with pytest.raises(ValueError, match="parallelogram"):
        skew_factor_from_lengths(*lengths)
