"""``orthod compensate``: through the measured stage M, the rewritten program makes
the tool follow the programmed path within the tolerance everywhere.

Both files are read by a small interpreter written here, independently of
orthod's: the input's arcs (I/J/K and R, G17/G18/G19, helical), inch units,
relative moves and G92 give the programmed path in O-XGH; the output's
absolute G0/G1 commands q go through the true stage, M·q.
"""

from __future__ import annotations

import cmath
import json
import math
from pathlib import Path

import numpy as np
import pytest
from compensation_helpers import make_run

ANGLES = {"xy": 89.85, "xz": 90.12, "yz": 89.93}
TOL = 0.001

# A program with arcs in all three planes (both I/J/K and R, a helix, a full
# circle), inch units, relative moves and a G92 offset; all inside 0…50 mm.
PROGRAM = """\
%
(rewrite test) ; both comment styles
G21 G90 G17 G94
G0 Z15
G0 X10 Y10
G1 Z10 F300
G1 X20 Y10 F600
G2 X30 Y20 I0 J10
G3 X20 Y30 R10
G3 X20 Y30 I0 J-6 Z12 ; full circle, helical
G18 G2 X30 Z12 I5 K0
G19 G3 Y40 Z12 R6
G19 G2 Y34 Z16 R-5
G17 G20 G91 G1 X0.1 Y-0.2 F20
G2 X0.4 Y0 R0.2
G21 G90
G92 X0 Y0
G1 X5 Y5 F500
G3 X5 Y-5 I0 J-5
G92.1
G0 X25 Y25 Z20
M30
"""


# -- the test's own interpreter -------------------------------------------------
def program_path(text: str, step_mm: float = 0.01) -> list[tuple[np.ndarray, float | None]]:
    """Dense points (mm, machine frame) of the programmed path, each with the
    programmed feed (mm/min) of the element it lies on (None for rapids)."""
    pos = None
    units, rel, plane, motion, feed = 1.0, False, "17", None, None
    offset = np.zeros(3)
    pts: list[tuple[np.ndarray, float | None]] = []
    for raw in text.splitlines():
        code = raw.split(";")[0]
        while "(" in code:
            a, b = code.index("("), code.index(")")
            code = code[:a] + code[b + 1 :]
        words = code.split()
        if not words or words == ["%"]:
            continue
        g = [w[1:] for w in words if w[0] == "G"]
        val = {w[0]: float(w[1:]) for w in words if w[0] not in "GM"}
        for c in g:
            if c in ("20", "21"):
                units = 25.4 if c == "20" else 1.0
            elif c in ("90", "91"):
                rel = c == "91"
            elif c in ("17", "18", "19"):
                plane = c
            elif c in ("0", "1", "2", "3"):
                motion = int(c)
        if "F" in val:
            feed = val["F"] * units
        if "92" in g:
            for i, a in enumerate("XYZ"):
                if a in val:
                    offset[i] = pos[i] - val[a] * units
            continue
        if "92.1" in g:
            offset[:] = 0
            continue
        if not any(a in val for a in "XYZ") and not any(a in val for a in "IJK"):
            continue
        end = pos.copy() if pos is not None else np.full(3, np.nan)
        for i, a in enumerate("XYZ"):
            if a in val:
                end[i] = end[i] + val[a] * units if rel else val[a] * units + offset[i]
        if motion in (0, 1):
            if pos is not None and not np.isnan(pos).any():
                n = max(2, int(np.linalg.norm(end - pos) / step_mm) + 1)
                f = feed if motion == 1 else None
                pts += [(pos + (end - pos) * t, f) for t in np.linspace(0, 1, n)]
            pos = end
            continue
        # arcs: plane coordinates as complex numbers, u + i·v, normal axis w
        iu, iv, iw = {"17": (0, 1, 2), "18": (2, 0, 1), "19": (1, 2, 0)}[plane]
        s = complex(pos[iu], pos[iv])
        e = complex(end[iu], end[iv])
        ccw = motion == 3
        if "R" in val:
            radius = val["R"] * units
            mid, half = (s + e) / 2, abs(e - s) / 2
            h = math.sqrt(max(radius**2 - half**2, 0.0))
            normal = (e - s) / abs(e - s) * 1j
            for c in (mid + h * normal, mid - h * normal):
                sweep = cmath.phase((e - c) / (s - c))  # in (-π, π]
                if not ccw:
                    sweep = -sweep
                sweep %= 2 * math.pi
                if (sweep <= math.pi) == (radius > 0):
                    break
            centre = c
        else:
            off = [val.get(k, 0.0) * units for k in "IJK"]
            centre = s + complex(off[iu], off[iv])
            sweep = cmath.phase((e - centre) / (s - centre)) * (1 if ccw else -1)
            sweep %= 2 * math.pi
            if abs(e - s) < 1e-12:
                sweep = 2 * math.pi
        radius0 = abs(s - centre)
        n = max(8, int(sweep * radius0 / step_mm))
        for t in np.linspace(0, 1, n + 1):
            z = centre + (s - centre) * cmath.exp(1j * sweep * t * (1 if ccw else -1))
            p = np.zeros(3)
            p[iu], p[iv], p[iw] = z.real, z.imag, pos[iw] + (end[iw] - pos[iw]) * t
            pts.append((p, feed))
        pos = end
    return pts


