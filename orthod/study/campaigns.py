"""Many simulated campaigns of one simulated bench at once (the Monte Carlo study).

The bench is a :class:`sim_backends.config.SimConfig` — the ``sim:`` mapping
of a bench file, every key of it — and the campaign a
:class:`orthod.config.CampaignConfig` planned by :func:`orthod.campaign.plan.build_plan`.
What one in-process run does (:class:`sim_backends.bench.BenchModel` driven by
:class:`orthod.campaign.sequencer.Sequencer` through :class:`orthod.campaign.positioning.Positioner`)
is done here for B campaigns in parallel, vectorised over the leading axis:

- Geometry from a :class:`BenchModel` of the same config: stage axes (true
  angles, whole-stage rotation), the sensors' zero (``gauge_block.zero_at_mm``
  or the campaign's work centre, as ``orthod run`` centres them), the axes'
  straightness (the model's own, evaluated at the planned targets: it varies
  over tens of mm, the landings differ by microns), the block's face normals
  (rotation, face squareness) and the sensor beams (tilt). A reading is the
  ray–plane distance of BenchModel.true_readings_mm,
  −(D·n_i)/(b_i·n_i) for a block displacement D.
- Motion as the model and the positioner do it: moves to whole steps, the
  backlash lag of the model's last direction, landing scatter growing with
  the move, the positioner's backlash take-up on reversal and its closed-loop
  corrections on the (quantised) rulers; time advances by the moves at the
  feed rate clamped to the max rate with the controller's acceleration, the
  settle, and the reads.
- Reads as the sequencer takes them: spaced by the read spacing of the
  bench's ``sample_period_s``; each returns the module's latest conversion
  (conversion k at k·period; reads of one conversion repeat its noise), the
  noise of a conversion with the vibration of a move not yet settled, the
  sensors' drift at the conversion's time, glitches, the HG-C's analog output
  and the 16-bit ADC of the bench's encoding.

The campaign may vary from one simulated campaign to the next beyond the
noise (``Vary``): beam tilts and block rotation drawn afresh (each campaign
a different assembly), the drift's signs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.analog import preset_scale, volts_step
from drivers.base import AXES, trapezoid_s
from orthod.campaign.plan import Plan, PlannedPoint, PlannedTrajectory, read_spacing_s, work_centre
from orthod.config import CampaignConfig
from orthod.estimate.batch import angles_between
from sim_backends.bench import BenchModel, rotation_matrices, tilted
from sim_backends.config import SimConfig


@dataclass(frozen=True)
class CampaignDraws:
    """Per campaign, what varies beyond the noise (None: the bench's own value)."""

    tilt_deg: np.ndarray | None = None  # (B, 3, 2) two tilt angles of each beam
    block_rotation_deg: np.ndarray | None = None  # (B, 3) θu, θv, θw of the block
    drift_sign: np.ndarray | None = None  # (B, 3) ±1 on each sensor's drift rate


@dataclass(frozen=True)
class SimulatedCampaigns:
    """B simulated campaigns' samples, per trajectory in campaign order."""

    names: list[str]
    index: list[np.ndarray]  # (M_j,) point index of each row, in the order taken
    passes: list[np.ndarray]  # (M_j,) 0 out, 1 back
    readings: list[np.ndarray]  # (B, M_j, 3) mean readings u, v, w, mm (Q-UVW)
    encoders: list[np.ndarray]  # (B, M_j, 3) ruler readings, mm (O-XYZ)
    time_s: list[np.ndarray]  # (B, M_j) s since the run's start, after the point's reads
    stage_dirs: np.ndarray  # (J, 3) unit command direction of each trajectory, O-XYZ
    true_angles_rad: np.ndarray  # (P,) included angles of the realised trajectory directions
    drift_mm_per_min: np.ndarray  # (B, 3) each campaign's drift rates of sensors a, b, c
    resolution_mm: float  # one ADC step of the readings, mm

    def travel(self) -> list[np.ndarray]:
        """(B, M_j) mm along each trajectory's command direction, from the encoders."""
        return [(e - e[:, :1, :]) @ u for e, u in zip(self.encoders, self.stage_dirs, strict=True)]


class _Batch:
    """The state of B benches and their positioners (see module)."""

    def __init__(self, cfg: SimConfig, model: BenchModel, b: int, rng: np.random.Generator):
        st = cfg.stage
        self.cfg, self.model, self.b, self.rng = cfg, model, b, rng
        home = np.array(st.home_mm, dtype=float)
        self.commanded = np.tile(home, (b, 1))
        self.actual = self.commanded.copy()
        self.last_dir = np.zeros((b, 3))  # the model's backlash state
        self.pos_command = self.commanded.copy()  # the positioner's last command
        self.pos_dir = np.zeros((b, 3))  # the positioner's approach direction
        self.clock = np.zeros(b)
        self.move_end = np.full(b, -1e9)
        self.spm = st.steps_per_mm
        self.speed = st.feed_mm_min / 60.0
        self.lo = np.array([st.travel_mm[a][0] for a in AXES])
        self.hi = np.array([st.travel_mm[a][1] for a in AXES])

    # -- BenchModel.move on whole steps (SimStage.move_to) ----------------------
    def move(self, mask: np.ndarray, target: np.ndarray) -> None:
        if not mask.any():
            return
        st = self.cfg.stage
        tgt = np.round(np.broadcast_to(target, (self.b, 3)) * self.spm) / self.spm
        delta = tgt - self.commanded
        dist = np.linalg.norm(delta, axis=-1)
        direction = np.sign(delta)
        last = np.where(direction != 0, direction, self.last_dir)
        lag = last * (st.backlash_mm / 2)
        sd = st.positioning_sd_mm * np.minimum(1.0, dist)
        scatter = self.rng.normal(size=(self.b, 3)) * (sd * (dist > 0))[:, None]
        m = mask[:, None]
        self.last_dir = np.where(m, last, self.last_dir)
        self.actual = np.where(m, tgt - lag + scatter, self.actual)
        self.commanded = np.where(m, tgt, self.commanded)
        # the controller's rate clamp and acceleration (drivers.base.move_time_s), the
        # same limit on every axis: along the move, the limit over the largest component
        lead = np.max(np.abs(delta), axis=-1) / np.maximum(dist, 1e-9)
        lead = np.maximum(lead, 1e-12)
        v = np.minimum(self.speed, st.max_rate_mm_min / 60.0 / lead)
        took = np.where(
            dist > 0, trapezoid_s(np.maximum(dist, 1e-9), v, st.accel_mm_s2 / lead), 0.0
        )
        self.clock = np.where(mask, self.clock + took, self.clock)
        self.move_end = np.where(mask, self.clock, self.move_end)

    def encoders(self) -> np.ndarray:
        res = self.cfg.encoders.resolution_mm
        return np.asarray(np.round(np.round(self.actual / res) * res, 9))

    # -- Positioner.goto / move_to ---------------------------------------------
    def goto(self, mask: np.ndarray, command: np.ndarray, approach_mm: float) -> None:
        delta = np.sign(command - self.pos_command)
        reverse = (delta != 0) & (delta == -self.pos_dir)
        pre_mask = mask & reverse.any(axis=-1) & (approach_mm > 0)
        if pre_mask.any():
            pre = np.where(reverse, command - approach_mm * self.pos_dir, command)
            pre = np.clip(pre, self.lo, self.hi)
            self.move(pre_mask, pre)
            delta = np.where(pre_mask[:, None], np.sign(command - pre), delta)
        self.move(mask, command)
        m = mask[:, None]
        self.pos_dir = np.where(m & (delta != 0), delta, self.pos_dir)
        self.pos_command = np.where(m, command, self.pos_command)

    def move_to(
        self,
        target: np.ndarray,
        *,
        correct: bool,
        tolerance_mm: float,
        max_corrections: int,
        approach_mm: float,
    ) -> None:
        everyone = np.ones(self.b, dtype=bool)
        tgt = np.broadcast_to(np.asarray(target, float), (self.b, 3))
        self.goto(everyone, tgt, approach_mm)
        if not correct:
            return
        command = tgt.copy()
        for _ in range(max_corrections):
            err = tgt - self.encoders()
            need = np.max(np.abs(err), axis=-1) > tolerance_mm + 1e-9
            if not need.any():
                break
            command = np.where(need[:, None], command + err, command)
            self.goto(need, command, approach_mm)

    def approach_from(self, travel: np.ndarray) -> None:
        moving = np.abs(travel) > 1e-12
        self.pos_dir = np.where(moving, np.sign(travel), self.pos_dir)


def _visits(traj: PlannedTrajectory) -> list[tuple[PlannedPoint, int]]:
    """(point, pass) of every target of a trajectory, in the order the stage visits them."""
    return [(p, p.pass_) for p in traj.in_order()]


def simulate_campaigns(
    cfg: SimConfig,
    campaign: CampaignConfig,
    plan: Plan,
    rng: np.random.Generator,
    b: int,
    draws: CampaignDraws | None = None,
    read_period_s: float | None = None,
) -> SimulatedCampaigns:
    """Run ``plan`` on B copies of the simulated bench ``cfg`` (see module).

    ``read_period_s``: the spacing the bench file gives the reads of a point
    (default: the module's own ``sim.sensors.sample_period_s``).
    """
    draws = draws or CampaignDraws()
    model = BenchModel(cfg, work_centre_mm=work_centre(plan))
    sens = cfg.sensors
    # faces and beams per campaign, as BenchModel builds them
    normals0 = np.eye(3)
    if cfg.gauge_block.face_squareness_deg:
        normals0[:, 2] = tilted(normals0[:, 2], np.array([cfg.gauge_block.face_squareness_deg, 0]))
    rot = (
        rotation_matrices(draws.block_rotation_deg)
        if draws.block_rotation_deg is not None
        else np.broadcast_to(model.block_rotation, (b, 3, 3))
    )
    faces = np.einsum("bij,jk->bik", rot, normals0)  # (B, 3, 3) columns A, B, C
    normals = np.swapaxes(faces, 1, 2)  # rows: the three faces' normals
    if draws.tilt_deg is not None:
        beams = -np.stack([tilted(np.eye(3)[i], draws.tilt_deg[:, i, :]) for i in range(3)], 1)
    else:
        beams = np.broadcast_to(model.beams, (b, 3, 3))
    cos_bn = np.einsum("bij,bij->bi", beams, normals)  # (B, 3), negative: beams face their faces
    rate = np.broadcast_to(np.array(sens.drift_rates_mm_per_min), (b, 3))
    if draws.drift_sign is not None:
        rate = rate * draws.drift_sign
    scale = preset_scale(sens.model)
    lo_v, hi_v = sens.input_range_v
    step_v = volts_step(sens.encoding, sens.input_range_v)
    resolution = step_v * scale.mm_per_volt

    def adc(mm: np.ndarray) -> np.ndarray:
        """HG-C analog output and the module's 16-bit code, back to mm."""
        volts = (scale.sign * mm - scale.offset_mm) / scale.mm_per_volt
        if sens.encoding == "offset-binary":
            code = np.clip(np.round((volts - lo_v) / (hi_v - lo_v) * 65535.0), 0, 65535)
            back = lo_v + code * (hi_v - lo_v) / 65535.0
        else:
            code = np.clip(np.round(volts / hi_v * 32767.0), -32768, 32767)
            back = code * hi_v / 32767.0
        return np.asarray(scale.sign * (scale.offset_mm + scale.mm_per_volt * back))

    acq = campaign.acquisition
    period = sens.sample_period_s
    spacing = read_spacing_s(period if read_period_s is None else read_period_s)
    gap = max(sens.read_time_s, spacing)
    settle_stage = cfg.stage.settle_s
    faults = cfg.faults
    state = _Batch(cfg, model, b, rng)
    t0 = 0.0
    names, index, passes, readings, encoders, times = [], [], [], [], [], []
    for traj in plan.trajectories:
        rows_s, rows_e, rows_t, rows_i, rows_p = [], [], [], [], []
        for p, pass_ in _visits(traj):
            state.move_to(
                np.asarray(p.target),
                correct=p.index >= 0,
                tolerance_mm=acq.position_tolerance_mm,
                max_corrections=acq.max_corrections,
                approach_mm=acq.approach_mm,
            )
            if p.index < 0:
                state.approach_from(np.asarray(traj.direction) * (-1.0 if pass_ else 1.0))
                continue
            state.clock = state.clock + acq.settle_s
            enc = state.encoders()
            # block displacement: the axes at the landing plus the model's straightness
            tgt = np.asarray(p.target, dtype=float)
            straight = model.block_displacement(tgt) - model.axes @ (tgt - model.zero)
            disp = (state.actual - model.zero) @ model.axes.T + straight  # (B, 3)
            true = -np.einsum("bij,bj->bi", normals, disp) / cos_bn
            n = acq.samples_per_point
            start = state.clock[:, None] + gap * np.arange(n)[None, :]  # (B, n) read starts
            at = start + sens.read_time_s  # when each read looks at the module
            conv_t = np.floor(at / period + 1e-9) * period if period > 0 else at
            noise = rng.normal(size=(b, n, 3))
            if period > 0:
                # reads of one conversion return its values
                k = np.floor(at / period + 1e-9)
                for i in range(1, n):
                    same = (k[:, i] == k[:, i - 1])[:, None]
                    noise[:, i] = np.where(same, noise[:, i - 1], noise[:, i])
            since = np.maximum(conv_t - state.move_end[:, None], 0.0)
            sd = np.full((b, n), sens.noise_sd_mm)
            if settle_stage > 0:
                vib = 5 * max(sens.noise_sd_mm, 0.001) * np.exp(-3 * since / settle_stage)
                sd = np.where(
                    conv_t - state.move_end[:, None] < settle_stage, np.hypot(sd, vib), sd
                )
            values = (
                true[:, None, :]
                + rate[:, None, :] * (conv_t / 60.0)[..., None]
                + noise * sd[..., None]
            )
            if faults.sensor_glitch_probability:
                hit = rng.random((b, n, 3)) < faults.sensor_glitch_probability
                values = values + hit * faults.sensor_glitch_mm
            state.clock = start[:, -1] + sens.read_time_s
            rows_s.append(adc(values).mean(axis=1))
            rows_e.append(enc)
            rows_t.append(state.clock - t0)
            rows_i.append(p.index)
            rows_p.append(pass_)
        names.append(traj.name)
        index.append(np.array(rows_i))
        passes.append(np.array(rows_p))
        readings.append(np.stack(rows_s, axis=1))
        encoders.append(np.stack(rows_e, axis=1))
        times.append(np.stack(rows_t, axis=1))
    stage_dirs = np.array([t.direction for t in plan.trajectories], dtype=float)
    true_angles = angles_between(stage_dirs @ model.axes.T)
    return SimulatedCampaigns(
        names=names,
        index=index,
        passes=passes,
        readings=readings,
        encoders=encoders,
        time_s=times,
        stage_dirs=stage_dirs,
        true_angles_rad=true_angles,
        drift_mm_per_min=np.array(rate),
        resolution_mm=resolution,
    )
