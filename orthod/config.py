"""Campaign, bench and analysis files (docs/reference.md §5): pydantic models and loading.

Every problem with a file becomes one :class:`orthod.errors.ConfigError`
naming the file, the field path, the line where YAML knows it, and the
reason; unknown keys are errors everywhere.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    SerializerFunctionWrapHandler,
    ValidationError,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError

from drivers.config import KNOWN_DRIVERS as KNOWN_DRIVERS
from drivers.config import BusConfig, EncodersConfig, SensorsConfig, StageConfig
from drivers.settings import StageSettings
from orthod.errors import ConfigError
from orthod.estimate.angles import pair_name

# The analysis models live with the estimator, which imports no device code;
# re-exported here for the files' loaders and for callers.
from orthod.estimate.settings import AnalysisConfig as AnalysisConfig
from orthod.estimate.settings import ArtifactConfig as ArtifactConfig
from orthod.estimate.settings import EncoderBudgetConfig as EncoderBudgetConfig
from orthod.estimate.settings import OutlierConfig as OutlierConfig
from orthod.estimate.settings import SensorBudgetConfig as SensorBudgetConfig
from orthod.estimate.settings import UncertaintyConfig as UncertaintyConfig
from orthod.settings_files import LazyModel, LineMap, validate_file
from orthod.settings_files import format_loc as format_loc
from orthod.settings_files import read_yaml as read_yaml
from orthod.settings_files import validation_problems as validation_problems


def _sim_model() -> type[BaseModel]:
    """The model of a bench file's ``sim:`` section: the simulator backend's, imported
    when a bench with ``sim:`` is validated (or the bench schema printed), never
    with this module, so that a hardware bench's files load no simulator code."""
    from sim_backends.config import SimConfig

    return SimConfig


if TYPE_CHECKING:
    # the type checker sees the section as what it is; at run time the field is
    # validated through LazyModel, exactly as by the model itself
    from sim_backends.config import SimConfig, SimStageConfig

    SimSection = SimConfig
else:
    SimSection = Annotated[Any, LazyModel(_sim_model, "sim")]

Vec3 = tuple[float, float, float]
AXIS_DIRECTIONS: dict[str, Vec3] = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
}


class _Strict(BaseModel):
    # inf and nan are not settings: `settle_s: .inf` would wait forever
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# -- bench ---------------------------------------------------------------------
class DeviceIdentity(_Strict):
    """Who a device is, for the report's traceability block (all optional text)."""

    make: str | None = None
    model: str | None = None
    serial: str | None = None
    certificate: str | None = Field(None, description="calibration certificate number")
    calibrated_on: str | None = Field(None, description="date of calibration, e.g. 2026-03-01")


class BenchIdentity(_Strict):
    """Identities of the bench's devices (optional; copied into results.json's meta)."""

    stage: DeviceIdentity | None = None
    sensors: dict[Literal["a", "b", "c"], DeviceIdentity] = Field(default_factory=dict)
    encoders: dict[Literal["x", "y", "z"], DeviceIdentity] = Field(default_factory=dict)
    module: DeviceIdentity | None = Field(None, description="the analog-input module")


class SimBenchSensors(_Strict):
    """The bench side of a simulated bench's sensors: how orthod reads its module.

    A simulated bench file may have ``sensors: {sample_period_s: …}`` beside
    ``sim:``, only to force a read spacing other than the module's own period
    (e.g. 0, to see the same conversion come back); the physics stays in
    ``sim.sensors``.
    """

    sample_period_s: float = Field(
        ge=0,
        le=3600,
        allow_inf_nan=False,
        description="spacing of the reads of a point, s (default: sim.sensors.sample_period_s)",
    )


def _period_only(v: Any) -> bool:
    """A ``sensors`` mapping that only gives the read spacing (no driver)."""
    return isinstance(v, dict) and "driver" not in v and set(v) <= {"sample_period_s"}


