"""``orthod plan``: the campaign that can decide, in the least bench time (docs/reference.md §11).

A verdict needs U well below the threshold T (TUR = T/U ≥ R, 4 by
ILAC-G8 / ANSI/NCSL Z540.3 / ISO 14253-1 practice). The planner searches the
designs a bench allows — each trajectory's length and place, its points and
their spacing, the reads per point, one or two passes — for the one whose
predicted U ≤ T/R on every requested pair in the least predicted time.

One uncertainty model: the predicted U of a design is the estimator's own
closed form (:func:`orthod.estimate.uncertainty.closed_form`) evaluated on
its planned points — nominal slopes (sensor a follows x, b y, c z, one mm
per mm), the travel sums of squares of the planned positions, per-point
noise = read noise / √(distinct conversions), the scale calibration when
the bench has rulers, the analysis's Type-B inputs
(:func:`orthod.estimate.analysis.type_b_of`) and, with two passes, the
drift term from the planned points' times
(:func:`orthod.estimate.drift.fit_drift` on them). One pass is allowed only
where the drift's bias (:func:`orthod.estimate.drift.predicted_drift_bias`)
stays within U/4. The analysis estimates the noise from the residuals, so
its U scatters about the prediction by about 1/√(2·dof); the design keeps
U·(1 + 2/√(2·dof)) ≤ T/R so that a run reaches the target, not only on
average.

One time model: the predicted duration is ``orthod check``'s
(:func:`orthod.campaign.timing.campaign_time`).

The bench's geometry is orthod's nominal one, the one ``orthod check``
predicts readings with (:mod:`orthod.campaign.nominal`; no simulator is
consulted): the sensors read mid-range at the bench's zero
(``sim.gauge_block.zero_at_mm``, else the centre of travel), a line's axial
sensor sees its whole length (within the range less the check's margin), the
lateral ones its run-out (the misalignments the bench file states), and the
spots move along their faces by the line's length. Lengths in mm, angles in
degrees, times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from drivers.base import AXES, StageLimits, Vec3, vec3
from orthod.campaign.nominal import NominalBench, nominal_bench
from orthod.campaign.plan import build_plan, check_travel, sensor_half_ranges_mm
from orthod.campaign.timing import UNBOUNDED, Timing, campaign_time, timing_of_bench
from orthod.config import AXIS_DIRECTIONS, BenchConfig, CampaignConfig
from orthod.errors import UserInputError
from orthod.estimate import uncertainty as unc
from orthod.estimate.analysis import type_b_of
from orthod.estimate.angles import pairs as pair_list
from orthod.estimate.drift import fit_drift, predicted_drift_bias

Spacing = Literal["uniform", "end-weighted"]

#: the budget terms that scale with the per-point noise variance
NOISE_TERMS = (unc.NOISE, unc.CALIBRATION, unc.DRIFT)
#: the coverage factor of U (the analysis's default k)
K = 2.0
#: a run's U is the prediction × (1 ± about 1/√(2·dof)); the design keeps this many
#: of those standard deviations below the target
U_SCATTER_Z = 2.0
#: noise degrees of freedom per sensor the design gives the analysis at least
MIN_NOISE_DOF = 60
#: the most reads per point and points per pass the search considers
MAX_READS = 10000  # acquisition.samples_per_point allows no more
MAX_POINTS = 400
#: the fraction of each sensor's half range kept free (its zero is set by hand)
RANGE_MARGIN = 0.04
#: mm of each face kept free at its edges for the spot
FACE_MARGIN_MM = 0.5
#: spacing of the points of an end cluster (``--angles-only``), mm (at least a step)
CLUSTER_STEP_MM = 0.05
#: face of a gauge block when the bench does not say (the paper's 30 mm cube)
DEFAULT_FACE_MM = 30.0
#: settle on a hardware bench when no pilot run says (the campaign default)
DEFAULT_SETTLE_S = 0.2


@dataclass(frozen=True)
class Sourced:
    """An input of the plan and where it came from."""

    value: Any
    source: str

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "source": self.source}


@dataclass
class PlanInputs:
    """What the planner knows of the bench (see module). mm, mm/min, s."""

    bench: BenchConfig
    bench_ref: str | BenchConfig  # what the campaign's ``bench`` key says
    travel: dict[str, tuple[float, float]]  # the stage's, mm (bench file or controller)
    noise_sd_mm: float  # one read of the noisiest sensor
    half_range_mm: float
    face_mm: float
    zero_mm: Vec3
    drift_mm_per_min: Vec3  # sensors a, b, c
    settle_s: float
    resolution_mm: float
    timing: Timing
    calibrate: bool
    misalignment_rad: float  # the lateral sensors' run-out per mm of travel
    tolerance_mm: float
    approach_mm: float = 0.05
    #: the carriage's landing scatter per mm moved (at most 1 mm), mm: across a line it is
    #: scatter of the points that no number of reads averages away
    positioning_sd_mm: float = 0.0
    sources: dict[str, Sourced] = field(default_factory=dict)
    #: the bench's nominal geometry the inputs above come from (orthod.campaign.nominal)
    nominal: NominalBench | None = None


@dataclass(frozen=True)
class Design:
    """One campaign the planner considers."""

    length_mm: float
    points: int  # per pass
    reads: int
    passes: int
    spacing: Spacing


@dataclass
class Evaluation:
    """A design's predictions."""

    design: Design
    campaign: CampaignConfig
    U_deg: dict[str, float]
    bias_deg: dict[str, float]  # one pass: the drift's bias; two: 0
    shares: dict[str, dict[str, float]]  # pair → budget component → share of u²
    duration_s: float
    breakdown_s: dict[str, float]
    dof: float
    #: per pair, u² (rad²) of the terms that scale with the per-point noise variance,
    #: and of those that do not (Type B); the per-point variance they were taken at
    scaling_rad2: dict[str, float] = field(default_factory=dict)
    fixed_rad2: dict[str, float] = field(default_factory=dict)
    point_var_mm2: float = 0.0
    acquired: int = 0  # points the campaign acquires (both passes)

    @property
    def margin(self) -> float:
        return 1.0 + U_SCATTER_Z / math.sqrt(2.0 * max(self.dof, 1.0))

    def meets(self, target: float) -> bool:
        worst = max(self.U_deg.values())
        bias_ok = all(abs(self.bias_deg[p]) <= self.U_deg[p] / 4 for p in self.U_deg)
        return worst * self.margin <= target and bias_ok

    @property
    def effective_U(self) -> float:
        """The worst pair's U, or four times its drift bias when that is larger."""
        return max(max(self.U_deg[p], 4 * abs(self.bias_deg[p])) for p in self.U_deg)


