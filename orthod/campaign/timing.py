"""The one time model of a campaign: what ``orthod check`` predicts and ``orthod plan`` minimises.

A campaign's bench time is walked event by event in the order the
sequencer acts (:mod:`orthod.campaign.sequencer`): the positioner's own
moves (:class:`orthod.campaign.positioning.Positioner`, backlash take-up
included) on a stage that only keeps time, then at each point the expected
closed-loop corrections, the settle, the encoder reads and the sensor reads
spaced by the module's conversion period. Each move lasts what the
controller makes of it — the feed clamped to the axes' max rates, a
trapezoidal speed profile at their acceleration
(:func:`drivers.base.move_time_s`) — plus, on real hardware, the wire's
transactions around it (sending the move, polling for Idle).

Every number comes from the bench (:func:`timing_of_bench`): a simulated
bench's ``sim:`` keys, or on hardware the controller's ``$$`` and the buses'
baud rates; ``orthod plan --from RUN_DIR`` replaces them by a pilot run's
(:func:`timing_from_run`). Times in s, lengths in mm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from drivers.base import AXES, Stage, StageLimits, Vec3, move_time_s, vec3
from orthod.campaign.plan import Plan, read_spacing_s
from orthod.campaign.positioning import Positioner
from orthod.config import BenchConfig, CampaignConfig

#: the GRBL driver's wait between status polls while a move runs (drivers.grbl.stage)
GRBL_POLL_S = 0.05
#: bytes of one Modbus RTU read of a few registers: request 8, reply 5 + 2 per register
MODBUS_REQUEST_BYTES = 8
#: bits per byte on an RS-485 line with one start and one stop bit and no parity (8N1 + guard)
BITS_PER_BYTE = 11
#: a Modbus slave's turnaround between request and reply (ADAM-4000 class: a few ms)
MODBUS_TURNAROUND_S = 0.003
#: one GRBL exchange (a line and its answer, or '?' and a status report) over USB serial
GRBL_EXCHANGE_S = 0.004


#: no travel limits (a bench that leaves them to the controller): nothing to clamp to
UNBOUNDED: dict[str, tuple[float, float]] = dict.fromkeys(AXES, (-math.inf, math.inf))


@dataclass(frozen=True)
class Motion:
    """How the controller moves the stage: feed (mm/min), per-axis max rates
    (mm/min) and accelerations (mm/s²) where known, the step grid (mm)."""

    feed_mm_min: float
    max_rate_mm_min: Vec3 | None = None
    accel_mm_s2: Vec3 | None = None
    step_mm: Vec3 | None = None

    def move_s(self, start: Vec3, target: Vec3) -> float:
        return move_time_s(start, target, self.feed_mm_min, self.max_rate_mm_min, self.accel_mm_s2)


@dataclass(frozen=True)
class Timing:
    """What each event of a campaign costs on one bench (s), and where each value came from."""

    motion: Motion
    read_s: float  # one read of the three sensors (its transaction)
    encoders_s: float  # one read of the encoders (0 without encoders, or in-process)
    read_period_s: float  # the bench file's spacing of the reads of a point
    module_period_s: float  # the module's real conversion period (0: every read new)
    move_wait_poll_s: float = 0.0  # the driver polls for Idle this often (0: it is told)
    move_exchange_s: float = 0.0  # one exchange with the controller (a line, a status)
    has_encoders: bool = True
    #: expected closed-loop corrections at a point, as a function of the move's length
    corrections: CorrectionModel | None = None
    #: extra time at each point a pilot run measured beyond this model (s)
    point_extra_s: float = 0.0
    sources: dict[str, str] = field(default_factory=dict)

    def move_s(self, start: Vec3, target: Vec3) -> float:
        """One move as the bench takes it: the motion, and the wire's transactions around it."""
        t = self.motion.move_s(start, target)
        if self.move_exchange_s <= 0 and self.move_wait_poll_s <= 0:
            return t
        # status before, the command and its ok, then polls until Idle: each poll is an
        # exchange followed by the wait, the last one sees Idle
        cycle = self.move_wait_poll_s + self.move_exchange_s
        polls = math.ceil(t / cycle) if cycle > 0 else 0
        return 2 * self.move_exchange_s + polls * cycle + self.move_exchange_s

    def reads_s(self, samples: int) -> float:
        """The reads of one point: each read, the next no sooner than one read spacing after."""
        gap = max(self.read_s, read_spacing_s(self.read_period_s))
        return self.read_s + (samples - 1) * gap

    def distinct_conversions(self, samples: int) -> int:
        """How many of a point's reads return a new conversion of the module."""
        if samples <= 1 or self.module_period_s <= 0:
            return samples
        span = self.reads_s(samples) - self.read_s
        return min(samples, math.floor(span / self.module_period_s + 1e-9) + 1)


