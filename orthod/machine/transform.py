"""One implementation of a run's compensation: r ↦ o + C·(r − o), and its skew factors.

Frames (docs/reference.md §3, §9): the measured stage maps a command q (stage coordinates
from machine zero, mm) to the true position M·q in the orthogonal frame
O-XGH; M is upper triangular with a positive diagonal, its columns the stage
axis unit vectors, and C = M⁻¹. A target r in O-XGH is reached by the command
o + C·(r − o): the point o (``origin``, default machine zero) stays where it
is and everything about it is square.

Controllers that correct skew use three factors and the transform

    x_cmd = x − y·xy − z·(xz − xy·yz);   y_cmd = y − z·yz;   z_cmd = z

(Klipper ``skew_correction``, Marlin ``planner.h``), which equals C·r with
xy = M₁₂/M₂₂, xz = M₁₃/M₃₃, yz = M₂₃/M₃₃ except for C's diagonal (1/sin of the
angles: second order, reported by ``export`` as the residual).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers.base import AXES
from orthod import safe_read
from orthod.errors import UserInputError
from orthod.estimate.angles import pair_name
from orthod.estimate.correction_matrix import MAX_CONDITION
from orthod.estimate.results import read_results_json

PAIRS = ("xy", "xz", "yz")


@dataclass(frozen=True)
class SkewFactors:
    """xy, xz, yz (dimensionless) with their standard (``u``) and expanded (``U``,
    coverage ``k``) uncertainties; ``None`` where the run does not give them."""

    xy: float
    xz: float
    yz: float
    u: dict[str, float] | None
    U: dict[str, float] | None
    k: float
    note: str = ""

    def as_dict(self) -> dict[str, float]:
        return {"xy": self.xy, "xz": self.xz, "yz": self.yz}


@dataclass(frozen=True)
class RunCompensation:
    """The compensation of one run, as its results.json holds it."""

    run: str  # the run directory's name (the daemon's run id)
    source: Path  # results.json it came from
    matrix: np.ndarray  # C (3, 3): O-XGH target → stage command
    axes: np.ndarray  # M (3, 3): stage axis unit vectors (columns) in O-XGH
    travel_mm: dict[str, tuple[float, float]] | None  # the run's bench travel
    bench: str | None  # the run's bench name
    axis_u_deg: dict[str, float] | None  # standard uncertainty of each axis-pair angle
    axis_U_deg: dict[str, float] | None  # its expanded uncertainty
    k: float = 2.0

    def command_for(self, target_mm: np.ndarray, origin_mm: np.ndarray | None = None) -> np.ndarray:
        """Stage command(s) o + C·(r − o) for target(s) r in O-XGH (mm; (3,) or (N, 3))."""
        r = np.asarray(target_mm, dtype=float)
        if origin_mm is None:
            return np.asarray(r @ self.matrix.T)
        o = np.asarray(origin_mm, dtype=float)
        return np.asarray(o + (r - o) @ self.matrix.T)

    def true_position(self, command_mm: np.ndarray) -> np.ndarray:
        """Where the measured stage puts command(s) q: M·q in O-XGH (mm)."""
        return np.asarray(np.asarray(command_mm, dtype=float) @ self.axes.T)

    def axis_angles_deg(self) -> dict[str, float]:
        """Included angles of the stage axes implied by M (deg)."""
        m = self.axes
        out = {}
        for pair in PAIRS:
            i, j = AXES.index(pair[0]), AXES.index(pair[1])
            cos = float(m[:, i] @ m[:, j] / (np.linalg.norm(m[:, i]) * np.linalg.norm(m[:, j])))
            out[pair] = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
        return out

    def factors(self) -> SkewFactors:
        """xy = M₁₂/M₂₂, xz = M₁₃/M₃₃, yz = M₂₃/M₃₃, uncertainties propagated from
        the run's angle uncertainties (linear, the three angles independent)."""
        f = _factors_from_axes(self.axes)
        found = [self.propagate(lambda *v, i=i: v[i]) for i in range(3)]
        parts = [p for p in found if p is not None]
        if len(parts) < len(found):
            return SkewFactors(
                *f,
                u=None,
                U=None,
                k=self.k,
                note="no uncertainty: the run's trajectories are not along the stage axes",
            )
        return SkewFactors(
            *f,
            u={pair: p[0] for pair, p in zip(PAIRS, parts, strict=True)},
            U={pair: p[1] for pair, p in zip(PAIRS, parts, strict=True)},
            k=self.k,
        )

    def propagate(self, fn: Callable[[float, float, float], float]) -> tuple[float, float] | None:
        """(u, U) of a scalar function of the factors (xy, xz, yz), from the axis-angle
        uncertainties (linear, independent angles); None where the run gives none."""
        if self.axis_u_deg is None or self.axis_U_deg is None:
            return None
        angles = self.axis_angles_deg()
        theta = np.radians([angles[p] for p in PAIRS])
        h = 1e-7
        grad = np.zeros(3)
        for j in range(3):
            step = np.zeros(3)
            step[j] = h
            hi = fn(*_factors_from_axes(axes_from_angles(theta + step)))
            lo = fn(*_factors_from_axes(axes_from_angles(theta - step)))
            grad[j] = (hi - lo) / (2 * h)
        u = np.radians([self.axis_u_deg[p] for p in PAIRS])
        big_u = np.radians([self.axis_U_deg[p] for p in PAIRS])
        return float(np.sqrt(grad**2 @ u**2)), float(np.sqrt(grad**2 @ big_u**2))

    def travel_corners(self) -> np.ndarray:
        """The 8 corners of the run's travel box (mm), where a linear error is largest."""
        if self.travel_mm is None:
            raise UserInputError(
                f"{self.source.parent / 'campaign.yaml'}: the run records no bench travel "
                "(bench.stage.travel_mm or bench.sim.stage.travel_mm)"
            )
        return np.array(list(product(*(self.travel_mm[a] for a in AXES))), dtype=float)

    def residual_um(self, transform: Callable[[np.ndarray], np.ndarray]) -> float:
        """Largest |transform(r) − C·r| over the run's travel, in µm.

        The difference of two linear maps is linear, so its largest norm over
        the travel box is reached at a corner.
        """
        corners = self.travel_corners()
        diff = transform(corners) - self.command_for(corners)
        return float(np.max(np.linalg.norm(diff, axis=1)) * 1000.0)