@dataclass
class PlanResult:
    reachable: bool
    best: Evaluation
    target_U_deg: float
    threshold_deg: float
    tur: float
    pairs: list[str]
    limiting: str
    inputs: PlanInputs


# -- the bench ---------------------------------------------------------------
def inputs_of_bench(
    bench: BenchConfig,
    bench_ref: str | BenchConfig,
    *,
    limits: StageLimits | None = None,
) -> PlanInputs:
    """The plan's inputs from the bench file (and, on hardware, the controller's limits)."""
    from drivers.analog import HGC_MODELS

    src: dict[str, Sourced] = {}
    probe = CampaignConfig.model_validate(
        {
            "name": "probe",
            "trajectories": [
                {"name": "x", "direction": "x", "start_mm": [0, 0, 0], "step_mm": 1, "points": 3},
                {"name": "y", "direction": "y", "step_mm": 1, "points": 3},
            ],
        }
    )
    if bench.sim is not None:
        sim = bench.sim
        model = sim.sensors.model
        noise = sim.sensors.noise_sd_mm
        src["noise_sd_mm"] = Sourced(noise, "bench sim.sensors.noise_sd_mm (one read)")
        travel = bench.travel_mm
        assert travel is not None  # a simulated stage always states its travel
        nominal = nominal_bench(bench)
        src["half_range_mm"] = Sourced(
            nominal.half_range_min_mm, f"sensor model {model} (sim.sensors.model)"
        )
        assert nominal.block_mm is not None  # a simulated bench states its block
        face = float(min(nominal.block_mm))
        src["face_mm"] = Sourced(face, "bench sim.gauge_block.size_mm")
        src["zero_mm"] = Sourced(list(nominal.zero_mm), nominal.zero_source)
        drift = sim.sensors.drift_rates_mm_per_min
        src["drift_mm_per_min"] = Sourced(list(drift), "bench sim.sensors.drift_mm_per_min")
        # vibration dies out over sim.stage.settle_s (e^-3 per settle_s): two of them,
        # and a conversion period for the first conversion read to be a settled one
        settle = 2.0 * sim.stage.settle_s + sim.sensors.sample_period_s
        src["settle_s"] = Sourced(
            settle, "2 × sim.stage.settle_s + one conversion period (sim.sensors.sample_period_s)"
        )
        calibrate = sim.encoders.enabled
        st = sim.stage
        step = 1.0 / st.steps_per_mm
        positioning = st.positioning_sd_mm
        src["positioning_sd_mm"] = Sourced(positioning, "bench sim.stage.positioning_sd_mm")
    else:
        sensors = bench.sensors
        assert sensors is not None  # BenchConfig refuses a hardware bench without one
        models = {n: ch.model for n, ch in sensors.channels.items()}
        known = {n: HGC_MODELS[m] for n, m in models.items() if m in HGC_MODELS}
        if not known:
            raise UserInputError(
                f"bench {bench.name!r}: sensors.channels give no model (HG-C…): the planner "
                "needs each sensor's range and repeatability; give model:, or plan from a "
                "pilot run with --from RUN_DIR"
            )
        noise = max(v[2] for v in known.values())
        src["noise_sd_mm"] = Sourced(noise, "the sensor models' repeatability (datasheet)")
        src["half_range_mm"] = Sourced(
            min(sensor_half_ranges_mm(bench).values()),
            "sensors.channels (their models' or mm_per_volt)",
        )
        face = DEFAULT_FACE_MM
        src["face_mm"] = Sourced(face, "not in the bench file: a 30 mm block assumed")
        travel = bench.travel_mm or (limits.box_mm if limits is not None else None)
        if travel is None or set(travel) != set(AXES):
            raise UserInputError(
                f"bench {bench.name!r}: stage.travel_mm is not given and the controller "
                "stated no box for every axis: the planner needs the travel"
            )
        src["travel_mm"] = Sourced(
            {k: list(v) for k, v in travel.items()},
            "bench stage.travel_mm" if bench.travel_mm else "the controller's box",
        )
        nominal = nominal_bench(bench, travel_mm=dict(travel))
        src["zero_mm"] = Sourced(
            list(nominal.zero_mm), "the centre of travel (centre the sensors there)"
        )
        drift = (0.0, 0.0, 0.0)
        src["drift_mm_per_min"] = Sourced(list(drift), "unknown on hardware: a pilot run says")
        settle = max(DEFAULT_SETTLE_S, bench.sample_period_s)
        src["settle_s"] = Sourced(settle, "the campaign default (a pilot run says better)")
        calibrate = bench.encoders is not None
        steps = limits.step_mm if limits is not None else None
        step = min(steps) if steps else 0.001
        positioning = 0.0
        src["positioning_sd_mm"] = Sourced(0.0, "unknown on hardware: a pilot run's noise has it")
    timing = timing_of_bench(bench, probe, limits)
    src["timing"] = Sourced(timing.sources, "the time model of orthod check")
    src["read_period_s"] = Sourced(timing.read_period_s, "the bench's sample_period_s")
    tol = max(0.001, step)
    return PlanInputs(
        bench=bench,
        bench_ref=bench_ref,
        travel=dict(travel),
        noise_sd_mm=noise,
        half_range_mm=nominal.half_range_min_mm,
        face_mm=face,
        zero_mm=nominal.zero_mm,
        drift_mm_per_min=vec3(drift),
        settle_s=settle,
        resolution_mm=bench.sensor_resolution_mm(),
        timing=timing,
        calibrate=calibrate,
        misalignment_rad=nominal.misalignment_rad,
        tolerance_mm=tol,
        positioning_sd_mm=positioning,
        sources=src,
        nominal=nominal,
    )