@dataclass(frozen=True)
class CorrectionModel:
    """Expected closed-loop corrections after a move (the positioner's rule).

    The carriage lands ``backlash_mm``/2 behind the command on every axis that
    last moved (lost motion) with a scatter of ``positioning_sd_mm`` × the
    move's length in mm (at most 1 mm); a correction is made where an axis is
    then more than the tolerance off and at least half a step from the
    command (a smaller error no whole step can improve). One correction move
    per such point, of one step, towards the lag; an axis the trajectory does
    not move then has its next command back behind it: the positioner takes
    up the backlash again with a return of ``approach_mm`` on that axis.
    Without rulers, none.
    """

    backlash_mm: float
    positioning_sd_mm: float
    tolerance_mm: float
    step_mm: float
    approach_mm: float = 0.0
    resolution_mm: float = 0.0  # the rulers' count: an error is seen to that

    def p_axis(self, length_mm: float, lagging: bool) -> float:
        """Probability that one axis is off after a move of ``length_mm``: by the lost
        motion and the scatter when it has moved before (``lagging``), by the scatter
        alone when not."""
        sd = self.positioning_sd_mm * min(1.0, length_mm)
        # the rulers round the position to a count: off means beyond the tolerance
        # by half a count
        limit = max(self.tolerance_mm + 0.5 * self.resolution_mm, 0.5 * self.step_mm)
        return self._p_off(0.5 * self.backlash_mm if lagging else 0.0, sd, limit)

    @staticmethod
    def _p_off(mean: float, sd: float, limit: float) -> float:
        """P(|N(mean, sd)| > limit)."""
        from statistics import NormalDist

        if sd <= 0:
            return 1.0 if abs(mean) > limit + 1e-12 else 0.0
        nd = NormalDist(mean, sd)
        return (1.0 - nd.cdf(limit)) + nd.cdf(-limit)


@dataclass(frozen=True)
class Breakdown:
    """A campaign's predicted bench time (s) by what it is spent on, and each point's time."""

    moves: float
    settle: float
    reads: float
    other: float
    #: (trajectory, index, pass) → time_s of the point's sample (s since the run's start)
    point_time_s: dict[tuple[str, int, int], float]

    @property
    def total_s(self) -> float:
        return self.moves + self.settle + self.reads + self.other

    def as_dict(self) -> dict[str, float]:
        return {
            "moves": self.moves,
            "settle": self.settle,
            "reads": self.reads,
            "other": self.other,
        }


class _TimingStage(Stage):
    """A stage that moves nothing and only adds up the time its moves would take."""

    name = "timing"

    def __init__(self, timing: Timing, travel: Mapping[str, tuple[float, float]], at: Vec3):
        self.timing = timing
        self.travel_mm = travel
        self.feed_mm_min = timing.motion.feed_mm_min
        self.at = at
        self.known = True  # False until the first move on a bench whose start is unknown
        self.spent = 0.0
        self.moves = 0
        self.last_length = 0.0
        self.moved = [False, False, False]  # axes that have moved (and so lag the command)

    def step_mm(self) -> Vec3 | None:
        return self.timing.motion.step_mm

    def connect(self) -> None:
        pass

    def home(self) -> None:
        pass

    def move_to(self, target: Vec3) -> None:
        length = math.dist(self.at, target)
        if self.known:
            self.spent += self.timing.move_s(self.at, target)
        self.known = True
        for i in range(3):
            self.moved[i] = self.moved[i] or abs(target[i] - self.at[i]) > 1e-12
        self.last_length = length
        self.moves += 1
        self.at = vec3(target)

    def position(self) -> Vec3:
        return self.at

    def stop(self) -> None:
        pass