class BenchConfig(_Strict):
    name: str = "bench"
    buses: dict[str, BusConfig] = Field(default_factory=dict)
    sensors: SensorsConfig | None = None
    encoders: EncodersConfig | None = None
    stage: StageConfig | None = None
    sim: SimSection | None = None
    wire_log: str | None = Field(None, description="file recording every frame on every bus")
    identity: BenchIdentity | None = None
    #: a simulated bench's ``sensors: {sample_period_s}`` (see SimBenchSensors)
    _sim_sensors: SimBenchSensors | None = PrivateAttr(None)

    @model_validator(mode="wrap")
    @classmethod
    def _sim_read_spacing(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> BenchConfig:
        """Take a simulated bench's ``sensors: {sample_period_s}`` aside: it is no
        real sensors section."""
        if not isinstance(data, dict):
            validated: BenchConfig = handler(data)  # e.g. an instance, already validated
            return validated
        sim_sensors = None
        if _period_only(data.get("sensors")):
            if data.get("sim") is None:
                raise ValueError(
                    "sensors: a section with only sample_period_s belongs to a simulated "
                    "bench (sim:); real sensors need driver, bus and channels"
                )
            try:
                sim_sensors = SimBenchSensors.model_validate(data["sensors"])
            except ValidationError as exc:
                err = exc.errors()[0]
                where = ".".join(str(p) for p in ("sensors", *err["loc"]))
                raise ValueError(f"{where}: {err['msg']}") from None
            data = {k: v for k, v in data.items() if k != "sensors"}
        model: BenchConfig = handler(data)
        model._sim_sensors = sim_sensors
        return model

    @model_serializer(mode="wrap")
    def _dump_sim_read_spacing(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        if self._sim_sensors is not None:
            out["sensors"] = self._sim_sensors.model_dump()
        return out

    @field_validator("sensors", "encoders", "stage", mode="before")
    @classmethod
    def _known_driver(cls, v: Any, info: ValidationInfo) -> Any:
        known = KNOWN_DRIVERS[str(info.field_name)]
        if isinstance(v, dict) and v.get("driver") not in known:
            raise PydanticCustomError(
                "union_tag_invalid",
                "unknown driver {tag!r} (known: {expected_tags})",
                {"tag": v.get("driver"), "expected_tags": ", ".join(repr(k) for k in known)},
            )
        return v

    @model_validator(mode="after")
    def _consistent(self) -> BenchConfig:
        if self.sim is not None:
            if self.sensors or self.encoders or self.stage:
                raise ValueError(
                    "a simulated bench (sim:) has no sensors/encoders/stage sections "
                    "(only sensors.sample_period_s, to force the read spacing)"
                )
            return self
        if self.sensors is None or self.stage is None:
            raise ValueError("a bench needs sensors and stage sections (or a sim: mapping)")
        # a section names a bus under buses:, or (a driver with its own transport) none
        for section in (self.sensors, self.encoders, self.stage):
            if section is not None and section.bus is not None and section.bus not in self.buses:
                raise ValueError(
                    f"{section.driver}: bus {section.bus!r} is not defined under buses "
                    f"(defined: {', '.join(self.buses) or 'none'})"
                )
        return self

    def sensor_resolution_mm(self) -> float:
        """mm per ADC count of the coarsest sensor channel (0.0 without sensors)."""
        if self.sim is not None:
            return self.sim.sensors.resolution_mm()
        return self.sensors.resolution_mm() if self.sensors is not None else 0.0

    def sensor_reading_ranges_mm(self) -> dict[str, tuple[float, float]]:
        """The readings each sensor (``u``, ``v``, ``w`` for a, b, c) can give, mm.

        The HG-C's 0–5 V output spans its measuring range (±R about mid-range
        for a model preset; ``sign·(offset_mm + mm_per_volt·V)`` in general),
        widened by 2 % of the span at each end for the analog noise about the
        ends. A reading outside it cannot come from the sensor.
        """
        from drivers.analog import FULL_SCALE_V, HGC_MODELS, ChannelScale

        if self.sim is not None:
            half = HGC_MODELS[self.sim.sensors.model][1]
            scales = dict.fromkeys("abc", ChannelScale(2 * half / FULL_SCALE_V, -half))
        elif self.sensors is not None:
            scales = {k: ch.scale() for k, ch in self.sensors.channels.items()}
        else:
            return {}
        out: dict[str, tuple[float, float]] = {}
        for sensor, column in zip("abc", "uvw", strict=True):
            if sensor not in scales:
                continue
            ends = sorted((scales[sensor].mm(0.0), scales[sensor].mm(FULL_SCALE_V)))
            margin = 0.02 * (ends[1] - ends[0])
            out[column] = (ends[0] - margin, ends[1] + margin)
        return out

    @property
    def stage_settings(self) -> StageSettings | SimStageConfig:
        """The stage section of either kind of bench (validated to exist)."""
        stage = self.sim.stage if self.sim is not None else self.stage
        if stage is None:  # _consistent refused such a bench
            raise ValueError(f"bench {self.name!r} has no stage")
        return stage

    @property
    def travel_mm(self) -> dict[str, tuple[float, float]] | None:
        """The stage's travel, mm per axis; None: the bench file leaves it to the
        controller (its own box, known once it answers: ``Stage.travel_mm``)."""
        travel = self.stage_settings.travel_mm
        if travel is None:
            return None
        return {k: (float(v[0]), float(v[1])) for k, v in travel.items()}

    @property
    def sample_period_s(self) -> float:
        """Spacing of the reads of a point, s: the bench file's
        ``sensors.sample_period_s``; on a simulated bench, by default the period of
        its simulated module (``sim.sensors.sample_period_s``)."""
        if self.sensors is not None:
            return self.sensors.sample_period_s
        if self._sim_sensors is not None:
            return self._sim_sensors.sample_period_s
        return self.sim.sensors.sample_period_s if self.sim is not None else 0.0

    @property
    def feed_mm_min(self) -> float:
        return self.stage_settings.feed_mm_min


# -- campaign ------------------------------------------------------------------
# Sane bounds: no stage travels a metre, no line needs 10 000 points. A number
# beyond them is a typo or an attack (`points: 1e9` would never finish).
MAX_COORD_MM = 10_000.0
MAX_POINTS_PER_TRAJECTORY = 10_000
MAX_TRAJECTORIES = 32
MAX_TOTAL_POINTS = 100_000
MAX_NAME_CHARS = 64
Coord = Annotated[float, Field(ge=-MAX_COORD_MM, le=MAX_COORD_MM)]
BoundedVec3 = tuple[Coord, Coord, Coord]


class Trajectory(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$", max_length=MAX_NAME_CHARS)
    direction: Literal["x", "y", "z"] | BoundedVec3 = Field(
        description="a stage axis, or [dx, dy, dz] in stage coordinates (virtual)"
    )
    start_mm: BoundedVec3 | None = Field(None, description="default: the previous trajectory's")
    step_mm: float | None = Field(None, gt=0, le=1000.0, description="spacing of the points, mm")
    points: int | None = Field(
        None, ge=3, le=MAX_POINTS_PER_TRAJECTORY, description="at least 3 to fit a line"
    )
    positions_mm: list[Annotated[float, Field(ge=0, le=MAX_COORD_MM)]] | None = Field(
        None,
        min_length=3,
        max_length=MAX_POINTS_PER_TRAJECTORY,
        description="instead of step_mm + points: each point's distance from start_mm "
        "along the direction, mm, increasing (at least 3)",
    )

    @model_validator(mode="after")
    def _spacing(self) -> Trajectory:
        """Either a uniform grid (step_mm + points) or an explicit list (positions_mm)."""
        if self.positions_mm is not None:
            if self.step_mm is not None or self.points is not None:
                given = " and ".join(
                    k for k in ("step_mm", "points") if getattr(self, k) is not None
                )
                raise ValueError(
                    f"give either step_mm and points, or positions_mm, not both "
                    f"(trajectory {self.name!r} also gives {given})"
                )
            pos = self.positions_mm
            for i in range(1, len(pos)):
                if not pos[i] > pos[i - 1]:
                    raise ValueError(
                        f"positions_mm must increase: positions_mm[{i}] = {pos[i]:g} is not "
                        f"greater than positions_mm[{i - 1}] = {pos[i - 1]:g} "
                        f"(trajectory {self.name!r})"
                    )
            return self
        missing = [k for k in ("step_mm", "points") if getattr(self, k) is None]
        if missing:
            raise ValueError(
                f"trajectory {self.name!r} needs step_mm and points, or positions_mm "
                f"(missing: {', '.join(missing)})"
            )
        return self

    @property
    def offsets_mm(self) -> tuple[float, ...]:
        """Each point's distance from the start along the direction, mm (increasing)."""
        if self.positions_mm is not None:
            return tuple(float(v) for v in self.positions_mm)
        assert self.step_mm is not None and self.points is not None  # _spacing
        return tuple(k * self.step_mm for k in range(self.points))

    @property
    def n_points(self) -> int:
        """How many points the trajectory has."""
        if self.positions_mm is not None:
            return len(self.positions_mm)
        assert self.points is not None  # _spacing
        return self.points

    @property
    def span_mm(self) -> float:
        """Distance from the first point to the last, mm."""
        off = self.offsets_mm
        return off[-1] - off[0]

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v: Any) -> Any:
        if isinstance(v, tuple):
            norm = math.sqrt(sum(c * c for c in v))
            if not math.isfinite(norm) or norm < 1e-12:
                raise ValueError("direction must be a non-zero vector")
        return v

    @property
    def unit_direction(self) -> Vec3:
        if isinstance(self.direction, str):
            return AXIS_DIRECTIONS[self.direction]
        norm = math.sqrt(sum(c * c for c in self.direction))
        x, y, z = self.direction
        return (x / norm, y / norm, z / norm)


#: until: decided — rounds by default, at most, and the fewest points of a trajectory in
#: one round (its first look's line must fit with a noise estimate worth the name)
DEFAULT_LOOKS = 4
MAX_LOOKS = 10
MIN_POINTS_PER_ROUND = 5


class AcquisitionConfig(_Strict):
    settle_s: float = Field(0.2, ge=0, le=3600.0)
    samples_per_point: int = Field(8, ge=1, le=10000)
    approach_mm: float = Field(0.05, ge=0, le=100.0, description="backlash approach distance")
    position_tolerance_mm: float = Field(0.001, gt=0, le=10.0)
    max_corrections: int = Field(
        5, ge=0, le=100, description="closed-loop correction moves per point"
    )
    passes: Literal[1, 2] = Field(
        1,
        description="2: after each trajectory's last point, go back over its points in "
        "reverse order (ISO 230-2 bidirectional); those rows carry pass 1",
    )
    # None (not "complete"/4) as the defaults, so that a campaign that does not use them
    # writes neither into its run's campaign.yaml: runs made before they existed resume
    until: Literal["complete", "decided"] | None = Field(
        None,
        description="complete (default): every planned point; decided: acquire in `looks` "
        "rounds, each over the whole of every trajectory, analyse after each and stop once "
        "every pair's verdict is final (a group-sequential rule, docs/estimator.md)",
    )
    looks: int | None = Field(
        None,
        ge=2,
        le=MAX_LOOKS,
        description=f"until: decided — the number of rounds (analyses) the plan is split "
        f"into (default {DEFAULT_LOOKS})",
    )

    @property
    def decided(self) -> bool:
        """Whether the campaign stops when decided (``until: decided``)."""
        return self.until == "decided"

    @property
    def looks_planned(self) -> int:
        """K: the rounds of an until: decided campaign (``looks``, default 4)."""
        return self.looks if self.looks is not None else DEFAULT_LOOKS

    @model_validator(mode="after")
    def _looks_need_decided(self) -> AcquisitionConfig:
        if self.looks is not None and self.until != "decided":
            raise ValueError(
                "looks: only with until: decided (the rounds a campaign that stops when "
                "decided is split into); add until: decided or remove looks"
            )
        return self


class OutputConfig(_Strict):
    dir: str = "runs"


class CampaignMeta(_Strict):
    """Who measured, where, under what conditions (optional; into results.json's meta).

    The keys are fixed, so that a misspelt one is an error rather than lost;
    anything else goes into ``labels`` (free-form text by name).
    """

    operator: str | None = None
    stage: str | None = Field(None, description="the machine under test: name, serial")
    artifact: str | None = Field(None, description="the gauge block: identity, certificate")
    location: str | None = None
    temperature_c: float | None = Field(None, ge=-50, le=100, allow_inf_nan=False)
    humidity_pct: float | None = Field(None, ge=0, le=100, allow_inf_nan=False)
    notes: str | None = None
    labels: dict[str, str] = Field(default_factory=dict)


class CampaignConfig(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$", max_length=MAX_NAME_CHARS)
    bench: str | BenchConfig | None = None
    trajectories: list[Trajectory] = Field(min_length=2, max_length=MAX_TRAJECTORIES)
    acquisition: AcquisitionConfig = Field(default_factory=AcquisitionConfig)
    analysis: AnalysisConfig = Field(default_factory=AnalysisConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    meta: CampaignMeta | None = None

    @model_validator(mode="after")
    def _trajectories(self) -> CampaignConfig:
        if self.trajectories[0].start_mm is None:
            raise ValueError("trajectories[0].start_mm is required on the first trajectory")
        total = sum(t.n_points for t in self.trajectories)
        if total > MAX_TOTAL_POINTS:
            raise ValueError(
                f"{total} points in all: more than the limit of {MAX_TOTAL_POINTS} per campaign"
            )
        if self.acquisition.decided:
            k = self.acquisition.looks_planned
            for i, t in enumerate(self.trajectories):
                if t.n_points // k < MIN_POINTS_PER_ROUND:
                    raise ValueError(
                        f"trajectories[{i}] ({t.name!r}) has {t.n_points} points: in "
                        f"acquisition.looks: {k} rounds that leaves {t.n_points // k} in a "
                        f"round, fewer than {MIN_POINTS_PER_ROUND} (the first look must fit "
                        f"its line); use at least {MIN_POINTS_PER_ROUND * k} points or fewer looks"
                    )
        names = [t.name for t in self.trajectories]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"trajectory names must be unique (repeated: {', '.join(dupes)})")
        # Pairs are named by joining two names (docs/reference.md §3): "g1"+"xg2" and "g1x"+"g2" collide.
        seen: dict[str, tuple[str, str]] = {}
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                pair = pair_name(a, b)
                if pair in seen:
                    raise ValueError(
                        f"pair name {pair!r} is ambiguous: both {seen[pair]} and {(a, b)}; "
                        "rename a trajectory"
                    )
                seen[pair] = (a, b)
        return self

    def starts(self) -> list[Vec3]:
        """Start point of each trajectory (inherited from the previous where omitted)."""
        out: list[Vec3] = []
        for t in self.trajectories:
            out.append(t.start_mm if t.start_mm is not None else out[-1])
        return out


# -- study (orthod simulate) ---------------------------------------------------
# The study models live in orthod.study.sensitivity; schema() imports them lazily.


# -- loading -------------------------------------------------------------------
# Reading and error naming live in orthod.settings_files (read_yaml,
# validation_problems, format_loc stay importable from here).


def trajectory_point_count(trajectory: Any) -> int:
    """Points of a trajectory given as a mapping (a stored campaign.yaml's), 0 if unreadable:
    ``len(positions_mm)``, else ``points``."""
    try:
        positions = trajectory.get("positions_mm")
        if positions is not None:
            return len(positions)
        return int(trajectory["points"])
    except (AttributeError, KeyError, TypeError, ValueError):
        return 0


def load_analysis(path: str | Path) -> AnalysisConfig:
    p = Path(path)
    data, lines = read_yaml(p)
    return validate_file(AnalysisConfig, data, p, lines)


def load_bench(path: str | Path) -> BenchConfig:
    p = Path(path)
    data, lines = read_yaml(p)
    return anchor_device_files(validate_file(BenchConfig, data, p, lines), p.parent)


def anchor_device_files(bench: BenchConfig, base: Path) -> BenchConfig:
    """Resolve the device sections' relative file settings (e.g. the Klipper
    stage's ``api_key_file``) against ``base``, the directory of the file that
    states them, as every other path in a bench or campaign file is (SPEC §5):
    a bench file then means the same whichever directory orthod runs from.

    A driver's settings declare a file by typing the field ``Path``; the
    sections are changed in place and ``bench`` is returned.
    """
    for section in (bench.sensors, bench.encoders, bench.stage):
        if section is None:
            continue
        for name in type(section).model_fields:
            value = getattr(section, name)
            if isinstance(value, Path) and not value.is_absolute():
                setattr(section, name, base / value)
    return bench


class LoadedCampaign(BaseModel):
    """A campaign with its bench resolved, and where both came from."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    campaign: CampaignConfig
    bench: BenchConfig
    path: Path
    bench_path: Path | None = None
    #: field path → line in the campaign file (for errors found after validation)
    lines: LineMap = Field(default_factory=dict)


def load_campaign(path: str | Path) -> LoadedCampaign:
    p = Path(path)
    data, lines = read_yaml(p)
    campaign = validate_file(CampaignConfig, data, p, lines)
    bench_path: Path | None = None
    if isinstance(campaign.bench, BenchConfig):
        bench = anchor_device_files(campaign.bench, p.parent)
    elif isinstance(campaign.bench, str):
        try:
            bench_path = (p.parent / campaign.bench).resolve()
        except (OSError, RuntimeError):  # a loop of symbolic links
            raise ConfigError(
                str(p), [("bench", lines.get(("bench",)), "a loop of symbolic links")]
            ) from None
        if not bench_path.exists():
            raise ConfigError(
                str(p), [("bench", lines.get(("bench",)), f"bench file {bench_path} not found")]
            )
        bench = load_bench(bench_path)
    else:
        raise ConfigError(str(p), [("bench", None, "required: a bench file path or mapping")])
    return LoadedCampaign(
        campaign=campaign, bench=bench, path=p, bench_path=bench_path, lines=lines
    )


def campaign_from_data(data: Any, source: str = "<request>") -> CampaignConfig:
    """Validate a campaign given as data (the daemon's submissions)."""
    return validate_file(CampaignConfig, data, Path(source), {})


def resolved_campaign_dict(loaded: LoadedCampaign) -> dict[str, Any]:
    """The campaign as run, with its bench inlined (for the run directory)."""
    data = loaded.campaign.model_dump(mode="json", exclude_none=True)
    if loaded.bench is not None:
        data["bench"] = loaded.bench.model_dump(mode="json", exclude_none=True, by_alias=True)
    return data
