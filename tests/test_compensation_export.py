"""``orthod export``: each controller's numbers, applied with that controller's own
transform (written here from its documentation), reach C·r within the printed
residual over the run's travel.

Sources of the firmware transforms below:
- Klipper, docs/Skew_Correction.md (AC, BD, AD of the printed square ABCD,
  corner A at the plane's origin) and docs/reference.md §9 for its transform
  x' = x − y·xy − z·(xz − xy·yz), y' = y − z·yz. The factor is cot of the angle
  at A of the parallelogram: AB from the parallelogram law
  AC² + BD² = 2(AB² + AD²), the angle from the law of cosines in triangle ABC.
- Marlin, M852 documentation (I: XY, J: XZ, K: YZ factors) and planner.h's skew():
  the same transform as Klipper.
- RepRapFirmware, GCodes documentation of M556 ("S: length of the measured
  triangle's sides; X: error between X and Y, Y: between Y and Z, Z: between X
  and Z; positive: the angle between the pair is obtuse", reported back as
  tangents "XY: X/S, YZ: Y/S, ZX: Z/S") and Move::AxisTransform (user →
  machine: x += tanXY·y + tanXZ·z; y += tanYZ·z).
"""

from __future__ import annotations

import json
import math
import re
from itertools import product

import compensation_helpers
import numpy as np
import pytest
from compensation_helpers import axes_for, make_run

demo_dir = compensation_helpers.demo_dir
demo_run = compensation_helpers.demo_run
ANGLES = {"xy": 89.85, "xz": 90.12, "yz": 89.93}


def klipper_factor(ac: float, bd: float, ad: float) -> float:
    ab = math.sqrt((ac * ac + bd * bd) / 2 - ad * ad)
    cos_b = (ab * ab + ad * ad - ac * ac) / (2 * ab * ad)  # triangle ABC, BC = AD
    angle_a = math.pi - math.acos(cos_b)
    return 1 / math.tan(angle_a)


def klipper_marlin(f: dict[str, float], r: np.ndarray) -> np.ndarray:
    x, y, z = r
    return np.array([x - y * f["xy"] - z * (f["xz"] - f["xy"] * f["yz"]), y - z * f["yz"], z])


def rrf_machine(s: float, dx: float, dy: float, dz: float, r: np.ndarray) -> np.ndarray:
    tan_xy, tan_yz, tan_xz = dx / s, dy / s, dz / s
    x, y, z = r
    return np.array([x + tan_xy * y + tan_xz * z, y + tan_yz * z, z])


def travel_points(lo: float = 0.0, hi: float = 50.0) -> list[np.ndarray]:
    """Corners and an interior grid of the travel box (mm)."""
    grid = np.linspace(lo, hi, 6)
    return [np.array(p) for p in product(grid, grid, grid)]


def printed_residual_um(text: str) -> float:
    m = re.search(r"residual: ([0-9.]+) µm", text)
    assert m, text
    return float(m.group(1))


@pytest.fixture
def known_run(tmp_path):
    return make_run(tmp_path, ANGLES)


def c_of(run) -> np.ndarray:
    return np.array(json.loads((run / "results.json").read_text())["compensation"]["matrix"])


def largest_error_um(transform, c: np.ndarray) -> float:
    return max(float(np.linalg.norm(transform(r) - c @ r)) for r in travel_points()) * 1000


def test_klipper_lines_round_trip_and_reach_c_r_within_the_residual(known_run, cli):
    code, out, err = cli("export", str(known_run), "--format", "klipper", "--square-mm", "100")
    assert code == 0, err
    set_skew = next(line for line in out.splitlines() if line.startswith("SET_SKEW "))
    lengths = {
        k.lower(): tuple(float(v) for v in val.split(","))
        for k, val in (w.split("=") for w in set_skew.split()[1:])
    }
    assert set(lengths) == {"xy", "xz", "yz"}
    assert all(ad == 100.0 for _, _, ad in lengths.values())
    m = axes_for(ANGLES)
    want = {"xy": m[0, 1] / m[1, 1], "xz": m[0, 2] / m[2, 2], "yz": m[1, 2] / m[2, 2]}
    factors = {p: klipper_factor(*lengths[p]) for p in lengths}
    for p in want:
        assert factors[p] == pytest.approx(want[p], abs=2e-8), p
    assert "[skew_correction]" in out.splitlines()
    assert any(line.startswith("SKEW_PROFILE SAVE=") for line in out.splitlines())
    worst = largest_error_um(lambda r: klipper_marlin(factors, r), c_of(known_run))
    residual = printed_residual_um(out)
    assert worst <= residual + 0.0006
    # C's diagonal is what the firmware cannot do: 1/sin of the angles, second order
    assert 0.05 < residual < 1.0