def campaign_time(
    plan: Plan,
    campaign: CampaignConfig,
    timing: Timing,
    travel: Mapping[str, tuple[float, float]],
    start: Vec3 | None = None,
) -> Breakdown:
    """The campaign's bench time, walked as the sequencer runs it (see module).

    ``start``: where the stage stands when the run begins (None: unknown,
    the first move is not counted). Includes the runner's first move and
    reading at the first point (its pre-flight range check) on hardware.
    """
    acq = campaign.acquisition
    first = plan.trajectories[0].points[0].target
    stage = _TimingStage(timing, travel, start if start is not None else first)
    stage.known = start is not None
    pos = Positioner(
        stage,
        None,
        tolerance_mm=acq.position_tolerance_mm,
        max_corrections=acq.max_corrections,
        approach_mm=acq.approach_mm,
    )
    settle = reads = other = 0.0
    corrections = 0.0
    moved_before = 0.0
    times: dict[tuple[str, int, int], float] = {}
    step = min(timing.motion.step_mm) if timing.motion.step_mm else acq.position_tolerance_mm
    for traj in plan.trajectories:
        for pass_, points in ((0, traj.points), (1, traj.returns)):
            if not points:
                continue
            if acq.approach_mm > 0:
                appr = traj.reversal if pass_ else traj.approach
                if appr is not None:
                    pos.move_to(np.asarray(appr.target), correct=False)
                    if timing.has_encoders:
                        other += timing.encoders_s
                travel_dir = np.asarray(traj.direction) * (-1.0 if pass_ else 1.0)
                pos.approach_from(travel_dir)
            for p in points:
                before = stage.moves
                pos.goto(np.asarray(p.target))
                length = stage.last_length if stage.moves > before else 0.0
                if timing.has_encoders:
                    other += timing.encoders_s  # the landing's reading
                    if timing.corrections is not None and acq.max_corrections > 0:
                        c = _corrections_after(timing, pos, traj.direction, length, step)
                        corrections += c[0]
                        other += c[1]
                    other += timing.encoders_s  # the reading after settling
                settle += acq.settle_s
                reads += timing.reads_s(acq.samples_per_point)
                other += timing.point_extra_s
                moved_before = stage.spent + corrections
                times[p.key] = moved_before + settle + reads + other
    return Breakdown(
        moves=stage.spent + corrections,
        settle=settle,
        reads=reads,
        other=other,
        point_time_s=times,
    )


def _corrections_after(
    timing: Timing, pos: Positioner, direction: Vec3, length_mm: float, step_mm: float
) -> tuple[float, float]:
    """Expected (move time, encoder time) of the corrections after a move (s): one
    step towards the lag of any axis off, and the backlash take-up that a
    correction of an axis the trajectory does not move costs at the next point
    (see :class:`CorrectionModel`)."""
    model = timing.corrections
    assert model is not None
    p = [model.p_axis(length_mm, bool(pos.direction[i] != 0)) for i in range(3)]
    p_any = 1.0 - math.prod(1.0 - q for q in p)
    moves = p_any * timing.move_s((0.0, 0.0, 0.0), (step_mm, 0.0, 0.0))
    for i in range(3):
        if abs(direction[i]) < 1e-9 and pos.direction[i] != 0 and model.approach_mm > 0:
            back = [0.0, 0.0, 0.0]
            back[i] = model.approach_mm
            moves += p[i] * timing.move_s((0.0, 0.0, 0.0), vec3(back))
    return moves, p_any * timing.encoders_s


def _modbus_read_s(baud: int, registers: int) -> float:
    """One Modbus RTU read of ``registers`` registers at ``baud``: both frames and the
    slave's turnaround (s)."""
    nbytes = MODBUS_REQUEST_BYTES + 5 + 2 * registers
    return nbytes * BITS_PER_BYTE / baud + MODBUS_TURNAROUND_S


def timing_of_sim(bench: BenchConfig, campaign: CampaignConfig) -> Timing:
    """A simulated bench (in-process, on its clock): the ``sim:`` keys themselves."""
    sim = bench.sim
    assert sim is not None
    st = sim.stage
    step = 1.0 / st.steps_per_mm
    motion = Motion(
        feed_mm_min=st.feed_mm_min,
        max_rate_mm_min=(st.max_rate_mm_min,) * 3,
        accel_mm_s2=(st.accel_mm_s2,) * 3,
        step_mm=(step, step, step),
    )
    return Timing(
        motion=motion,
        read_s=sim.sensors.read_time_s,
        encoders_s=0.0,
        read_period_s=bench.sample_period_s,
        module_period_s=sim.sensors.sample_period_s,
        has_encoders=sim.encoders.enabled,
        corrections=CorrectionModel(
            backlash_mm=st.backlash_mm,
            positioning_sd_mm=st.positioning_sd_mm,
            tolerance_mm=campaign.acquisition.position_tolerance_mm,
            step_mm=step,
            approach_mm=campaign.acquisition.approach_mm,
            resolution_mm=sim.encoders.resolution_mm,
        )
        if sim.encoders.enabled
        else None,
        sources={
            "motion": "sim.stage (feed_mm_min, max_rate_mm_min, accel_mm_s2, steps_per_mm)",
            "reads": "sim.sensors.read_time_s and sample_period_s",
            "corrections": "sim.stage.backlash_mm and positioning_sd_mm",
        },
    )


def _encoder_count_mm(bench: BenchConfig) -> float:
    """One count of the bench's rulers, mm (0 when unknown)."""
    cpm = getattr(bench.encoders, "counts_per_mm", None)
    return 1.0 / float(cpm) if cpm else 0.0