def inputs_from_run(inputs: PlanInputs, run_dir: Path) -> PlanInputs:
    """Replace the nominal noise, drift and time per point by a pilot run's measured ones."""
    import json

    import yaml

    from orthod.config import CampaignConfig as _C
    from orthod.store import read_samples

    results_path = run_dir / "results.json"
    if not results_path.exists():
        raise UserInputError(f"--from {run_dir}: no results.json (not a completed run)")
    try:
        results = json.loads(results_path.read_text())
        stored = yaml.safe_load((run_dir / "campaign.yaml").read_text())
        pilot = _C.model_validate(stored)
    except (OSError, ValueError) as exc:
        raise UserInputError(f"--from {run_dir}: cannot read the run ({exc})") from None
    rows = read_samples(run_dir / "samples.csv")
    if not rows:
        raise UserInputError(f"--from {run_dir}: samples.csv has no points")
    pilot_bench = pilot.bench if isinstance(pilot.bench, BenchConfig) else inputs.bench
    pilot_timing = timing_of_bench(pilot_bench, pilot)
    n = pilot.acquisition.samples_per_point
    conv = pilot_timing.distinct_conversions(n)
    noise_pp = ((results.get("method") or {}).get("uncertainty") or {}).get("noise_sd_mm") or {}
    if noise_pp:
        per_read = max(float(v) for v in noise_pp.values()) * math.sqrt(conv)
        inputs.noise_sd_mm = per_read
        inputs.sources["noise_sd_mm"] = Sourced(
            per_read,
            f"{run_dir}: results.json method.uncertainty.noise_sd_mm (per point) × √{conv} distinct "
            "conversions per point",
        )
    drift = results.get("drift") or {}
    if drift:
        rates = vec3(float((drift.get(s) or {}).get("rate_mm_per_min", 0.0)) for s in "abc")
        inputs.drift_mm_per_min = rates
        inputs.sources["drift_mm_per_min"] = Sourced(
            list(rates), f"{run_dir}: results.json drift.*.rate_mm_per_min"
        )
    # the pilot's time per point beyond what the model predicts for the pilot itself
    plan = build_plan(pilot)
    from orthod.campaign.timing import start_of

    predicted = campaign_time(
        plan, pilot, pilot_timing, pilot_bench.travel_mm or UNBOUNDED, start_of(pilot_bench)
    )
    times = sorted(r.time_s for r in rows)
    measured = times[-1]
    model_last = max(predicted.point_time_s.get(r.key, 0.0) for r in rows)
    extra = (measured - model_last) / len(rows)
    from orthod.campaign.timing import with_pilot

    inputs.timing = with_pilot(
        inputs.timing,
        extra,
        f"{run_dir}: {measured:.1f} s over {len(rows)} points, {extra:+.3f} s per point "
        "beyond the model",
    )
    inputs.sources["time_per_point_extra_s"] = Sourced(
        extra, f"{run_dir}: samples.csv time_s against the time model"
    )
    inputs.settle_s = pilot.acquisition.settle_s
    inputs.sources["settle_s"] = Sourced(inputs.settle_s, f"{run_dir}: the pilot's settle_s")
    return inputs