def test_marlin_m852_reaches_c_r_within_the_residual(known_run, cli):
    code, out, _ = cli("export", str(known_run), "--format", "marlin")
    assert code == 0
    m852 = next(line for line in out.splitlines() if line.startswith("M852 "))
    words = dict((w[0], float(w[1:])) for w in m852.split()[1:])
    factors = {"xy": words["I"], "xz": words["J"], "yz": words["K"]}
    assert "M500" in out.splitlines()
    assert "SKEW_CORRECTION_FOR_Z" in out
    worst = largest_error_um(lambda r: klipper_marlin(factors, r), c_of(known_run))
    assert worst <= printed_residual_um(out) + 0.0006


def test_rrf_m556_in_its_own_sign_convention_reaches_c_r(known_run, cli):
    code, out, _ = cli("export", str(known_run), "--format", "rrf", "--square-mm", "100")
    assert code == 0
    m556 = next(line for line in out.splitlines() if line.startswith("M556 "))
    w = dict((t[0], float(t[1:])) for t in m556.split()[1:])
    assert w["S"] == 100
    # RRF: positive = obtuse. xy 89.85 is acute, xz 90.12 obtuse, yz 89.93 acute
    assert w["X"] < 0 and w["Z"] > 0 and w["Y"] < 0
    assert w["X"] == pytest.approx(100 * math.tan(math.radians(ANGLES["xy"] - 90)), rel=1e-3)
    worst = largest_error_um(
        lambda r: rrf_machine(w["S"], w["X"], w["Y"], w["Z"], r), c_of(known_run)
    )
    assert worst <= printed_residual_um(out) + 0.0006


def test_matrix_export_is_c_and_m(known_run, cli):
    code, out, _ = cli("export", str(known_run), "--format", "matrix")
    assert code == 0
    doc = json.loads(out)
    c, m = np.array(doc["C"]), np.array(doc["M"])
    assert np.allclose(m @ c, np.eye(3), atol=1e-12)
    assert np.allclose(c, c_of(known_run), atol=0)
    assert doc["residual_um"] == 0.0


def test_factor_uncertainty_follows_from_the_angle_uncertainty(known_run, cli):
    """xy = cot θxy, so U(xy) = U(θxy)/sin²θxy (θ in rad)."""
    _, out, _ = cli("export", str(known_run), "--format", "matrix")
    doc = json.loads(out)
    theta = math.radians(ANGLES["xy"])
    assert doc["factors_U"]["xy"] == pytest.approx(
        math.radians(0.004) / math.sin(theta) ** 2, rel=1e-4
    )
    assert doc["factors_U"]["xy"] == pytest.approx(2 * doc["factors_u"]["xy"], rel=1e-9)
    _, out, _ = cli("export", str(known_run), "--format", "klipper")
    assert re.search(r"xy = \+0\.00261\d+ ± 0\.0000698", out), out


def test_the_demo_run_exports_with_uncertainties(tmp_path, cli, demo_run):
    for fmt in ("klipper", "marlin", "rrf"):
        code, out, err = cli("export", str(demo_run), "--format", fmt)
        assert code == 0, err
        assert out.count("(U, k = 2)") >= 3, out
        if fmt == "marlin":
            # the printed residual counts Marlin's uncorrected MIN_POS + 1 band;
            # outside it the transform is as good as Klipper's
            m = re.search(r"\(([0-9.]+) µm outside it\)", out)
            assert m, out
            assert float(m.group(1)) < 1.0
            assert printed_residual_um(out) > 10.0
        else:
            assert printed_residual_um(out) < 1.0


@pytest.mark.parametrize(
    "breakage, needle",
    [
        ("missing", "results.json"),
        ("not json", "not a readable results document"),
        ("no compensation", "has no compensation"),
        ("not triangular", "upper triangular"),
    ],
)
def test_a_bad_run_directory_is_exit_2_naming_the_file(tmp_path, cli, breakage, needle):
    run = make_run(tmp_path, ANGLES)
    path = run / "results.json"
    if breakage == "missing":
        path.unlink()
    elif breakage == "not json":
        path.write_text("{ torn")
    else:
        doc = json.loads(path.read_text())
        if breakage == "no compensation":
            doc["compensation"] = {"axes": None, "matrix": None, "reason": "2 lines"}
        else:
            doc["compensation"]["axes"][1][0] = 0.1
        path.write_text(json.dumps(doc))
    code, _, err = cli("export", str(run), "--format", "klipper")
    assert code == 2
    assert str(path) in err and needle in err and "Traceback" not in err


def test_an_unknown_format_is_exit_2(known_run, cli):
    code, _, err = cli("export", str(known_run), "--format", "linuxcnc")
    assert code == 2 and "--format" in err