def timing_of_hardware(
    bench: BenchConfig,
    campaign: CampaignConfig,
    *,
    max_rate_mm_min: Vec3 | None = None,
    accel_mm_s2: Vec3 | None = None,
    step_mm: Vec3 | None = None,
    source: str = "",
) -> Timing:
    """A hardware bench: the controller's rates where read (``$$``), the buses' baud rates."""
    sensors = bench.sensors
    assert sensors is not None
    bus = bench.buses[sensors.bus]
    channels = [c.channel for c in sensors.channels.values()]
    read_s = _modbus_read_s(bus.baudrate or 9600, max(channels) - min(channels) + 1)
    enc_s = 0.0
    ebus = bench.buses.get(bench.encoders.bus) if bench.encoders and bench.encoders.bus else None
    if ebus is not None and bench.encoders is not None:
        # three signed 32-bit counters (6 registers), or a DRO's ASCII line (~40 bytes)
        if bench.encoders.driver == "modbus-counter":
            enc_s = _modbus_read_s(ebus.baudrate or 9600, 6)
        else:
            enc_s = 40 * BITS_PER_BYTE / (ebus.baudrate or 9600)
    motion = Motion(
        feed_mm_min=bench.feed_mm_min,
        max_rate_mm_min=max_rate_mm_min,
        accel_mm_s2=accel_mm_s2,
        step_mm=step_mm,
    )
    step = min(step_mm) if step_mm else campaign.acquisition.position_tolerance_mm
    return Timing(
        motion=motion,
        read_s=read_s,
        encoders_s=enc_s,
        read_period_s=bench.sample_period_s,
        module_period_s=bench.sample_period_s,
        move_wait_poll_s=GRBL_POLL_S,
        move_exchange_s=GRBL_EXCHANGE_S,
        has_encoders=bench.encoders is not None,
        # nothing is known of the carriage's landing (no corrections counted) until a
        # pilot run says (orthod plan --from)
        corrections=CorrectionModel(
            backlash_mm=0.0,
            positioning_sd_mm=0.0,
            tolerance_mm=campaign.acquisition.position_tolerance_mm,
            step_mm=step,
            approach_mm=campaign.acquisition.approach_mm,
            resolution_mm=_encoder_count_mm(bench),
        )
        if bench.encoders is not None
        else None,
        sources={
            "motion": source or "bench stage.feed_mm_min (the controller was not read)",
            "reads": f"Modbus RTU frames at bus {sensors.bus!r}'s baud rate",
        },
    )


def _per_axis(limits: StageLimits, name: str) -> Vec3 | None:
    """One per-axis field of the controller's limits, when every axis states it."""
    values = [getattr(a, name) for a in limits.axes]
    return None if any(v is None for v in values) else vec3(values)


def timing_of_bench(
    bench: BenchConfig, campaign: CampaignConfig, limits: StageLimits | None = None
) -> Timing:
    """The bench's timing: a simulated bench's keys, or a hardware bench's buses and,
    with the controller's ``limits`` read (:meth:`drivers.base.Stage.limits`: per axis
    the max rate, the acceleration, the step), its rates and accelerations."""
    if bench.sim is not None:
        return timing_of_sim(bench, campaign)
    if limits is None:
        return timing_of_hardware(bench, campaign)
    return timing_of_hardware(
        bench,
        campaign,
        max_rate_mm_min=_per_axis(limits, "max_rate_mm_min"),
        accel_mm_s2=_per_axis(limits, "accel_mm_s2"),
        step_mm=limits.step_mm,
        source=f"{limits.controller}'s max rates, accelerations and steps ({limits.source})",
    )


def start_of(bench: BenchConfig) -> Vec3 | None:
    """Where the stage stands when a run starts, where known (a simulated bench's home)."""
    return vec3(bench.sim.stage.home_mm) if bench.sim is not None else None


def set_duration(plan: Plan, campaign: CampaignConfig, bench: BenchConfig, timing: Timing) -> None:
    """Put the campaign's predicted bench time into ``plan`` (duration_s, breakdown_s).

    With ``acquisition.until: decided`` it is the planned maximum: every round, each
    with its own traversal and approaches (:mod:`orthod.campaign.rounds`)."""
    timed = plan
    acq = campaign.acquisition
    if acq.decided:
        from orthod.campaign.rounds import in_rounds, round_order

        timed = round_order(in_rounds(plan, acq.looks_planned, acq.approach_mm))
    b = campaign_time(timed, campaign, timing, bench.travel_mm or UNBOUNDED, start_of(bench))
    plan.duration_s = b.total_s
    plan.breakdown_s = b.as_dict()


def with_pilot(timing: Timing, extra_s: float, source: str) -> Timing:
    """The timing with a pilot run's measured extra time per point (s) added."""
    sources = dict(timing.sources)
    sources["time per point"] = source
    return replace(timing, point_extra_s=extra_s, sources=sources)


__all__ = [
    "AXES",
    "Breakdown",
    "CorrectionModel",
    "Motion",
    "Timing",
    "campaign_time",
    "set_duration",
    "start_of",
    "timing_of_bench",
    "timing_of_hardware",
    "timing_of_sim",
    "with_pilot",
]