# -- designs -------------------------------------------------------------------
def max_length_mm(inputs: PlanInputs, directions: dict[str, Vec3]) -> tuple[float, str]:
    """The longest line every trajectory can run, and what limits it (in words)."""
    r = inputs.half_range_mm
    a = inputs.approach_mm
    room = r * (1 - RANGE_MARGIN)
    if inputs.nominal is not None:
        # and what orthod check keeps free for the geometry the prediction ignores
        room = min(room, inputs.nominal.room_mm())
    # axial: the whole line and its approach points within ±R of mid-range
    axial = 2 * (room - a)
    # lateral: the run-out over half the line within the lateral sensors' range
    lateral = 2 * room / max(inputs.misalignment_rad, 1e-9)
    spot_room = 0.5 * inputs.face_mm - FACE_MARGIN_MM
    if inputs.nominal is not None:
        spot_room = min(spot_room, inputs.nominal.spot_room_mm(inputs.face_mm))
    face = 2 * (spot_room - a)
    limits = {
        f"the sensors' ±{r:g} mm range": axial,
        "the lateral sensors' range over the run-out": lateral,
        f"the {inputs.face_mm:g} mm faces (the spots stay on them)": face,
    }
    for name, d in directions.items():
        room_t = math.inf
        for i, axis in enumerate(AXES):
            if abs(d[i]) < 1e-12:
                continue
            lo, hi = inputs.travel[axis]
            z = inputs.zero_mm[i]
            room_t = min(room_t, (min(z - lo, hi - z) - a) / abs(d[i]))
        limits[f"trajectory {name}'s travel about the sensors' zero"] = 2 * room_t
    what = min(limits, key=lambda k: limits[k])
    return limits[what], what


def grid(v: float, step: float) -> float:
    """``v`` down onto the step grid (mm)."""
    return math.floor(v / step + 1e-9) * step


def positions_of(design: Design, step: float) -> list[float] | None:
    """End-weighted positions (mm from the start): two end clusters and the middle."""
    n, length = design.points, design.length_mm
    c = max(step, grid(CLUSTER_STEP_MM, step))
    k = (n - 1) // 2
    if (k - 1) * c >= length / 2 - c:
        return None
    lo = [round(i * c, 9) for i in range(k)]
    hi = [round(grid(length, step) - (k - 1 - i) * c, 9) for i in range(k)]
    mid = [round(grid(length / 2, step), 9)] if n - 2 * k == 1 else []
    return lo + mid + hi