def _factors_from_axes(m: np.ndarray) -> tuple[float, float, float]:
    return (float(m[0, 1] / m[1, 1]), float(m[0, 2] / m[2, 2]), float(m[1, 2] / m[2, 2]))


def axes_from_angles(theta_rad: np.ndarray) -> np.ndarray:
    """M for axis angles (xy, xz, yz) in rad: X along X, Y in the XG plane (+G), Z on +H."""
    a, b, c = (float(v) for v in theta_rad)
    zy = (math.cos(c) - math.cos(a) * math.cos(b)) / math.sin(a)
    zz = math.sqrt(max(1.0 - math.cos(b) ** 2 - zy**2, 0.0))
    return np.array(
        [[1.0, math.cos(a), math.cos(b)], [0.0, math.sin(a), zy], [0.0, 0.0, zz]], dtype=float
    )


# -- the controllers' own transforms (what the firmware does with the numbers) --
def skew_transform(factors: dict[str, float], r: np.ndarray) -> np.ndarray:
    """Klipper's and Marlin's skew correction of target(s) r (mm), docs/reference.md §9."""
    r = np.asarray(r, dtype=float)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    xy, xz, yz = factors["xy"], factors["xz"], factors["yz"]
    return np.stack([x - y * xy - z * (xz - xy * yz), y - z * yz, z], axis=-1)


