"""A campaign as data: every point it will visit, checked before anything moves.

The plan lists, per trajectory, its approach point (``approach_mm`` behind
the first point along the travel, to take up backlash) and its N points
(start + d_k·direction with d_k = k·step_mm or positions_mm[k]; stage
coordinates, mm); with ``passes: 2`` also
its reversal point (``approach_mm`` beyond the last point, where the return
takes up backlash the other way) and the same N points in reverse order,
pass 1. ``check`` tests each against the stage travel and the sensors'
predicted ranges, times the campaign (moves, settling, reads spaced by the
sensors' conversion period) and warns where the period makes reads
pointless; a campaign with any problem moves nothing.

The plan is in-memory data, so dataclasses (not pydantic models): a plan of
10 000 points is built and checked in the time ``check`` is allowed, and it
is never read back from a file; what is shown of it (``POST /v1/check``,
:func:`check_document`) is built from its attributes. Each finding is a
:class:`~orthod.campaign.problems.Problem` carrying the path of its field.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from drivers.base import outside_travel, vec3
from orthod.campaign.problems import FieldPath, Problem, sensors_field
from orthod.config import BenchConfig, CampaignConfig

Vec3 = tuple[float, float, float]
FloatArray = npt.NDArray[np.float64]
CommandFor = Callable[[FloatArray], FloatArray]  # targets (N, 3) → stage commands (N, 3), mm
#: predicted sensor readings (3,) in mm at a stage target (NaN: the beam misses its face)
Predict = Callable[[Vec3], npt.ArrayLike]
#: per axis, the (low, high) of a travel box, mm
Travel = Mapping[str, tuple[float, float]]


#: the reads of a point are spaced by the conversion period plus this fraction of
#: it, so that a request's jitter on the line cannot catch one conversion twice
READ_SPACING_MARGIN = 0.05


def read_spacing_s(sample_period_s: float) -> float:
    """Least time from one read's start to the next within a point, s."""
    return sample_period_s * (1.0 + READ_SPACING_MARGIN)


@dataclass(frozen=True)
class PlannedPoint:
    trajectory: str
    index: int  # 0 … N−1; -1 for an approach point
    target: Vec3
    pass_: int = 0  # 0 on the way out, 1 on the way back (passes: 2)

    @property
    def key(self) -> tuple[str, int, int]:
        """What identifies a point in samples.csv: (trajectory, index, pass)."""
        return (self.trajectory, self.index, self.pass_)

    @property
    def label(self) -> str:
        if self.index < 0:
            what = "reversal approach point" if self.pass_ else "approach point"
        else:
            what = f"return point {self.index}" if self.pass_ else f"point {self.index}"
        return (
            f"trajectory {self.trajectory!r} {what} ({', '.join(f'{v:.4f}' for v in self.target)})"
        )


@dataclass(frozen=True)
class PlannedTrajectory:
    name: str
    direction: Vec3  # unit, stage coordinates
    approach: PlannedPoint | None
    points: list[PlannedPoint]
    #: passes: 2 — approach_mm beyond the last point, then the points in reverse order
    reversal: PlannedPoint | None = None
    returns: list[PlannedPoint] = field(default_factory=list)
    #: its index in the campaign's ``trajectories``, and that of the trajectory whose
    #: ``start_mm`` it starts from (itself, or the one it inherits the start of)
    source: int = field(default=0, kw_only=True)
    start_source: int = field(default=0, kw_only=True)

    @property
    def path(self) -> FieldPath:
        """The campaign field of the trajectory: ``("trajectories", i)``."""
        return ("trajectories", self.source)

    def path_of(self, point: PlannedPoint) -> FieldPath:
        """The field a problem at ``point`` comes from: its approach point and first
        point are where the start puts them (``start_mm``, its own or inherited); one
        further along, the trajectory's step × points (or positions_mm) and direction."""
        if point.pass_ == 0 and point.index <= 0:
            return ("trajectories", self.start_source, "start_mm")
        return self.path

    def in_order(self) -> list[PlannedPoint]:
        """Every target of the trajectory in the order the stage visits them."""
        out = [self.approach] if self.approach is not None else []
        out += self.points
        if self.reversal is not None:
            out.append(self.reversal)
        return out + self.returns


@dataclass
class Plan:
    """Every point of a campaign, what the checks found, and its predicted duration."""

    trajectories: list[PlannedTrajectory]
    #: what refuses the campaign (nothing moves while there is one)
    problems: list[Problem] = field(default_factory=list)
    duration_s: float = 0.0
    #: the duration by what it is spent on (s): moves, settle, reads, other
    breakdown_s: dict[str, float] = field(default_factory=dict)
    #: what the check could not do here, and where it is done instead
    notes: list[str] = field(default_factory=list)
    #: what the run goes ahead with, said (a field path where one setting is the cause)
    warnings: list[Problem] = field(default_factory=list)

    @property
    def total_points(self) -> int:
        return sum(len(t.points) + len(t.returns) for t in self.trajectories)

    def all_targets(self) -> list[PlannedPoint]:
        """Every target of the campaign, approach points too, in the order visited."""
        return [p for t in self.trajectories for p in t.in_order()]