def build_campaign(
    design: Design, inputs: PlanInputs, names: list[str], threshold_deg: float, name: str
) -> CampaignConfig | None:
    """The campaign of a design (None when it does not fit the step grid)."""
    step = inputs.tolerance_mm  # ≥ one step of every axis
    trajs = []
    for n in names:
        d = np.asarray(AXIS_DIRECTIONS[n])
        t: dict[str, Any] = {"name": n, "direction": n}
        if design.spacing == "uniform":
            s = grid(design.length_mm / (design.points - 1), step)
            if s <= 0:
                return None
            span = s * (design.points - 1)
            t.update(step_mm=round(s, 9), points=design.points)
        else:
            pos = positions_of(design, step)
            if pos is None:
                return None
            span = pos[-1]
            t["positions_mm"] = pos
        start = np.asarray(inputs.zero_mm) - 0.5 * span * d
        start = np.round(start / step) * step
        t["start_mm"] = [round(float(v), 6) for v in start]
        trajs.append(t)
    acq: dict[str, Any] = {
        "settle_s": round(inputs.settle_s, 6),
        "samples_per_point": design.reads,
        "approach_mm": inputs.approach_mm,
        "position_tolerance_mm": inputs.tolerance_mm,
        "passes": design.passes,
    }
    return CampaignConfig.model_validate(
        {
            "name": name,
            "bench": inputs.bench_ref,
            "trajectories": trajs,
            "acquisition": acq,
            "analysis": {"threshold_deg": threshold_deg},
            "output": {"dir": "runs"},
        }
    )


def noise_dof(campaign: CampaignConfig) -> float:
    """The fewest residual degrees of freedom any sensor's noise estimate has."""
    passes = campaign.acquisition.passes
    per = [0.0, 0.0, 0.0]
    for t in campaign.trajectories:
        d = t.unit_direction
        extra = 1.0 if passes == 2 else 0.0
        for k in range(3):
            if abs(d[k]) < 0.5:  # sensor k reads across this line
                per[k] += t.n_points * passes - 2 - extra
    lateral = [v for v in per if v > 0]
    return min(lateral) if lateral else 0.0


def evaluate(
    design: Design, inputs: PlanInputs, names: list[str], threshold: float
) -> Evaluation | None:
    """The design's predicted U per pair (the estimator's closed form), drift bias, time."""
    campaign = build_campaign(design, inputs, names, threshold, "plan")
    if campaign is None:
        return None
    plan = build_plan(campaign)
    b = campaign_time(plan, campaign, inputs.timing, inputs.travel, _start(inputs))
    var = point_var(inputs, design.reads, typical_move_mm(design))
    sigma = np.eye(3) * var
    dirs = np.array([plan.trajectories[j].direction for j in range(len(names))])
    travel, taus, passes = [], [], []
    for t in plan.trajectories:
        pts = t.points + t.returns
        d = np.asarray(t.direction)
        p0 = np.asarray(t.points[0].target)
        travel.append(np.array([float((np.asarray(p.target) - p0) @ d) for p in pts]))
        taus.append(np.array([b.point_time_s[p.key] / 60.0 for p in pts]))
        passes.append(np.array([p.pass_ for p in pts], dtype=float))
    sxx = np.array([float(np.sum((tr - tr.mean()) ** 2)) for tr in travel])
    analysis = campaign.analysis.effective()
    drift_in = None
    beta1 = None
    type_b = type_b_of(analysis, calibrated=inputs.calibrate and len(names) == 3)
    if design.passes == 2:
        fit = fit_drift(
            [np.zeros((1, len(tr), 3)) for tr in travel],
            travel,
            taus,
            passes,
        )
        drift_in = (fit.beta[0], fit.info[0])
    else:
        # one pass: a drift adds rate × dτ/dt to each line's slope (min/mm)
        beta1 = np.array(
            [
                float(np.polyfit(tr, tau, 1)[0]) if len(tr) > 1 else 0.0
                for tr, tau in zip(travel, taus, strict=True)
            ]
        )
    # the analysis calibrates only on three independent directions (analysis._calibration)
    calibrate = inputs.calibrate and int(np.linalg.matrix_rank(dirs, tol=1e-3)) == 3
    cf = unc.closed_form(
        dirs,
        sxx,
        dirs,
        sigma,
        calibrate,
        type_b,
        analysis.sensors.linearity_mm,
        drift=drift_in,
    )
    u = np.degrees(cf.u)
    pair_names = [p for _, _, p in pair_list(names)]
    if beta1 is not None:
        bias = np.degrees(
            predicted_drift_bias(cf.jac_slopes, beta1, np.asarray(inputs.drift_mm_per_min))
        )
    else:
        bias = np.zeros(len(pair_names))
    total = np.sum(list(cf.variances.values()), axis=0)
    scaling = np.sum([v for k, v in cf.variances.items() if k in NOISE_TERMS], axis=0)
    shares = {
        p: {k: float(v[i] / total[i]) if total[i] > 0 else 0.0 for k, v in cf.variances.items()}
        for i, p in enumerate(pair_names)
    }
    return Evaluation(
        design=design,
        campaign=campaign,
        U_deg={p: float(K * u[i]) for i, p in enumerate(pair_names)},
        bias_deg={p: float(bias[i]) for i, p in enumerate(pair_names)},
        shares=shares,
        duration_s=b.total_s,
        breakdown_s=b.as_dict(),
        dof=noise_dof(campaign),
        scaling_rad2={p: float(scaling[i]) for i, p in enumerate(pair_names)},
        fixed_rad2={p: float(total[i] - scaling[i]) for i, p in enumerate(pair_names)},
        point_var_mm2=var,
        acquired=plan.total_points,
    )