def rrf_transform(tangents: dict[str, float], r: np.ndarray) -> np.ndarray:
    """RepRapFirmware's axis compensation (M556, XY correction on X): user → machine,
    x += tanXY·y + tanXZ·z, y += tanYZ·z, each from the user's coordinates."""
    r = np.asarray(r, dtype=float)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    return np.stack(
        [x + tangents["xy"] * y + tangents["xz"] * z, y + tangents["yz"] * z, z], axis=-1
    )


def skew_factor_from_lengths(ac: float, bd: float, ad: float) -> float:
    """The skew factor cot(A) of a parallelogram ABCD from its diagonals AC, BD
    and its side AD (mm) — what Klipper's skew_correction and Marlin's M852
    take from a printed calibration square.

    Put A at the origin and D on the first axis, D = (AD, 0), and let the
    side AB leave A at the angle A: B = (s, h) with s = AB·cos A (how far B
    is sheared along AD) and h = AB·sin A (the height over AD); C = B + D.
    Then AC² = (AD + s)² + h² and BD² = (AD − s)² + h², whose difference is
    AC² − BD² = 4·AD·s, so

        s = (AC² − BD²) / (4·AD),

    and whose sum is 2·(AD² + s² + h²), so

        h² = (AC² + BD²)/2 − AD² − s².

    The factor is the shear per unit height, cot A = s / h: 0 for a square,
    positive when AC > BD (the angle at A acute). ValueError when the lengths
    close no parallelogram (h² ≤ 0, or AD ≤ 0).
    """
    if not ad > 0:
        raise ValueError(f"side AD = {ad} mm: no parallelogram")
    s = (ac * ac - bd * bd) / (4.0 * ad)
    h2 = (ac * ac + bd * bd) / 2.0 - ad * ad - s * s
    if not h2 > 0:
        raise ValueError(f"AC = {ac}, BD = {bd}, AD = {ad} mm close no parallelogram")
    return s / math.sqrt(h2)


# -- loading -------------------------------------------------------------------
def _matrix(value: Any, what: str, where: Path) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UserInputError(f"{where}: {what} is not a 3×3 matrix of numbers") from None
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise UserInputError(f"{where}: {what} is not a 3×3 matrix of finite numbers")
    return m


def load_compensation(run_dir: str | Path) -> RunCompensation:
    """A run's compensation from its results.json (a run directory, or the file).

    Bad input (missing file, no compensation, a matrix that is not C of an
    upper-triangular M with a positive diagonal) is a UserInputError (exit 2)
    naming the file.
    """
    path = Path(run_dir)
    results = path if safe_read.is_file(path) else path / "results.json"
    run_path = results.parent
    if not safe_read.exists(results):
        why = (
            "no such run directory" if not safe_read.exists(run_path) else "it has no results.json"
        )
        raise UserInputError(
            f"{results}: cannot load the compensation ({why}); give a run directory of a "
            "completed run"
        )
    doc = read_results_json(results)  # bounded, and every field it reads has its type
    comp = doc.get("compensation")
    if not isinstance(comp, dict) or comp.get("matrix") is None:
        why = comp.get("reason", "none was computed") if isinstance(comp, dict) else "missing"
        raise UserInputError(f"{results}: compensation: the run has no compensation ({why})")
    c = _matrix(comp["matrix"], "compensation.matrix", results)
    m = (
        _matrix(comp["axes"], "compensation.axes", results)
        if comp.get("axes") is not None
        else np.linalg.inv(c)
    )
    if np.any(np.abs(np.tril(m, -1)) > 1e-12) or np.any(np.diag(m) <= 0):
        raise UserInputError(
            f"{results}: compensation.axes is not upper triangular with a positive diagonal "
            "(docs/reference.md §3: O-XGH shares X and the XY plane with the stage)"
        )
    cond = float(np.linalg.cond(c))
    if not cond <= MAX_CONDITION:
        # a real stage's C is near the identity; 1e300 on its diagonal is no measurement
        raise UserInputError(
            f"{results}: compensation.matrix has condition number {cond:.3g} (more than "
            f"{MAX_CONDITION:g}): not the compensation of a measured stage"
        )
    if not np.allclose(m @ c, np.eye(3), atol=1e-9):
        raise UserInputError(f"{results}: compensation.matrix is not the inverse of .axes")
    run_id = (doc.get("run") or {}).get("dir") if isinstance(doc.get("run"), dict) else None
    travel, bench = _bench_travel(run_path)
    try:
        u, big_u, k = _axis_uncertainties(doc)
    except (TypeError, ValueError, AttributeError) as exc:
        raise UserInputError(
            f"{results}: the angles' uncertainties cannot be read ({exc})"
        ) from None
    return RunCompensation(
        run=str(run_id or run_path.name),
        source=results,
        matrix=c,
        axes=m,
        travel_mm=travel,
        bench=bench,
        axis_u_deg=u,
        axis_U_deg=big_u,
        k=k,
    )