def approach_point(
    name: str, target: Vec3, direction: Vec3, approach_mm: float, pass_: int = 0
) -> PlannedPoint:
    """Where a pass starts: ``approach_mm`` before ``target`` against its direction of
    travel (``direction`` on the way out, its opposite on the way back)."""
    sign = -1.0 if pass_ else 1.0
    start = np.asarray(target) - sign * approach_mm * np.asarray(direction)
    return PlannedPoint(name, -1, vec3(start), pass_)


def build_plan(campaign: CampaignConfig, command_for: CommandFor | None = None) -> Plan:
    """Every point of the campaign. ``command_for`` (a verification run, docs/reference.md §4) maps
    each planned target t — then a position in O-XGH — to its stage command C·t;
    the trajectory's direction becomes that of its commands."""
    trajs = []
    acq = campaign.acquisition
    start_source = 0
    approach = acq.approach_mm
    for i, (traj, start) in enumerate(zip(campaign.trajectories, campaign.starts(), strict=True)):
        if traj.start_mm is not None:
            start_source = i
        d = np.asarray(traj.unit_direction)
        targets = np.asarray(start) + np.outer(np.asarray(traj.offsets_mm), d)
        if command_for is not None:
            targets = command_for(targets)
            span = targets[-1] - targets[0]
            d = span / np.linalg.norm(span) if np.linalg.norm(span) > 0 else d
        direction = vec3(d)
        pts = [PlannedPoint(traj.name, k, vec3(targets[k])) for k in range(traj.n_points)]
        appr = (
            approach_point(traj.name, pts[0].target, direction, approach) if approach > 0 else None
        )
        reversal: PlannedPoint | None = None
        returns: list[PlannedPoint] = []
        if acq.passes == 2:
            returns = [PlannedPoint(p.trajectory, p.index, p.target, 1) for p in reversed(pts)]
            if approach > 0:
                reversal = approach_point(traj.name, pts[-1].target, direction, approach, 1)
        trajs.append(
            PlannedTrajectory(
                traj.name,
                direction,
                appr,
                pts,
                reversal,
                returns,
                source=i,
                start_source=start_source,
            )
        )
    return Plan(trajectories=trajs)


def work_centre(plan: Plan) -> Vec3:
    """The middle of the box holding every point the campaign visits (mm)."""
    pts = np.array([p.target for p in plan.all_targets()])
    return vec3(0.5 * (pts.min(axis=0) + pts.max(axis=0)))


def _targets_of(t: PlannedTrajectory) -> list[PlannedPoint]:
    return ([t.approach] if t.approach is not None else []) + list(t.points)


def _point_problems(
    plan: Plan, problems_at: Callable[[PlannedPoint], Iterator[tuple[str, str]]]
) -> list[Problem]:
    """Every target's problems, one per (trajectory, kind).

    ``problems_at(point)`` yields (kind, text) for what is wrong at one target.
    A start point off by 10 mm puts every point of a line out of travel; one
    line saying so (the first point's text, and how many more share it) is
    readable, a hundred are not. Its field is that of the first target found
    (:meth:`PlannedTrajectory.path_of`).
    """
    found: dict[tuple[str, str], list[tuple[str, FieldPath]]] = {}
    counts: dict[str, int] = {}
    for t in plan.trajectories:
        targets = _targets_of(t)
        counts[t.name] = len(targets)
        for p in targets:
            for kind, text in problems_at(p):
                found.setdefault((t.name, kind), []).append((text, t.path_of(p)))
    out = []
    for (traj, _kind), texts in found.items():
        more = len(texts) - 1
        note = f" (and {more} more of its {counts[traj]} targets)" if more else ""
        text, path = texts[0]
        out.append(Problem(text + note, path))
    return out


def check_travel(plan: Plan, travel: Travel) -> list[Problem]:
    """The targets outside the stage's travel (mm, stage frame), one line per trajectory and axis."""

    def problems_at(p: PlannedPoint) -> Iterator[tuple[str, str]]:
        for axis, value, (lo, hi) in outside_travel(p.target, travel):
            yield (
                f"travel {axis}",
                f"{p.label}: {axis}={value:.4f} mm outside travel_mm.{axis} [{lo:g}, {hi:g}]",
            )

    return _point_problems(plan, problems_at)


def sensor_half_ranges_mm(cfg: BenchConfig) -> dict[str, float]:
    """Half the measuring range of each sensor, mm (the 0–5 V output spans ±R)."""
    from drivers.analog import FULL_SCALE_V, HGC_MODELS

    if cfg.sim is not None:
        half = HGC_MODELS[cfg.sim.sensors.model][1]
        return dict.fromkeys("abc", half)
    if cfg.sensors is None:  # BenchConfig refuses a hardware bench without sensors
        raise ValueError(f"bench {cfg.name!r} has no sensors")
    return {
        name: abs(ch.scale().mm_per_volt) * FULL_SCALE_V / 2
        for name, ch in cfg.sensors.channels.items()
    }


