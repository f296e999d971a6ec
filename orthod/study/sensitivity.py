"""Simulation studies of ``orthod simulate`` (docs/reference.md §7): the study files and runners.

``sensitivity`` is the paper's Section 4.2 model exactly. Frame Q-UVW, mm,
deg. The gauge block is a cuboid L × W × H with vertices P1…P8 (eq. 13,
relative to P6): P1 (0,W,H), P2 (0,0,H), P3 (L,0,H), P4 (L,W,H), P5 (0,W,0),
P6 (0,0,0), P7 (L,0,0), P8 (L,W,0); it is rotated about P6 by

    R = Rw(θw)·Rv(θv)·Ru(θu)

(active, right-handed rotations about U, V, W; the paper's eq. 14 prints
the product in the opposite order, which does not reproduce its Tables 2
and 3 — this order reproduces every printed digit). Sensor A sits at
M_A = (L + L0, W/2, H/2) and looks along direction cosines (α_a, β_a, γ_a)
at face Plane3487 (the +U face), B at M_B = (L/2, W + L0, H/2) at Plane1584
(+V), C at M_C = (L/2, W/2, H + L0) at Plane1234 (+W). The block, P6 at each
trajectory point s = step·n·n_traj (n = 1…N), translates; a sensor's reading
is the coordinate of its beam's intersection with its face on its own axis:
u of N_A, v of N_B, w of N_C (eq. 16). The readings are fitted by the
estimator (TLS, no rejection) and the included angles compared with those of
the trajectory directions; ``calibrated`` repeats the fit with the
encoder-referenced scale calibration, the known travel step × n along each
trajectory standing for the encoder.

``monte-carlo`` (:mod:`orthod.study.monte_carlo`) runs a campaign many
times on a simulated bench given by its own ``SimConfig`` and analyses every
run as ``orthod run`` would: bias, spread and 95 % error of each angle and
the coverage of the reported expanded uncertainty.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, RootModel, field_validator

from orthod.config import MAX_TOTAL_POINTS, MAX_TRAJECTORIES, AnalysisConfig, read_yaml
from orthod.errors import ConfigError
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.angles import pairs
from orthod.estimate.batch import angles_between
from orthod.settings_files import LineMap
from orthod.study.monte_carlo import MonteCarloStudy, campaign_errors, run_monte_carlo, summarize
from sim_backends.bench import rotation_matrix

__all__ = [
    "MonteCarloStudy",
    "SensitivityStudy",
    "StudyFile",
    "campaign_errors",
    "load_study",
    "run_study",
    "study_schema",
    "summarize",
]

Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    # inf and nan are not settings
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _unit_from_angles(angles_deg: Vec3) -> np.ndarray:
    """Unit vector of direction angles (α, β, γ) deg (normalised: printed angles round)."""
    v = np.cos(np.radians(np.asarray(angles_deg, dtype=float)))
    return np.asarray(v / np.linalg.norm(v))


def _check_direction_angles(v: Vec3) -> Vec3:
    c = np.cos(np.radians(np.asarray(v, dtype=float)))
    norm2 = float(c @ c)
    if not 0.98 < norm2 < 1.02:
        raise ValueError(
            f"direction angles {list(v)} are not those of a unit vector "
            f"(Σcos² = {norm2:.4f}, should be 1)"
        )
    return v


# The rotation convention that reproduces the paper's Tables 2–3 is the
# simulated bench's own (sim_backends.bench.rotation_matrix): R = Rw·Rv·Ru.
rotation_uvw = rotation_matrix


# -- sensitivity ---------------------------------------------------------------
class SensorAngles(_Strict):
    a: Vec3 = Field(description="direction angles (α, β, γ) of sensor A's beam, deg")
    b: Vec3 = Field(description="direction angles of sensor B's beam, deg")
    c: Vec3 = Field(description="direction angles of sensor C's beam, deg")

    @field_validator("a", "b", "c")
    @classmethod
    def _unit(cls, v: Vec3) -> Vec3:
        return _check_direction_angles(v)


class SensitivityCase(_Strict):
    name: str
    gauge_rotation_deg: Vec3 = Field(description="θu, θv, θw of the block about P6, deg")
    sensor_direction_angles_deg: SensorAngles
    trajectory_direction_angles_deg: dict[str, Vec3] = Field(
        description="direction angles of each trajectory, deg, in campaign order (x, y, z)"
    )
    step_mm: float = Field(0.2, gt=0)
    points: int = Field(25, ge=3, le=10_000)

    @field_validator("trajectory_direction_angles_deg")
    @classmethod
    def _trajs(cls, v: dict[str, Vec3]) -> dict[str, Vec3]:
        if len(v) < 2:
            raise ValueError("at least two trajectories are needed for an angle")
        if len(v) > MAX_TRAJECTORIES:
            # the pairs grow as the square of the trajectories
            raise ValueError(f"{len(v)} trajectories: at most {MAX_TRAJECTORIES} in one case")
        for t in v.values():
            _check_direction_angles(t)
        return v


class SensitivityStudy(_Strict):
    study: Literal["sensitivity"]
    gauge_block_mm: Vec3 = Field(description="L, W, H of the cuboid block, mm")
    sensor_offset_mm: float = Field(50.0, gt=0, description="L0 of the sensor mount points")
    block_reference_mm: Vec3 = Field((0.0, 0.0, 0.0), description="s_p6, mm")
    cases: list[SensitivityCase] = Field(min_length=1)

    @field_validator("gauge_block_mm")
    @classmethod
    def _size(cls, v: Vec3) -> Vec3:
        if min(v) <= 0:
            raise ValueError("every side must be positive")
        return v

    @field_validator("cases")
    @classmethod
    def _bounded(cls, v: list[SensitivityCase]) -> list[SensitivityCase]:
        total = sum(len(c.trajectory_direction_angles_deg) * c.points for c in v)
        if total > MAX_TOTAL_POINTS:
            raise ValueError(
                f"{total} simulated points over all cases: at most {MAX_TOTAL_POINTS} "
                "(as in a campaign)"
            )
        return v


def _vertices(size: Vec3, p6: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """P1…P8 (rows) after the rotation about P6 (eqs. 13–14, rotation order above)."""
    lg, wd, ht = size
    rel = np.array(
        [
            [0, 0, lg, lg, 0, 0, lg, lg],
            [wd, 0, 0, wd, wd, 0, 0, wd],
            [ht, ht, ht, ht, 0, 0, 0, 0],
        ],
        dtype=float,
    ).T
    return np.asarray(rel @ rot.T + p6)


def _plane_normal(p: np.ndarray, a: int, b: int, c: int) -> np.ndarray:
    """(P_a − P_c) × (P_b − P_c), 1-based vertex numbers (eq. 15)."""
    return np.cross(p[a - 1] - p[c - 1], p[b - 1] - p[c - 1])


def sensitivity_readings(study: SensitivityStudy, case: SensitivityCase) -> dict[str, np.ndarray]:
    """The readings (u_a, v_b, w_c) of every point of every trajectory, mm."""
    size = study.gauge_block_mm
    lg, wd, ht = size
    l0 = study.sensor_offset_mm
    p6 = np.asarray(study.block_reference_mm, dtype=float)
    verts = _vertices(size, p6, rotation_uvw(case.gauge_rotation_deg))
    faces = (  # (normal by eq. 15, a vertex on the face)
        (_plane_normal(verts, 7, 4, 8), verts[2]),  # Plane3487, +U
        (_plane_normal(verts, 4, 5, 8), verts[0]),  # Plane1584, +V
        (_plane_normal(verts, 4, 2, 1), verts[0]),  # Plane1234, +W
    )
    mounts = (
        np.array([lg + l0, wd / 2, ht / 2]) + p6,
        np.array([lg / 2, wd + l0, ht / 2]) + p6,
        np.array([lg / 2, wd / 2, ht + l0]) + p6,
    )
    sa = case.sensor_direction_angles_deg
    beams = [_unit_from_angles(x) for x in (sa.a, sa.b, sa.c)]
    out: dict[str, np.ndarray] = {}
    n = np.arange(1, case.points + 1, dtype=float)
    for name, angles in case.trajectory_direction_angles_deg.items():
        shift = case.step_mm * n[:, None] * _unit_from_angles(angles)  # (N, 3)
        readings = np.empty((case.points, 3))
        for i, ((normal, on_face), mount, beam) in enumerate(
            zip(faces, mounts, beams, strict=True)
        ):
            t = ((on_face + shift - mount) @ normal) / (beam @ normal)
            readings[:, i] = mount[i] + t * beam[i]
        out[name] = readings
    return out


def run_sensitivity_case(study: SensitivityStudy, case: SensitivityCase) -> dict[str, Any]:
    readings = sensitivity_readings(study, case)
    names = list(readings)
    dirs = np.array([_unit_from_angles(a) for a in case.trajectory_direction_angles_deg.values()])
    true = dict(
        zip([p for _, _, p in pairs(names)], np.degrees(angles_between(dirs)).tolist(), strict=True)
    )
    trajs = []
    idx = np.arange(1, case.points + 1)
    for j, name in enumerate(names):
        # the known travel stands for the encoder: trajectory j runs along stage axis j
        enc = np.zeros((case.points, 3))
        enc[:, min(j, 2)] = case.step_mm * idx
        trajs.append(TrajectorySamples(name=name, index=idx, cmd=enc, enc=enc, s=readings[name]))
    plain = analyze(trajs, AnalysisConfig(outliers={"method": "none"}, scale_calibration="none"))
    rec: dict[str, Any] = {
        "name": case.name,
        "true_deg": true,
        "measured_deg": {p: a.angle_deg for p, a in plain.angles.items()},
    }
    rec["delta_deg"] = {p: rec["measured_deg"][p] - true[p] for p in true}
    rec["fitted_direction_angles_deg"] = {n: plain.lines[n].direction_angles_deg for n in names}
    if len(names) == 3:
        cal = analyze(
            trajs, AnalysisConfig(outliers={"method": "none"}, scale_calibration="encoder")
        )
        measured = {p: a.angle_deg for p, a in cal.angles.items()}
        assert cal.calibration is not None  # scale_calibration: encoder raises otherwise
        rec["calibrated"] = {
            "measured_deg": measured,
            "delta_deg": {p: measured[p] - true[p] for p in true},
            "fitted_direction_angles_deg": {n: cal.lines[n].direction_angles_deg for n in names},
            "scale_factors": cal.calibration.scale_factors,
        }
    else:
        rec["calibrated"] = None
    return rec


def run_sensitivity(study: SensitivityStudy) -> dict[str, Any]:
    return {"study": "sensitivity", "cases": [run_sensitivity_case(study, c) for c in study.cases]}


# -- the study file ------------------------------------------------------------
StudyUnion = Annotated[SensitivityStudy | MonteCarloStudy, Field(discriminator="study")]


class StudyFile(RootModel[StudyUnion]):
    """A study file of ``orthod simulate`` (docs/reference.md §7); ``orthod schema study`` prints its schema."""


STUDY_KINDS = ("sensitivity", "monte-carlo")


def study_schema() -> dict[str, Any]:
    return StudyFile.model_json_schema()


def load_study(path: str | Path) -> SensitivityStudy | MonteCarloStudy:
    """Read and validate a study file; every problem is a ConfigError naming the field."""
    p = Path(path)
    data, lines = read_yaml(p)
    if not isinstance(data, dict):
        raise ConfigError(str(p), [("", 1, "expected a mapping of keys at the top level")])
    kind = data.get("study")
    if kind not in STUDY_KINDS:
        reason = (
            "required: the kind of study"
            if kind is None
            else f"unknown study {kind!r} (known: {', '.join(STUDY_KINDS)})"
        )
        raise ConfigError(str(p), [("study", lines.get(("study",)), reason)])
    model: type[SensitivityStudy | MonteCarloStudy] = (
        SensitivityStudy if kind == "sensitivity" else MonteCarloStudy
    )
    if kind == "monte-carlo":
        _refuse_old_keys(p, data, lines)
        base: dict[str, Any] = {}
        if data.get("campaign") is not None:
            base = _defaults_from_campaign(p, data["campaign"], lines)
        if data.get("bench") is not None:
            base = _merge(base, _defaults_from_bench(p, data["bench"], lines))
        data = _merge(base, data)
    from orthod.settings_files import validate_section

    study: SensitivityStudy | MonteCarloStudy = validate_section(model, data, p, lines)
    return study


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``, mapping by mapping."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


#: keys of the study file before it took the bench's own sim: mapping → where they went
_MOVED_KEYS = {
    "stage": "sim.stage",
    "sensors": "sim.sensors (fixed tilts: sim.sensors.tilt_deg; spreads: vary.sensor_tilt_deg)",
    "gauge_block": "sim.gauge_block (spreads: vary.block_rotation_deg)",
    "encoders": "sim.encoders",
    "samples_per_point": "acquisition.samples_per_point",
}


def _refuse_old_keys(path: Path, data: dict[str, Any], lines: LineMap) -> None:
    problems = [
        (key, lines.get((key,)), f"moved: the simulated bench is now {where}")
        for key, where in _MOVED_KEYS.items()
        if key in data
    ]
    if problems:
        raise ConfigError(str(path), problems)


def _sim_of(
    study_path: Path, field: str, line: int | None, bench: Any, where: Path
) -> dict[str, Any]:
    if bench is None or bench.sim is None:
        raise ConfigError(
            str(study_path),
            [(field, line, f"{where}: its bench is not simulated (no sim: mapping)")],
        )
    out: dict[str, Any] = {"sim": bench.sim.model_dump(mode="json", exclude_none=True)}
    if bench.sample_period_s != bench.sim.sensors.sample_period_s:
        # the bench file forces another read spacing than its module's period
        out["read_period_s"] = bench.sample_period_s
    return out


def _named_file(study_path: Path, field: str, value: Any, line: int | None) -> Path:
    """The existing file the study's ``field`` (bench, campaign) names, relative to the study."""
    if not isinstance(value, str):
        raise ConfigError(str(study_path), [(field, line, f"a {field} file path")])
    try:
        path = (study_path.parent / value).resolve()
    except ValueError:
        raise ConfigError(str(study_path), [(field, line, "a path with a NUL byte")]) from None
    except (OSError, RuntimeError):
        raise ConfigError(str(study_path), [(field, line, "a loop of symbolic links")]) from None
    if not path.exists():
        raise ConfigError(str(study_path), [(field, line, f"{field} file {path} not found")])
    return path


