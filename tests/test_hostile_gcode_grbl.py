"""Issue 23's hostile G-code and the firmware limits of the exports (docs/bad-inputs.md).

G-code: a call or macro whose effect on the position orthod cannot know
loses the position, and every later move that needs it is refused (exit 2
naming the line); a partial G0 re-commands every known axis whose command
changes; F ≤ 0, R with I/J and an arc end off its circle by GRBL's rule
(gcode.c) are refused. Exports: Marlin's uncorrected MIN_POS + 1 band is
counted in the residual and said, G21 precedes M852, M556 says P0.

The checks of the output use their own arithmetic (C from the run's
results.json, Marlin's skew() written here from planner.h), not orthod's.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from compensation_helpers import make_run

ANGLES = {"xy": 89.85, "xz": 90.12, "yz": 89.93}


@pytest.fixture
def run(tmp_path: Path) -> Path:
    return make_run(tmp_path, ANGLES, travel=(0.0, 100.0))


def c_of(run: Path) -> np.ndarray:
    return np.array(json.loads((run / "results.json").read_text())["compensation"]["matrix"])


def compensate(cli, run: Path, tmp_path: Path, program: str, *extra: str):
    src = tmp_path / "in.gcode"
    src.write_text(program)
    out = tmp_path / "out.gcode"
    code, _, err = cli("compensate", str(run), str(src), "-o", str(out), *extra)
    text = out.read_text() if out.exists() else ""
    return code, text, err, src


def moves(text: str) -> list[dict[str, float]]:
    """The axis words of every G0/G1 line of an output."""
    out = []
    for line in text.splitlines():
        if re.match(r"^(G53 )?G[01] ", line):
            out.append({k: float(v) for k, v in re.findall(r"([XYZF])(-?[0-9.]+)", line)})
    return out


# -- calls and macros lose the position ---------------------------------------------
@pytest.mark.parametrize(
    ("call", "what"),
    [
        ('M98 P"park.g"', "M98"),
        ("M98 P1000 L2", "M98"),
        ("M99", "M99"),
        ("G65 P9810 X5 Y5", "G65"),
        ("O100 call", "O-word"),
        ("o<park> call", "O-word"),
        ("PARK_HEAD", "PARK_HEAD"),
        ("M32 park.gcode", "M32"),
    ],
)
def test_a_call_makes_the_position_unknown_and_the_next_relative_move_is_refused(
    cli, run, tmp_path, call, what
):
    program = f"G0 X10 Y10 Z10\n{call}\nG91 G1 X5 F300\n"
    code, text, err, src = compensate(cli, run, tmp_path, program)
    assert code == 2, err
    assert f"{src}:3:" in err and "G91 G1 X5" in err
    assert "unknown since line 2" in err and what in err
    assert "Traceback" not in err
    assert text == ""  # nothing written on refusal


def test_after_m98_an_absolute_feed_move_naming_one_axis_is_refused(cli, run, tmp_path):
    program = 'G0 X10 Y10 Z10\nM98 P"park.g"\nG90 G1 X20 F300\n'
    code, _, err, src = compensate(cli, run, tmp_path, program)
    assert code == 2
    assert f"{src}:3:" in err and "Y, Z unknown since line 2" in err


def test_after_m98_a_full_move_makes_the_position_known_again(cli, run, tmp_path):
    program = 'G0 X10 Y10 Z10\nM98 P"park.g"\nG0 X20 Y30 Z40\nG1 X25 F300\n'
    code, text, err, _ = compensate(cli, run, tmp_path, program)
    assert code == 0, err
    assert 'M98 P"park.g"' in text  # passed through as written
    c = c_of(run)
    last = moves(text)[-1]
    want = c @ np.array([25.0, 30.0, 40.0])
    assert [last["X"], last["Y"], last["Z"]] == pytest.approx(want.tolist(), abs=2e-5)


def test_g66_modal_macro_call_is_refused(cli, run, tmp_path):
    code, _, err, src = compensate(cli, run, tmp_path, "G0 X1 Y1 Z1\nG66 P9000\n")
    assert code == 2 and f"{src}:2:" in err and "modal macro call" in err


# -- partial G0: every axis whose command changes is re-commanded ---------------------
def test_partial_g0_recommands_y_when_z_changes(cli, run, tmp_path):
    program = "G0 Z10\nG0 Y20\nG0 Z40\nG0 X5\nG1 X6 F100\n"
    code, text, err, _ = compensate(cli, run, tmp_path, program)
    assert code == 0, err
    c = c_of(run)
    ms = moves(text)
    assert ms[0].keys() == {"Z"}
    assert ms[1].keys() == {"Y"}
    # Z40 moves Y's command too (C couples y to z): both are written
    assert ms[2].keys() == {"Y", "Z"}
    assert ms[2]["Y"] == pytest.approx(c[1, 1] * 20 + c[1, 2] * 40, abs=2e-5)
    # the stage's Y after the line is where the true y = 20 needs it at z = 40:
    # off by |c12|·30 mm if it had not been re-commanded
    assert abs(c[1, 2]) * 30 > 0.019  # the 19 µm
    assert ms[3]["X"] == pytest.approx((c @ [5.0, 20.0, 40.0])[0], abs=2e-5)


# -- feed rates and arcs --------------------------------------------------------------
@pytest.mark.parametrize("feed", ["F0", "F-100", "F0.0"])
def test_a_feed_rate_that_is_not_positive_is_refused_naming_the_line(cli, run, tmp_path, feed):
    code, _, err, src = compensate(cli, run, tmp_path, f"G0 X1 Y1 Z1\nG1 X5 {feed}\n")
    assert code == 2
    assert f"{src}:2:" in err and "feed rate must be positive" in err


def test_f_on_a_line_without_motion_is_validated_too(cli, run, tmp_path):
    code, _, err, src = compensate(cli, run, tmp_path, "G0 X1 Y1 Z1\nG94 F-5\n")
    assert code == 2 and f"{src}:2:" in err


def test_r_together_with_i_or_j_is_refused(cli, run, tmp_path):
    program = "G0 X10 Y10 Z10\nG2 X20 Y10 R5 I5 J0 F300\n"
    code, _, err, src = compensate(cli, run, tmp_path, program)
    assert code == 2
    assert f"{src}:2:" in err and "both R and I, J" in err


def test_an_arc_end_0_9_mm_off_its_circle_is_refused_by_grbls_rule(cli, run, tmp_path):
    # radius 1000 mm: 0.9 mm is under 0.1 % of it, but over GRBL's 0.5 mm cap (gcode.c)
    program = "G0 X10 Y10 Z10\nG2 X10 Y10.9 I0 J1000 F300\n"
    code, _, err, src = compensate(cli, run, tmp_path, program, "--tolerance-mm", "0.01")
    assert code == 2, err
    assert f"{src}:2:" in err and "0.9000 mm off its circle" in err and "error:33" in err
    # radius 10 mm: 0.9 mm is 9 % of it
    program = "G0 X20 Y20 Z10\nG2 X30.9 Y30 I0 J10 F300\n"
    code, _, err, _ = compensate(cli, run, tmp_path, program)
    assert code == 2 and "off its circle" in err


def test_an_arc_end_within_grbls_rule_passes(cli, run, tmp_path):
    # 0.004 mm off (under 0.005 mm): GRBL draws it, and so does orthod
    program = "G0 X20 Y20 Z10\nG2 X30.004 Y30 I0 J10 F300\n"
    code, text, err, _ = compensate(cli, run, tmp_path, program)
    assert code == 0, err
    assert len(moves(text)) > 10


def test_the_arc_rule_is_grbls_as_stated(cli):
    from orthod.machine.gcode_arcs import end_off_circle

    assert not end_off_circle(10.0, 10.005)  # at 0.005 mm: never refused
    assert not end_off_circle(10.0, 10.0051)  # over 0.005 mm but under 0.1 % (0.01 mm)
    assert end_off_circle(10.0, 10.011)  # over both
    assert not end_off_circle(100.0, 100.09)  # 0.09 mm < 0.1 % of 100 mm
    assert end_off_circle(100.0, 100.11)
    assert end_off_circle(1000.0, 1000.6)  # over 0.5 mm even though < 0.1 %


# -- exports: firmware limits said and counted ---------------------------------------
def marlin_skew_here(f: dict[str, float], r: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Marlin's skew() as planner.h writes it, X/Y_MIN_POS = lo, MAX_POS = hi."""
    x, y, z = r
    if lo + 1 <= x <= hi and lo + 1 <= y <= hi:
        sx = x - y * f["xy"] - z * (f["xz"] - f["xy"] * f["yz"])
        sy = y - z * f["yz"]
        if lo <= sx <= hi and lo <= sy <= hi:
            return np.array([sx, sy, z])
    return np.array(r, dtype=float)