def check_sensor_ranges(
    plan: Plan, predict: Predict, half_range_mm: float, margin_mm: float = 0.0
) -> list[Problem]:
    """``predict(target) -> readings (3,)`` in mm (NaN: the beam misses its face);
    ``margin_mm`` kept from each end of the range (what the prediction may be off by)."""

    def problems_at(p: PlannedPoint) -> Iterator[tuple[str, str]]:
        r = np.asarray(predict(p.target), dtype=float)
        for name, value in zip("abc", r, strict=True):
            if not np.isfinite(value):
                yield (
                    f"miss {name}",
                    f"{p.label}: sensor {name}'s beam misses its face of the gauge block",
                )
            elif abs(value) > half_range_mm - margin_mm:
                kept = (
                    f" less the {margin_mm:.3g} mm the prediction may be off by"
                    if margin_mm > 0
                    else ""
                )
                yield (
                    f"range {name}",
                    f"{p.label}: sensor {name} predicted at {value:+.3f} mm, outside its "
                    f"range ±{half_range_mm:g} mm{kept}",
                )

    return _point_problems(plan, problems_at)


def point_read_time_s(samples: int, read_time_s: float, sample_period_s: float) -> float:
    """Time the reads of one point take, s: each read takes ``read_time_s`` and the
    next starts no sooner than one read spacing after it."""
    gap = max(read_time_s, read_spacing_s(sample_period_s))
    return read_time_s + (samples - 1) * gap


#: a line must travel at least this many times what the sensors can resolve (their
#: noise, or one ADC step), else its angles mean nothing (3 points over 2 nm once
#: gave "non-orthogonal" at 26–73°)
MIN_TRAVEL_OVER_RESOLUTION = 20.0


def check_resolvable(campaign: CampaignConfig, bench: BenchConfig) -> list[Problem]:
    """Trajectories too short for the sensors to see them move (one problem each)."""
    noise = bench.sim.sensors.noise_sd_mm if bench.sim is not None else 0.0
    floor = max(noise, bench.sensor_resolution_mm())
    if floor <= 0:
        return []
    need = MIN_TRAVEL_OVER_RESOLUTION * floor
    out = []
    for i, t in enumerate(campaign.trajectories):
        travel = t.span_mm
        if travel < need:
            what = "noise" if noise >= bench.sensor_resolution_mm() else "resolution"
            message = (
                f"trajectory {t.name!r} travels {travel:.4g} mm, less than "
                f"{MIN_TRAVEL_OVER_RESOLUTION:g}× the readings' {what} ({floor:.3g} mm = "
                f"{need:.3g} mm): no verdict could be trusted; use a longer step_mm × points (or positions_mm)"
            )
            out.append(Problem(message, ("trajectories", i)))
    return out


def sampling_warnings(
    campaign: CampaignConfig,
    bench: BenchConfig,
    read_time_s: float,
    read_period_s: float,
    module_period_s: float | None,
) -> list[Problem]:
    """Where the sensors' conversion period makes a campaign's reads pointless.

    ``read_period_s``: the spacing the bench file gives the reads of a point;
    ``module_period_s``: the module's real conversion period where it is known
    (a simulated bench), None on hardware (then the bench file's is taken as true).
    """
    acq = campaign.acquisition
    n = acq.samples_per_point
    out: list[Problem] = []
    period_field = sensors_field(bench, "sample_period_s")
    if module_period_s is None:
        if n > 1 and read_period_s == 0:
            out.append(
                Problem(
                    f"sensors.sample_period_s is 0: the {n} reads of a point are taken back to "
                    f"back (about {read_time_s * 1e3:.0f} ms apart); a module converting slower "
                    "than that (ADAM-4017+ class: 10 conversions/s) returns the same conversion "
                    "each time. Set sensors.sample_period_s to the module's conversion period",
                    period_field,
                )
            )
        module_period_s = read_period_s
    if module_period_s > 0 and acq.settle_s < module_period_s:
        out.append(
            Problem(
                f"acquisition.settle_s {acq.settle_s:g} s is shorter than one conversion of the "
                f"sensors' module ({module_period_s:g} s): a point's first read may return a "
                "conversion taken while the stage was still moving or ringing; make settle_s "
                f"at least {module_period_s:g} s",
                ("acquisition", "settle_s"),
            )
        )
    if n > 1 and module_period_s > 0:
        span = point_read_time_s(n, read_time_s, read_period_s)
        conversions = math.floor(span / module_period_s + 1e-9) + 1
        if conversions < n:
            out.append(
                Problem(
                    f"the {n} reads of a point take {span:.3g} s, within {conversions} "
                    f"conversion(s) of the sensors' module ({module_period_s:g} s): the same "
                    "conversion is read again, the mean gains nothing and *_sd_mm understates "
                    "the noise; set sensors.sample_period_s to the module's period",
                    period_field,
                )
            )
    return out