def _defaults_from_bench(study_path: Path, bench: Any, lines: LineMap) -> dict[str, Any]:
    """A Monte Carlo study of a given simulated bench."""
    from orthod.config import load_bench

    line = lines.get(("bench",))
    path = _named_file(study_path, "bench", bench, line)
    return _sim_of(study_path, "bench", line, load_bench(path), path)


def _defaults_from_campaign(study_path: Path, campaign: Any, lines: LineMap) -> dict[str, Any]:
    """A Monte Carlo study of a given campaign on its simulated bench."""
    from orthod.config import load_campaign

    line = lines.get(("campaign",))
    path = _named_file(study_path, "campaign", campaign, line)
    loaded = load_campaign(path)
    out = _sim_of(study_path, "campaign", line, loaded.bench, path)
    c = loaded.campaign
    out.update(
        {
            "trajectories": [t.model_dump(mode="json", exclude_none=True) for t in c.trajectories],
            "acquisition": c.acquisition.model_dump(mode="json"),
            "analysis": c.analysis.model_dump(mode="json"),
        }
    )
    return out


def run_study(study: SensitivityStudy | MonteCarloStudy) -> dict[str, Any]:
    if isinstance(study, SensitivityStudy):
        return run_sensitivity(study)
    return run_monte_carlo(study)
