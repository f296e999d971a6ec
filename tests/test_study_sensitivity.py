"""The paper's sensitivity study (Section 4.2) reproduces its Tables 2 and 3."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from orthod.study.sensitivity import load_study, run_study

ROOT = Path(__file__).resolve().parents[1]
TABLES = ROOT / "configs" / "study-paper-tables.yaml"

# Printed δ (α, β, γ = xy, xz, yz) and fitted direction angles (l_u2, l_v2, l_w2),
# as strings so that the printed precision sets the tolerance.
PRINTED = {
    "I": (
        "0 0.0001 0",
        "1.7324 90.2626 88.2877",
        "88.3052 1.7150 90.2624",
        "90.2802 88.3050 1.7181",
    ),
    "II": (
        "-0.0002 0.0003 0.0001",
        "3.4640 90.465 86.5675",
        "86.6374 3.3945 90.4638",
        "90.5365 86.6359 3.4067",
    ),
    "III": (
        "-0.0014 0.0012 0.0003",
        "5.1940 90.6086 84.8419",
        "84.9989 5.0376 90.6034",
        "90.7698 84.9940 5.0651",
    ),
    "IV": (
        "-0.0043 0.0037 0.0009",
        "6.9269 90.6847 83.1074",
        "83.3849 6.6496 90.6729",
        "90.9738 83.3742 6.6976",
    ),
    "V": (
        "-0.0103 0.0088 0.0024",
        "8.6494 90.7093 81.3801",
        "81.8102 8.2190 90.6869",
        "91.1644 81.7907 8.2926",
    ),
    "VI": (
        "-0.0208 0.0182 0.0052",
        "10.3714 90.6677 79.6506",
        "80.2634 9.7574 90.6302",
        "91.3280 80.2321 9.859",
    ),
    "VII": (
        "-0.0376 0.0331 0.0098",
        "12.0792 90.5764 77.9350",
        "78.7582 11.2541 90.5186",
        "91.4811 78.7122 11.3871",
    ),
    "VIII": (
        "-0.0622 0.0557 0.0174",
        "13.7932 90.4053 76.2130",
        "77.2719 12.7323 90.3209",
        "91.5940 77.2081 12.8942",
    ),
    "IX": (
        "-0.0967 0.0876 0.0286",
        "15.4882 90.1872 74.5130",
        "75.8295 14.1707 90.0696",
        "91.6993 75.7455 14.3597",
    ),
    "X": (
        "-0.1427 0.1312 0.0448",
        "17.1705 89.9113 72.8298",
        "74.4226 15.5794 89.7532",
        "91.7859 74.3162 15.7903",
    ),
}


def _tol(printed: str) -> float:
    """±2 in the last printed decimal: ±0.0002° for 4 decimals, ±0.002° for 3."""
    decimals = len(printed.split(".")[1]) if "." in printed else 4
    return 2.0 * 10.0**-decimals + 1e-12


@pytest.fixture(scope="module")
def result() -> dict:
    return run_study(load_study(TABLES))


def test_the_ten_cases_are_those_of_tables_2_and_3(result: dict) -> None:
    assert [c["name"] for c in result["cases"]] == list(PRINTED)


@pytest.mark.parametrize("case", list(PRINTED))
def test_delta_matches_the_printed_table(result: dict, case: str) -> None:
    got = next(c for c in result["cases"] if c["name"] == case)
    for pair, printed in zip(("xy", "xz", "yz"), PRINTED[case][0].split(), strict=True):
        assert got["delta_deg"][pair] == pytest.approx(float(printed), abs=_tol(printed)), pair


@pytest.mark.parametrize("case", list(PRINTED))
def test_fitted_direction_angles_match_the_printed_table(result: dict, case: str) -> None:
    got = next(c for c in result["cases"] if c["name"] == case)
    for line, row in zip(("x", "y", "z"), PRINTED[case][1:], strict=True):
        for value, printed in zip(
            got["fitted_direction_angles_deg"][line], row.split(), strict=True
        ):
            assert value == pytest.approx(float(printed), abs=_tol(printed)), (line, printed)


def test_case_x_largest_error_is_the_papers_0_1427_deg(result: dict) -> None:
    x = result["cases"][-1]
    assert x["delta_deg"]["xy"] == pytest.approx(-0.1427, abs=2e-4)
    assert x["true_deg"]["xy"] == pytest.approx(75.1121, abs=2e-4)


def test_scale_calibration_removes_the_error_in_every_case(result: dict) -> None:
    for c in result["cases"]:
        for pair, d in c["calibrated"]["delta_deg"].items():
            assert abs(d) < 1e-3, (c["name"], pair, d)
    # in fact to rounding: the model is linear, the calibration exact
    worst = max(abs(d) for c in result["cases"] for d in c["calibrated"]["delta_deg"].values())
    assert worst < 1e-9


def test_cli_simulate_json_prints_the_cases() -> None:
    import typer

    from orthod.cli.simulate import simulate

    app = typer.Typer()
    app.command()(simulate)
    res = CliRunner().invoke(app, [str(TABLES), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert len(doc["cases"]) == 10
    assert set(doc["cases"][0]) >= {
        "name",
        "true_deg",
        "measured_deg",
        "delta_deg",
        "fitted_direction_angles_deg",
        "calibrated",
    }
    assert doc["cases"][4]["delta_deg"]["xy"] == pytest.approx(-0.0103, abs=2e-4)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("study: sensitivity\ngauge_block_mm: [12, 12]\ncases: []\n", "gauge_block_mm"),
        ("study: sensitivty\n", "study"),
        ("gauge_block_mm: [12, 12, 12]\n", "study"),
        (
            "study: sensitivity\ngauge_block_mm: [12, 12, 12]\ncases:\n  - name: I\n"
            "    gauge_rotation_deg: [1, 1, 1]\n    sensor_direction_angles_deg:\n"
            "      a: [10.0002, 82.9468, 82.9468]\n      b: [82.9468, 10.0002, 82.9468]\n"
            "      c: [82.9468, 82.9468, 0.0002]\n"
            "    trajectory_direction_angles_deg: {x: [0, 90, 90], y: [90, 0, 90]}\n",
            "cases[0].sensor_direction_angles_deg.c",
        ),
        ("study: monte-carlo\ncampaigns: 5\n", "campaigns"),
        ("study: monte-carlo\nsim: {sensors: {noise: 0.01}}\n", "sim.sensors.noise"),
    ],
)
def test_bad_study_files_exit_2_naming_the_field(tmp_path: Path, text: str, field: str) -> None:
    import typer

    from orthod.cli.simulate import simulate

    path = tmp_path / "study.yaml"
    path.write_text(text)
    app = typer.Typer()
    app.command()(simulate)
    res = CliRunner().invoke(app, [str(path)])
    assert res.exit_code == 2
    assert field in res.stderr
    assert str(path) in res.stderr