def test_marlin_export_counts_and_says_the_min_pos_band(cli, run):
    code, out, err = cli("export", str(run), "--format", "marlin")
    assert code == 0, err
    lines = out.splitlines()
    assert lines.index("G21") < next(i for i, ln in enumerate(lines) if ln.startswith("M852 "))
    words = dict((w[0], float(w[1:])) for w in lines[lines.index("G21") + 1].split()[1:])
    f = {"xy": words["I"], "xz": words["J"], "yz": words["K"]}
    assert "MIN_POS + 1" in out and "NOT corrected" in out
    assert "silently ignored without SKEW_CORRECTION_FOR_Z" in out
    c = c_of(run)
    # the point: (0, 0, 100) on a [0, 100]³ travel goes uncorrected, ~248 µm
    r = np.array([0.0, 0.0, 100.0])
    off = float(np.linalg.norm(marlin_skew_here(f, r, 0.0, 100.0) - c @ r)) * 1000
    assert 200 < off < 300
    printed = float(re.search(r"residual: ([0-9.]+) µm", out).group(1))  # type: ignore[union-attr]
    grid = sorted({*np.linspace(0.0, 100.0, 11).tolist(), 1.0 - 1e-9})
    worst = max(
        float(np.linalg.norm(marlin_skew_here(f, np.array(p), 0.0, 100.0) - c @ np.array(p)))
        for p in ((x, y, z) for x in grid for y in grid for z in grid)
    )
    assert printed >= off
    assert printed == pytest.approx(worst * 1000, abs=0.01)
    # without SKEW_CORRECTION_FOR_Z, J and K are 0: what that costs is said
    m = re.search(r"then the residual is ([0-9.]+) µm \(([0-9.]+) µm outside the band\)", out)
    assert m and float(m.group(1)) > 100
    # outside the band, what J and K alone correct: |xz|·100 mm at the top of the travel
    assert float(m.group(2)) > 100 * abs(f["xz"]) * 1000 * 0.9


def test_rrf_export_says_p0(cli, run):
    code, out, err = cli("export", str(run), "--format", "rrf")
    assert code == 0, err
    m556 = next(line for line in out.splitlines() if line.startswith("M556 "))
    assert m556.split()[-1] == "P0"
    assert "M556 P1" in out  # the limitation is said


def test_klipper_export_still_round_trips(cli, run):
    from orthod.machine.transform import skew_factor_from_lengths

    code, out, _ = cli("export", str(run), "--format", "klipper")
    assert code == 0
    set_skew = next(line for line in out.splitlines() if line.startswith("SET_SKEW "))
    doc = json.loads((run / "results.json").read_text())
    m = np.array(doc["compensation"]["axes"])
    want = {"xy": m[0, 1] / m[1, 1], "xz": m[0, 2] / m[2, 2], "yz": m[1, 2] / m[2, 2]}
    for word in set_skew.split()[1:]:
        pair, _, vals = word.partition("=")
        ac, bd, ad = (float(v) for v in vals.split(","))
        assert skew_factor_from_lengths(ac, bd, ad) == pytest.approx(want[pair.lower()], abs=2e-8)