def point_var(inputs: PlanInputs, reads: int, move_mm: float = 0.0) -> float:
    """Per-point noise variance (mm²) of ``reads`` reads: read noise² / distinct
    conversions, plus the carriage's landing scatter across the line after moves of
    ``move_mm`` (within the closed loop's tolerance: uniform over ±tolerance at most),
    floored at the readings' resolution²/12."""
    conv = inputs.timing.distinct_conversions(reads)
    sd = inputs.noise_sd_mm / math.sqrt(max(conv, 1))
    landing = min(inputs.positioning_sd_mm * min(1.0, move_mm), inputs.tolerance_mm / math.sqrt(3))
    # a lateral axis the closed loop corrects (probability p) stands one step from where
    # it stands uncorrected: a two-state scatter of variance p(1 − p)·step²
    corr = inputs.timing.corrections
    p = corr.p_axis(move_mm, True) if corr is not None else 0.0
    steps = p * (1.0 - p) * inputs.tolerance_mm**2
    return max(sd * sd + landing * landing + steps, inputs.resolution_mm**2 / 12.0, 1e-30)


def typical_move_mm(design: Design) -> float:
    """The length of most of a design's moves from point to point, mm."""
    if design.spacing == "uniform":
        return design.length_mm / (design.points - 1)
    return CLUSTER_STEP_MM


@dataclass(frozen=True)
class Scaled:
    """A design's predictions at another number of reads, scaled from an evaluation."""

    U_deg: dict[str, float]
    bias_deg: dict[str, float]
    duration_s: float
    margin: float

    def meets(self, target: float) -> bool:
        return max(self.U_deg.values()) * self.margin <= target and all(
            abs(self.bias_deg[p]) <= self.U_deg[p] / 4 for p in self.U_deg
        )

    @property
    def effective_U(self) -> float:
        return max(max(self.U_deg[p], 4 * abs(self.bias_deg[p])) for p in self.U_deg)


def scaled(e: Evaluation, inputs: PlanInputs, reads: int) -> Scaled:
    """``e``'s predictions with ``reads`` reads per point: the noise terms scale with the
    per-point variance, the time with the reads (each read one read spacing), the one-pass
    drift bias with the time per point."""
    f = point_var(inputs, reads, typical_move_mm(e.design)) / e.point_var_mm2
    u = {p: K * math.degrees(math.sqrt(e.scaling_rad2[p] * f + e.fixed_rad2[p])) for p in e.U_deg}
    gap = inputs.timing.reads_s(2) - inputs.timing.reads_s(1)
    dt = e.acquired * gap * (reads - e.design.reads)
    dur = e.duration_s + dt
    per = dur / e.duration_s if e.duration_s > 0 else 1.0
    return Scaled(u, {p: b * per for p, b in e.bias_deg.items()}, dur, e.margin)


def _start(inputs: PlanInputs) -> Vec3 | None:
    from orthod.campaign.timing import start_of

    return start_of(inputs.bench)


def _point_counts(min_points: int) -> list[int]:
    out, n = [], float(min_points)
    while n <= MAX_POINTS:
        out.append(round(n))
        n *= 1.4
    return sorted(set(out))


def _fewest_reads(e: Evaluation, inputs: PlanInputs, target: float, most: int) -> int | None:
    """The fewest reads (≤ ``most``) at which the scaled predictions meet the target."""
    if not scaled(e, inputs, most).meets(target):
        return None
    a, z = 0, most
    while z - a > 1:
        mid = (a + z) // 2
        if scaled(e, inputs, mid).meets(target):
            z = mid
        else:
            a = mid
    return z