def _bench_travel(run_path: Path) -> tuple[dict[str, tuple[float, float]] | None, str | None]:
    """The travel of the bench the run was made on (its campaign.yaml), if recorded."""
    travel, name, _ = bench_travel_of_run(run_path)
    return travel, name


def bench_travel_of_run(
    run_path: Path,
) -> tuple[dict[str, tuple[float, float]] | None, str | None, str]:
    """(travel, bench name, "") of the bench a run was made on, from its campaign.yaml;
    (None, None, why not) when it has none or it does not hold a valid bench.

    The transform itself needs no travel; what checks a rewritten program against
    the stage (``orthod compensate``) must know why it has none.
    """
    from orthod.config import BenchConfig

    campaign = run_path / "campaign.yaml"
    if not safe_read.exists(campaign):
        return None, None, f"{campaign} is missing"
    try:
        data = yaml.safe_load(safe_read.read_text(campaign, "settings"))
        bench = BenchConfig.model_validate(data["bench"])
    except safe_read.UnreadableFile as exc:
        return None, None, str(exc)
    except (yaml.YAMLError, TypeError, KeyError, ValueError) as exc:
        return None, None, f"{campaign} holds no valid bench ({type(exc).__name__})"
    travel = bench.travel_mm  # None: the controller's own box, not recorded in the file
    if travel is None:
        return None, bench.name, f"bench {bench.name!r} gives no travel_mm (its controller's box)"
    return dict(travel), bench.name, ""


def _axis_uncertainties(
    doc: dict[str, Any],
) -> tuple[dict[str, float] | None, dict[str, float] | None, float]:
    """u and U of each stage-axis pair angle, where the run's trajectories run along
    the stage axes (one each); otherwise none (the measured pairs are other lines)."""
    lines = doc.get("lines") or {}
    angles = doc.get("angles") or {}
    along: dict[str, str] = {}
    for name, line in lines.items():
        d = np.asarray(line.get("stage_direction") or [np.nan] * 3, dtype=float)
        for i, axis in enumerate(AXES):
            if np.allclose(d, np.eye(3)[i], atol=1e-6):
                along.setdefault(axis, name)
    if len(along) < 3:
        return None, None, 2.0
    u: dict[str, float] = {}
    big_u: dict[str, float] = {}
    k = 2.0
    for pair in PAIRS:
        a, b = along[pair[0]], along[pair[1]]
        rec = angles.get(pair_name(a, b)) or angles.get(pair_name(b, a))
        if not isinstance(rec, dict) or "u_deg" not in rec or "U_deg" not in rec:
            return None, None, 2.0
        u[pair], big_u[pair] = float(rec["u_deg"]), float(rec["U_deg"])
        k = float(rec.get("k", 2))
    return u, big_u, k