def output_path(text: str, m: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float | None]]:
    """True segments (start, end in O-XGH, mm) of the output program through M, each
    with its true speed (mm/min; None for rapids)."""
    q = None
    segs = []
    for raw in text.splitlines():
        code = raw.split(";")[0].strip()
        if not code or code[0] != "G" or code.split()[0] not in ("G0", "G1"):
            continue
        words = {w[0]: float(w[1:]) for w in code.split()[1:]}
        new = np.array([words.get(a, np.nan if q is None else q[i]) for i, a in enumerate("XYZ")])
        if q is not None and not np.isnan(q).any() and not np.isnan(new).any():
            a, b = m @ q, m @ new
            speed = None
            if code.startswith("G1") and np.linalg.norm(new - q) > 0:
                speed = words["F"] * np.linalg.norm(b - a) / np.linalg.norm(new - q)
            segs.append((a, b, speed))
        q = new
    return segs


def distances_to_segments(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, S) distances from each point to each segment a→b."""
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def distance_to_polyline(
    points: np.ndarray, a: np.ndarray, b: np.ndarray, within: float
) -> np.ndarray:
    """(N,) distance from each point to the nearest of the segments a→b, exact
    where it is at most ``within`` (else ``inf``).

    The same numbers as ``distances_to_segments(...).min(axis=1)`` without its
    (N, S) arrays (gigabytes for a dense path): the segments are cut into pieces
    no longer than ``piece`` (their union is the same path), and a piece within
    ``within`` of a point has its start within ``within + piece`` of it, so a
    k-d tree of the starts gives every (point, piece) pair that can matter."""
    from scipy.spatial import cKDTree

    piece = 0.01
    cuts = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / piece), 1).astype(int)
    seg = np.repeat(np.arange(len(a)), cuts)
    first = np.repeat(np.cumsum(cuts) - cuts, cuts)
    k = np.arange(len(seg)) - first
    step = (b - a)[seg] / cuts[seg, None]
    starts = a[seg] + k[:, None] * step
    pairs = cKDTree(points).sparse_distance_matrix(
        cKDTree(starts), within + piece, output_type="ndarray"
    )
    i, j = pairs["i"], pairs["j"]
    ends = starts[j] + step[j]
    ab, ap = ends - starts[j], points[i] - starts[j]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0, 1)
    dist = np.linalg.norm(points[i] - (starts[j] + t[:, None] * ab), axis=1)
    out = np.full(len(points), np.inf)
    np.minimum.at(out, i, dist)
    out[out > within] = np.inf
    return out


# -- tests ------------------------------------------------------------------------
@pytest.fixture
def run(tmp_path: Path) -> Path:
    return make_run(tmp_path, ANGLES)


def _m(run: Path) -> np.ndarray:
    return np.array(json.loads((run / "results.json").read_text())["compensation"]["axes"])


def rewrite(cli, run: Path, tmp_path: Path, program: str, *args: str) -> tuple[int, str, str]:
    src = tmp_path / "in.gcode"
    src.write_text(program)
    dst = tmp_path / "out.gcode"
    code, _, err = cli("compensate", str(run), str(src), "-o", str(dst), *args)
    return code, dst.read_text() if dst.exists() else "", err


@pytest.mark.parametrize("origin", [None, (12.0, 7.0, 3.0)])
def test_through_m_the_tool_follows_the_programmed_path_within_tolerance(
    cli, run, tmp_path, origin
):
    args = ["--tolerance-mm", str(TOL)]
    if origin is not None:
        args += ["--origin", ",".join(map(str, origin))]
    code, text, err = rewrite(cli, run, tmp_path, PROGRAM, *args)
    assert code == 0, err
    m = _m(run)
    segs = output_path(text, m)
    a = np.array([s[0] for s in segs])
    b = np.array([s[1] for s in segs])
    programmed = program_path(PROGRAM)
    pts = np.array([p for p, _ in programmed])
    # o stays where the uncompensated stage puts it; the path about it is true
    shift = np.zeros(3) if origin is None else (m - np.eye(3)) @ np.array(origin)
    pts = pts + shift
    # every programmed point is within TOL of the true tool path …
    to_output = distance_to_polyline(pts, a, b, within=4 * TOL)
    assert to_output.max() <= TOL, to_output.max()
    # … and every point the tool passes is within TOL of the programmed path
    dense = np.array([p for s in segs for p in np.linspace(s[0], s[1], 8)])
    to_program = distance_to_polyline(dense, pts[:-1], pts[1:], within=4 * TOL)
    assert to_program.max() <= TOL, to_program.max()
    # the chords are no finer than they need to be (not one point per µm)
    assert len(segs) < 2000
    # the true speed of every feed move is the programmed feed
    feeds = {round(f, 6) for _, f in programmed if f is not None}
    for *_, speed in segs:
        if speed is None:
            continue
        assert any(abs(speed - f) < 2e-3 for f in feeds), speed
    # and the inch move ran at 20 in/min = 508 mm/min
    assert any(s[2] is not None and abs(s[2] - 508.0) < 2e-3 for s in segs)
    lines = text.splitlines()
    assert lines[0].startswith("; orthod ") and "in.gcode" in lines[0]
    assert "run 20261216T120000.000Z-known" in lines[1]
    assert "(rewrite test) ; both comment styles" in lines
    assert "M30" in lines


def test_a_straight_move_stays_one_line_with_all_three_axes(cli, run, tmp_path):
    code, text, _ = rewrite(cli, run, tmp_path, "G0 X10 Y10 Z10\nG1 X40 F100\n")
    assert code == 0
    moves = [ln for ln in text.splitlines() if ln.startswith("G")][1:]
    assert len(moves) == 2
    c = np.linalg.inv(_m(run))
    q = np.array([float(w[1:]) for w in moves[1].split()[1:4]])
    assert np.allclose(q, c @ np.array([40.0, 10, 10]), atol=1e-5)


def test_a_command_is_refused_exactly_where_the_stage_would_refuse_it(cli, run, tmp_path):
    # one travel rule (drivers.base.outside_travel): what the rewriter writes, the stage takes
    from drivers.base import outside_travel

    c = np.linalg.inv(_m(run))
    travel = dict.fromkeys("xyz", (0.0, 50.0))
    for beyond_mm in (0.0, 5e-7, 1e-3):
        r = np.array([10.0, 10.0, (50.0 + beyond_mm) / c[2, 2]])
        program = f"G0 X10 Y10 Z10\nG1 X10 Y10 Z{r[2]:.12f} F100\n"
        code, _, err = rewrite(cli, run, tmp_path, program)
        stage_refuses = bool(outside_travel(c @ r, travel))
        assert stage_refuses == (beyond_mm > 0)
        assert code == (2 if stage_refuses else 0), (beyond_mm, err)
        assert ("outside travel_mm.z" in err) == stage_refuses


@pytest.mark.parametrize(
    "line, why",
    [
        ("G81 X20 Y20 Z5 R12", "canned cycle"),
        ("G28 X10", "G28 with axis words"),
        ("G30 Z5", "G30 with axis words"),
        ("G38.2 Z-5 F10", "probing"),
        ("G41 D1", "cutter radius"),
        ("G55", "work offset"),
        ("G43 H1", "tool length"),
        ("G1 X20 A5", "axis A"),
        ("G2 X20 Y20 I3 J0", "off its circle"),
        ("G1 X60", "outside travel_mm.x"),
        ("G2 X20 Y20", "without I, J, K or R"),
        ("N7 G1 X12*99", "checksum"),
        ("G1 X12 Q(", "unclosed"),
        ("#1 = 5", "parameters"),
        ("if move.axes[0].homed", "control flow"),
    ],
)
def test_lines_it_cannot_rewrite_safely_are_refused_naming_the_line(cli, run, tmp_path, line, why):
    program = f"G0 X10 Y10 Z10\nG1 X11 F100\n{line}\nG1 X12\n"
    code, text, err = rewrite(cli, run, tmp_path, program)
    assert code == 2, err
    assert f"in.gcode:3: {line.strip()!r}" in err and why in err, err
    assert text == "" and not list(tmp_path.glob(".out.gcode*"))


@pytest.mark.parametrize(
    "program, why",
    [
        ("G1 X10 Y10 Z10 F100\n", "position orthod does not know"),
        ("G91 G0 X1\n", "relative move of X"),
        ("G0 X5\n", "needs Y's and Z's positions"),
        ("G92 X0\n", "G92 of X at a position orthod does not know"),
        ("G0 X10 Y10 Z10\nG28\nG1 X5 F100\n", "position orthod does not know"),
    ],
)
def test_moves_from_an_unknown_position_are_refused(cli, run, tmp_path, program, why):
    code, _, err = rewrite(cli, run, tmp_path, program)
    assert code == 2 and why in err, err


def test_a_z_rapid_first_and_a_null_g28_pass(cli, run, tmp_path):
    program = "G0 Z20\nG0 X10 Y10\nG91 G28 Z0\nG90\nG0 Z20\nG1 X20 F100\n"
    code, text, err = rewrite(cli, run, tmp_path, program)
    assert code == 0, err
    lines = [ln for ln in text.splitlines() if not ln.startswith(";")]
    c = np.linalg.inv(_m(run))
    assert lines[1] == f"G0 Z{c[2, 2] * 20:.5f}".rstrip("0")
    assert "G91 G28 Z0" in lines and lines[lines.index("G91 G28 Z0") + 1] == "G90"


def checksum(text: str) -> int:
    cs = 0
    for ch in text.encode():
        cs ^= ch
    return cs


def test_line_numbers_and_checksums_are_kept_or_dropped_consistently(cli, run, tmp_path):
    plain = "N10 G0 X10 Y10 Z10\nN20 G2 X20 Y20 I10 J0 F100\n"
    code, text, _ = rewrite(cli, run, tmp_path, plain)
    assert code == 0
    body = [ln for ln in text.splitlines() if not ln.startswith(";")][1:]
    assert body[0].startswith("N10 G0 ") and body[1].startswith("N20 G1 ")
    assert all(not ln.startswith("N") for ln in body[2:]) and len(body) > 3
    numbered = [f"N{i} {c}" for i, c in enumerate(["G0 X10 Y10 Z10", "G1 X20 F100"], 1)]
    program = "".join(f"{ln}*{checksum(ln)}\n" for ln in numbered)
    code, text, err = rewrite(cli, run, tmp_path, program)
    assert code == 0, err
    body = [ln for ln in text.splitlines() if not ln.startswith(";")]
    assert body[1].startswith("G0 X") and body[2].startswith("G1 X")
    assert "*" not in text.replace("checksums", "")
    assert "line numbers and checksums dropped" in text


def test_a_missing_program_is_exit_2(cli, run, tmp_path):
    code, _, err = cli("compensate", str(run), str(tmp_path / "nope.gcode"))
    assert code == 2 and "nope.gcode" in err


def test_stdout_when_no_output_file(cli, run, tmp_path):
    src = tmp_path / "p.gcode"
    src.write_text("G0 X1 Y2 Z3\n")
    code, out, err = cli("compensate", str(run), str(src))
    assert code == 0 and out.splitlines()[0].startswith("; orthod")
    assert "1 lines in" in err