def _most_reads(e: Evaluation, inputs: PlanInputs, max_time_s: float) -> int:
    """The most reads (≥ 1) whose scaled duration stays within ``max_time_s``."""
    if scaled(e, inputs, MAX_READS).duration_s <= max_time_s:
        return MAX_READS
    a, z = 1, MAX_READS
    while z - a > 1:
        mid = (a + z) // 2
        if scaled(e, inputs, mid).duration_s <= max_time_s:
            a = mid
        else:
            z = mid
    return a


def search(
    inputs: PlanInputs,
    names: list[str],
    *,
    threshold_deg: float,
    target_U_deg: float,
    max_time_s: float,
    angles_only: bool,
) -> tuple[Evaluation | None, Evaluation | None, str]:
    """(fastest design meeting the target within the time, best design within the time
    by U, what limits the line length). Either may be None (nothing fits at all).

    For each passes, spacing and number of points, one evaluation at a probe number of
    reads gives the others by scaling (:func:`scaled`); the reads it picks are then
    evaluated in full, and raised until the full evaluation meets the target too."""
    dirs = {n: AXIS_DIRECTIONS[n] for n in names}
    length, why = max_length_mm(inputs, dirs)
    if length <= 0:
        return None, None, why
    spacings: list[Spacing] = ["uniform", "end-weighted"] if angles_only else ["uniform"]

    def ev(n_pts: int, reads: int, passes: int, spacing: Spacing) -> Evaluation | None:
        return evaluate(Design(length, n_pts, reads, passes, spacing), inputs, names, threshold_deg)

    best_ok: Evaluation | None = None
    best_any: Evaluation | None = None
    for passes in (1, 2):
        min_pts = max(3, math.ceil((MIN_NOISE_DOF / (len(names) - 1) + 2 + passes - 1) / passes))
        for spacing in spacings:
            worse = 0
            last_s = math.inf
            for n_pts in _point_counts(min_pts):
                if spacing == "end-weighted" and n_pts < 5:
                    continue
                probe = ev(n_pts, 16, passes, spacing)
                if probe is None or scaled(probe, inputs, 1).duration_s > max_time_s:
                    break  # more points take longer still
                most = _most_reads(probe, inputs, max_time_s)
                top = ev(n_pts, most, passes, spacing)
                assert top is not None
                if best_any is None or top.effective_U < best_any.effective_U:
                    best_any = top
                reads = _fewest_reads(probe, inputs, target_U_deg, most)
                found = None
                for _ in range(8):
                    if reads is None or reads > most:
                        break
                    e = ev(n_pts, reads, passes, spacing)
                    assert e is not None
                    if e.meets(target_U_deg):
                        found = e
                        break
                    reads = _fewest_reads(e, inputs, target_U_deg, most)
                    if reads is not None and reads <= e.design.reads:
                        reads = e.design.reads + max(1, e.design.reads // 50)
                if found is None:
                    continue
                if best_ok is None or found.duration_s < best_ok.duration_s:
                    best_ok = found
                # the time over the points is convex: stop two counts past its minimum
                worse = worse + 1 if found.duration_s >= last_s else 0
                last_s = min(last_s, found.duration_s)
                if worse >= 2:
                    break
    return best_ok, best_any, why


# -- words ---------------------------------------------------------------------
def _dominant(e: Evaluation) -> tuple[str, str, float]:
    """(worst pair, its dominant budget component, that component's share of u²)."""
    pair = max(e.U_deg, key=lambda p: e.U_deg[p])
    comp = max(e.shares[pair], key=lambda k: e.shares[pair][k])
    return pair, comp, e.shares[pair][comp]


def limiting_text(
    reachable: bool,
    best: Evaluation,
    needed: Evaluation | None,
    target: float,
    max_time_s: float,
    why_length: str,
    inputs: PlanInputs,
) -> str:
    """What limits the plan, in words; when out of reach, what would reach it."""
    pair, comp, share = _dominant(best)
    d = best.design
    head = (
        f"{comp} ({share:.0%} of u² on {pair}); lines of {d.length_mm:.3g} mm, "
        f"as long as {why_length} allows"
    )
    if reachable:
        return head
    worst = best.effective_U
    ratio = worst / target
    parts = [
        f"U {worst:.3g}° on {pair} is the best within {max_time_s / 60:g} min, against "
        f"the target {target:.3g}°: {head}"
    ]
    ways = []
    if needed is not None:
        minutes = math.ceil(needed.duration_s / 60)
        ways.append(f"about {minutes} min of bench time (--max-time-min {minutes})")
    noise_part = share if comp in (unc.NOISE, unc.CALIBRATION) else 0.0
    if noise_part > 0.5:
        ways.append(
            f"a sensor with about {ratio:.2g}× less noise per read "
            f"({inputs.noise_sd_mm / ratio:.2g} mm instead of {inputs.noise_sd_mm:.2g} mm)"
        )
        more = "bigger faces" if "faces" in why_length else "more range"
        ways.append(f"lines about {ratio:.2g}× longer than {d.length_mm:.3g} mm ({more})")
    if comp == unc.DRIFT:
        ways.append("a bench that drifts less")
    if ways:
        parts.append("would reach it: " + ", or ".join(ways))
    else:
        parts.append(f"{comp} alone exceeds the target; no campaign on this bench reaches it")
    return "; ".join(parts)


def plan_campaign(
    inputs: PlanInputs,
    *,
    threshold_deg: float = 0.05,
    tur: float = 4.0,
    pairs: list[str] | None = None,
    max_time_min: float = 120.0,
    angles_only: bool = False,
    name: str = "decide",
) -> PlanResult:
    """The plan (see module): the fastest campaign reaching U ≤ T/R on the requested
    pairs within ``max_time_min``, else the best campaign within it."""
    pairs = pairs or ["xy", "xz", "yz"]
    names = sorted({c for p in pairs for c in p}, key="xyz".index)
    if len(names) < 2:
        raise UserInputError(f"--pairs {','.join(pairs)}: a pair needs two axes")
    target = threshold_deg / tur
    max_time_s = max_time_min * 60.0
    ok, best_any, why = search(
        inputs,
        names,
        threshold_deg=threshold_deg,
        target_U_deg=target,
        max_time_s=max_time_s,
        angles_only=angles_only,
    )
    if best_any is None:
        raise UserInputError(
            f"no campaign fits this bench within {max_time_min:g} min: {why} leaves no line, "
            "or one point per line takes longer than that"
        )
    reachable = ok is not None
    best = ok if ok is not None else best_any
    needed = None
    if not reachable:
        needed, _, _ = search(
            inputs,
            names,
            threshold_deg=threshold_deg,
            target_U_deg=target,
            max_time_s=1e7,
            angles_only=angles_only,
        )
    limiting = limiting_text(reachable, best, needed, target, max_time_s, why, inputs)
    best.campaign = best.campaign.model_copy(update={"name": name})
    return PlanResult(
        reachable=reachable,
        best=best,
        target_U_deg=target,
        threshold_deg=threshold_deg,
        tur=tur,
        pairs=[p for p in best.U_deg if p in pairs],
        limiting=limiting,
        inputs=inputs,
    )


def campaign_dict(result: PlanResult) -> dict[str, Any]:
    """The planned campaign as the file holds it."""
    data = result.best.campaign.model_dump(mode="json", exclude_none=True)
    if not isinstance(result.inputs.bench_ref, str):
        data["bench"] = result.inputs.bench.model_dump(mode="json", exclude_none=True)
    # keep the file to what was chosen: defaults left out
    data["analysis"] = {"threshold_deg": result.threshold_deg}
    data["acquisition"].pop("max_corrections", None)
    return data


def summary(result: PlanResult) -> dict[str, Any]:
    """The summary document (docs/reference.md §11)."""
    e = result.best
    return {
        "reachable": result.reachable,
        "threshold_deg": result.threshold_deg,
        "tur": result.tur,
        "target_U_deg": result.target_U_deg,
        "pairs": {p: {"U_deg": e.U_deg[p], "drift_bias_deg": e.bias_deg[p]} for p in result.pairs},
        "duration_s": e.duration_s,
        "breakdown_s": e.breakdown_s,
        "passes": e.design.passes,
        "limiting": result.limiting,
        "inputs": {k: v.as_dict() for k, v in result.inputs.sources.items()}
        | {
            "length_mm": {"value": e.design.length_mm, "source": "the longest the bench allows"},
            "spacing": {
                "value": e.design.spacing,
                "source": "--angles-only"
                if e.design.spacing != "uniform"
                else "uniform (straightness needs it)",
            },
        },
        "campaign": campaign_dict(result),
    }


def check_planned(result: PlanResult) -> list[str]:
    """The planned campaign's travel problems (none expected: a planner bug otherwise)."""
    plan = build_plan(result.best.campaign)
    return [p.message for p in check_travel(plan, result.inputs.travel)]


__all__ = [
    "Design",
    "Evaluation",
    "PlanInputs",
    "PlanResult",
    "inputs_from_run",
    "inputs_of_bench",
    "plan_campaign",
    "summary",
]
