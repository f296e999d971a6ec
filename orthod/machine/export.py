"""A run's compensation in a controller's own terms (``orthod export``, docs/reference.md §9).

Every format states the residual — the largest difference over the run's
travel between what the controller does with the numbers *as printed* and
C·r, in µm — and the expanded uncertainty of each number, propagated from
the run's angle uncertainties.

Sign conventions, from each firmware's documentation:

- Klipper (docs/Skew_Correction.md, klippy/extras/skew_correction.py) and
  Marlin (M852; planner.h): x_cmd = x − y·xy − z·(xz − xy·yz), y_cmd = y − z·yz.
  Klipper takes each factor as the three lengths AC, BD, AD of a printed
  square ABCD (corner A at the plane's origin) and computes cot of the angle
  at A; orthod prints the lengths of a virtual square of side ``--square-mm``.
- RepRapFirmware (M556, Move::AxisTransform): ``M556 S<s> X<dxy> Y<dyz> Z<dxz>``
  sets the tangents dxy/s, dyz/s, dxz/s (note the order: Y is YZ, Z is XZ;
  positive means the pair's angle is obtuse) and moves user → machine by
  x += tanXY·y + tanXZ·z, y += tanYZ·z. So tanXY = −xy, tanYZ = −yz, and
  tanXZ = −(xz − xy·yz): RRF has no cross term, so orthod folds it into Z.

Each firmware's limits, said in the export's own output (and, where they
cost accuracy, counted in its residual):

- Marlin's ``skew()`` (planner.h) corrects a point only when x ∈ [X_MIN_POS + 1,
  X_MAX_POS] and y ∈ [Y_MIN_POS + 1, Y_MAX_POS], and only when the corrected
  x, y stay within [MIN_POS, MAX_POS]; elsewhere the point goes uncorrected.
  With MIN_POS/MAX_POS = the run's travel the residual is that of
  :func:`marlin_skew` (the band included). J and K are used only with
  ``SKEW_CORRECTION_FOR_Z`` (Configuration.h; without it Marlin keeps XZ and
  YZ at 0): the export says what that costs. M852's I/J/K are ratios but
  Marlin takes them through its unit conversion as lengths, so the export
  says ``G21`` first.
- RRF ≥ 3.2's ``M556 P1`` puts the XY correction on Y instead of X and stays
  until changed: the export says ``P0`` (the convention above).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from itertools import product

import numpy as np

from drivers.klipper.skew import square_lengths
from orthod import __version__
from orthod.errors import UserInputError
from orthod.machine.transform import (
    PAIRS,
    RunCompensation,
    rrf_transform,
    skew_factor_from_lengths,
    skew_transform,
)

FORMATS = ("klipper", "marlin", "rrf", "matrix")


def _profile_name(comp: RunCompensation) -> str:
    """A Klipper profile name from the run id (letters, digits, underscores)."""
    return "orthod_" + re.sub(r"[^A-Za-z0-9]+", "_", comp.run).strip("_")


def _travel_text(comp: RunCompensation) -> str:
    t = comp.travel_mm or {}
    box = " ".join(f"{a}∈[{lo:g}, {hi:g}]" for a, (lo, hi) in t.items())
    return f"bench {comp.bench!r} {box} mm" if comp.bench else f"{box} mm"


def _header(comp: RunCompensation, comment: str, what: str) -> list[str]:
    angles = comp.axis_angles_deg()
    return [
        f"{comment} orthod {__version__} export: {what}",
        f"{comment} run {comp.run} ({comp.source})",
        f"{comment} stage axis angles: "
        + ", ".join(f"{p} {angles[p]:.5f}°" for p in PAIRS)
        + " (deviation = angle − 90°, positive: obtuse)",
    ]


def _factor_lines(comp: RunCompensation, comment: str) -> list[str]:
    f = comp.factors()
    lines = [f"{comment} skew factors (Klipper/Marlin convention):"]
    for pair in PAIRS:
        unc = None if f.u is None or f.U is None else (f.u[pair], f.U[pair])
        k = f"{f.k:g}"
        pm = "(uncertainty not available)" if unc is None else f"± {unc[1]:.9f} (U, k = {k})"
        lines.append(f"{comment}   {pair} = {getattr(f, pair):+.9f} {pm}")
    if f.note:
        lines.append(f"{comment}   {f.note}")
    return lines


def _residual_line(comp: RunCompensation, comment: str, residual_um: float) -> str:
    return (
        f"{comment} residual: {residual_um:.3f} µm = largest |controller transform(r) − C·r| "
        f"over the run's travel ({_travel_text(comp)}), with the numbers as printed"
    )


def klipper(comp: RunCompensation, square_mm: float) -> str:
    f = comp.factors()
    lengths = {p: square_lengths(getattr(f, p), square_mm) for p in PAIRS}
    printed = {p: tuple(float(f"{v:.6f}") for v in lengths[p]) for p in PAIRS}
    back = {p: skew_factor_from_lengths(*printed[p]) for p in PAIRS}
    residual = comp.residual_um(lambda r: skew_transform(back, r))
    name = _profile_name(comp)
    set_skew = "SET_SKEW " + " ".join(
        f"{p.upper()}={','.join(f'{v:.6f}' for v in lengths[p])}" for p in PAIRS
    )
    out = _header(comp, "#", "Klipper skew_correction")
    out += _factor_lines(comp, "#")
    out.append(
        f"# each as AC,BD,AD of a virtual {square_mm:g} mm square: calc_skew_factor(AC, BD, AD) "
        "= the factor"
    )
    out.append(_residual_line(comp, "#", residual))
    out += [
        "#",
        "# 1. in printer.cfg:",
        "[skew_correction]",
        "#",
        "# 2. at the console (after homing), then keep it as a profile:",
        set_skew,
        f"SKEW_PROFILE SAVE={name}",
        "SAVE_CONFIG",
        "#",
        f"# 3. in the start G-code, after homing: SKEW_PROFILE LOAD={name}",
    ]
    return "\n".join(out) + "\n"


#: Marlin's skew() leaves x < X_MIN_POS + 1 and y < Y_MIN_POS + 1 uncorrected (mm)
MARLIN_BAND_MM = 1.0


def marlin_skew(
    factors: dict[str, float], r: np.ndarray, travel_mm: dict[str, tuple[float, float]]
) -> np.ndarray:
    """What Marlin's ``skew()`` (planner.h, SKEW_CORRECTION) does to target(s) r (mm),
    with X/Y_MIN_POS and X/Y_MAX_POS = ``travel_mm``: the transform of
    :func:`~orthod.machine.transform.skew_transform` where x ≥ MIN_POS + 1 and
    y ≥ MIN_POS + 1 (both ≤ MAX_POS) and the result stays within [MIN_POS,
    MAX_POS]; the point unchanged elsewhere."""
    r = np.atleast_2d(np.asarray(r, dtype=float))
    (x0, x1), (y0, y1) = travel_mm["x"], travel_mm["y"]
    s = skew_transform(factors, r)
    inside = (
        (r[:, 0] >= x0 + MARLIN_BAND_MM)
        & (r[:, 0] <= x1)
        & (r[:, 1] >= y0 + MARLIN_BAND_MM)
        & (r[:, 1] <= y1)
        & (s[:, 0] >= x0)
        & (s[:, 0] <= x1)
        & (s[:, 1] >= y0)
        & (s[:, 1] <= y1)
    )
    return np.where(inside[:, None], s, r)


def _marlin_points(travel_mm: dict[str, tuple[float, float]]) -> np.ndarray:
    """Where Marlin's piecewise transform is worst over the travel: a 21-point grid
    per axis plus both sides of the MIN_POS + 1 band edges (on each piece the
    error is linear, so its largest value is at a piece's corners)."""
    axes = []
    for a in "xyz":
        lo, hi = travel_mm[a]
        ticks = set(np.linspace(lo, hi, 21).tolist())
        if a in "xy":
            edge = lo + MARLIN_BAND_MM
            ticks |= {v for v in (np.nextafter(edge, lo), edge) if lo <= v <= hi}
        axes.append(sorted(ticks))
    return np.array(list(product(*axes)), dtype=float)


def marlin(comp: RunCompensation) -> str:
    f = comp.factors()
    printed = {p: float(f"{getattr(f, p):.9f}") for p in PAIRS}
    travel = comp.travel_mm
    if travel is None:
        comp.travel_corners()  # raises the error naming the missing travel
        raise AssertionError("unreachable")
    points = _marlin_points(dict(travel))

    def worst_um(factors: dict[str, float]) -> float:
        diff = marlin_skew(factors, points, dict(travel)) - comp.command_for(points)
        return float(np.max(np.linalg.norm(diff, axis=1)) * 1000.0)

    plain = comp.residual_um(lambda r: skew_transform(printed, r))
    residual = worst_um(printed)
    no_z = {**printed, "xz": 0.0, "yz": 0.0}
    without_z = worst_um(no_z)
    without_z_plain = comp.residual_um(lambda r: skew_transform(no_z, r))
    (x0, _), (y0, _) = travel["x"], travel["y"]
    out = _header(comp, ";", "Marlin skew correction (M852)")
    out += _factor_lines(comp, ";")
    out.append(
        _residual_line(comp, ";", residual)
        + f", Marlin's uncorrected band included ({plain:.3f} µm outside it)"
    )
    out += [
        "; Marlin's limits (planner.h, skew()): with X_MIN_POS, Y_MIN_POS = the travel's",
        f"; minimum ({x0:g}, {y0:g}) mm, points with x < {x0 + MARLIN_BAND_MM:g} mm or "
        f"y < {y0 + MARLIN_BAND_MM:g} mm (MIN_POS + 1),",
        "; or whose corrected x, y would leave [MIN_POS, MAX_POS], are NOT corrected (counted",
        "; in the residual above).",
        "; Keep the work above MIN_POS + 1 mm in X and Y, or set X_MIN_POS/Y_MIN_POS 1 mm lower.",
        "; needs SKEW_CORRECTION and SKEW_CORRECTION_GCODE in Configuration.h; J and K (XZ, YZ)",
        "; are silently ignored without SKEW_CORRECTION_FOR_Z: then the residual is "
        f"{without_z:.3f} µm ({without_z_plain:.3f} µm outside the band).",
        "; M500 needs EEPROM_SETTINGS. G21 first: Marlin reads M852's values as lengths, and",
        "; under G20 (inches) they would be scaled by 25.4.",
        "G21",
        f"M852 I{printed['xy']:.9f} J{printed['xz']:.9f} K{printed['yz']:.9f}",
        "M500",
    ]
    return "\n".join(out) + "\n"


def rrf(comp: RunCompensation, square_mm: float) -> str:
    f = comp.factors()
    s = square_mm
    fns: dict[str, Callable[[float, float, float], float]] = {
        "X": lambda xy, xz, yz: -xy * s,
        "Y": lambda xy, xz, yz: -yz * s,
        "Z": lambda xy, xz, yz: -(xz - xy * yz) * s,
    }
    values = {k: fn(f.xy, f.xz, f.yz) for k, fn in fns.items()}
    printed = {k: float(f"{v:.6f}") for k, v in values.items()}
    tangents = {"xy": printed["X"] / s, "yz": printed["Y"] / s, "xz": printed["Z"] / s}
    residual = comp.residual_um(lambda r: rrf_transform(tangents, r))
    out = _header(comp, ";", "RepRapFirmware axis skew compensation (M556)")
    out += _factor_lines(comp, ";")
    out.append(
        f"; M556 in RRF's convention: deviation in mm over S = {s:g} mm, positive = obtuse; "
        "X is XY, Y is YZ, Z is XZ"
    )
    for key, pair in (("X", "xy"), ("Y", "yz"), ("Z", "xz")):
        unc = comp.propagate(fns[key])
        pm = "(uncertainty not available)" if unc is None else f"± {unc[1]:.6f} mm (U, k = 2)"
        out.append(f";   {key} ({pair}) = {printed[key]:+.6f} mm {pm}")
    out.append(_residual_line(comp, ";", residual))
    out.append(
        "; P0: the XY correction on X, as computed here (RRF 3.2 and later keep an earlier M556 P1,"
    )
    out.append("; which puts it on Y, until told otherwise; earlier versions ignore P)")
    out.append("; put it in config.g (after M669 / the axis setup)")
    out.append(f"M556 S{s:g} X{printed['X']:.6f} Y{printed['Y']:.6f} Z{printed['Z']:.6f} P0")
    return "\n".join(out) + "\n"


def matrix(comp: RunCompensation) -> str:
    f = comp.factors()
    doc = {
        "schema": "orthod.machine/1",
        "run": comp.run,
        "source": str(comp.source),
        "frame": "O-XGH (docs/reference.md §3): command q = o + C·(r − o); true position = M·q",
        "C": comp.matrix.tolist(),
        "M": comp.axes.tolist(),
        "axis_angles_deg": comp.axis_angles_deg(),
        "factors": f.as_dict(),
        "factors_u": f.u,
        "factors_U": f.U,
        "k": f.k,
        "residual_um": comp.residual_um(lambda r: comp.command_for(r)),
        "travel_mm": None
        if comp.travel_mm is None
        else {a: list(v) for a, v in comp.travel_mm.items()},
    }
    if f.note:
        doc["note"] = f.note
    return json.dumps(doc, indent=2, ensure_ascii=False) + "\n"


#: the side of the virtual square an export may use, mm
SQUARE_MM_RANGE = (1.0, 10_000.0)


def export_text(comp: RunCompensation, fmt: str, square_mm: float = 100.0) -> str:
    """The text ``orthod export`` prints for one format."""
    # the lengths are printed to a fixed number of decimals: a square of 1e-320 mm
    # (or 1e300) leaves no digits of the skew in them, or overflows the arithmetic
    if not (np.isfinite(square_mm) and SQUARE_MM_RANGE[0] <= square_mm <= SQUARE_MM_RANGE[1]):
        raise UserInputError(
            f"--square-mm: {square_mm:g} is not a side of {SQUARE_MM_RANGE[0]:g} to "
            f"{SQUARE_MM_RANGE[1]:g} mm"
        )
    if fmt == "klipper":
        return klipper(comp, square_mm)
    if fmt == "marlin":
        return marlin(comp)
    if fmt == "rrf":
        return rrf(comp, square_mm)
    if fmt == "matrix":
        return matrix(comp)
    raise UserInputError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
