"""The physical model of a simulated bench.

One model drives every simulated device, in-process or on the wire, so that
what a sensor reads follows from where the stage really is.

World frame Q-UVW, lengths in mm. The stage's three axes are unit vectors
(columns of ``axes``) with the configured true included angles; moving the
stage to axis coordinates ``q`` displaces the gauge block by
``axes·(q − zero) + straightness(q)``. Each sensor is a ray (mount point,
beam direction); it reads ``d_ref − t`` where ``t`` is the distance along the
beam to its face (ray–plane intersection, paper eqs. 15–16), so a reading
grows as the face comes nearer, and 0 is mid-range. Readings pass through
the HG-C's analog output and a 16-bit ADC exactly as on the bench.

Time is bench time (s, the model's clock; the ADC may have its own, see
:class:`BenchModel`). Two habits of a real bench are modelled:

- The analog-input module converts all its channels together every
  ``sim.sensors.sample_period_s`` (an ADAM-4017+-class module: about 10
  conversions/s); a read between two conversions returns the last one, so
  reads closer together than the period repeat a value. Conversion k is
  taken at ``k·period`` and sees the stage where it stood then. With a
  period of 0 every read is a conversion of its own.
- Each sensor's reading drifts linearly in bench time,
  ``sim.sensors.drift_mm_per_min`` (a bench warming up: about 1 µm/min on an
  ordinary lab bench, the issue's figure).

The noise of a conversion (and a move's landing scatter) is drawn from a
stream of its own, derived from the seed and the conversion's index: k =
⌊t / period⌋ in bench time, or with a period of 0 its rank since the epoch —
the bench time the bench started or a run resumed at (:meth:`resume_at`) —,
never from one generator advanced since the bench was built. A resumed run,
whose bench time goes on from where the run stopped, draws fresh noise; the
same seed on the same schedule still gives the same numbers.
"""

from __future__ import annotations

import math
import threading
from collections import deque

import numpy as np

from drivers.analog import (
    ALARM_V,
    FULL_SCALE_V,
    HGC_MODELS,
    at_code_limit,
    preset_scale,
    raw_to_volts,
    volts_to_raw,
)
from drivers.base import AXES, SENSOR_NAMES, Clock, move_time_s
from drivers.errors import SensorOutOfRange
from sim_backends.config import SimConfig


def rotation_matrices(theta_deg: np.ndarray) -> np.ndarray:
    """R = Rw(θw)·Rv(θv)·Ru(θu) for θ (…, 3) deg: active right-handed rotations
    about U, V, W, Ru first. Returns (…, 3, 3)."""
    t = np.radians(np.asarray(theta_deg, dtype=float))
    c, s = np.cos(t), np.sin(t)
    shape = (*t.shape[:-1], 3, 3)
    ru, rv, rw = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    ru[..., 0, 0] = rv[..., 1, 1] = rw[..., 2, 2] = 1.0
    ru[..., 1, 1], ru[..., 1, 2], ru[..., 2, 1], ru[..., 2, 2] = (
        c[..., 0],
        -s[..., 0],
        s[..., 0],
        c[..., 0],
    )
    rv[..., 0, 0], rv[..., 0, 2], rv[..., 2, 0], rv[..., 2, 2] = (
        c[..., 1],
        s[..., 1],
        -s[..., 1],
        c[..., 1],
    )
    rw[..., 0, 0], rw[..., 0, 1], rw[..., 1, 0], rw[..., 1, 1] = (
        c[..., 2],
        -s[..., 2],
        s[..., 2],
        c[..., 2],
    )
    return np.asarray(rw @ rv @ ru)


def rotation_matrix(theta_deg: tuple[float, float, float]) -> np.ndarray:
    """R = Rw(θw)·Rv(θv)·Ru(θu) of one θ (deg), (3, 3)."""
    return rotation_matrices(np.asarray(theta_deg, dtype=float))


def axes_from_angles(xy_deg: float, xz_deg: float, yz_deg: float) -> np.ndarray:
    """Unit axis vectors as columns: X along U, Y in the UV plane (+V side), Z on +W."""
    cxy, cxz, cyz = (math.cos(math.radians(a)) for a in (xy_deg, xz_deg, yz_deg))
    sxy = math.sin(math.radians(xy_deg))
    zy = (cyz - cxy * cxz) / sxy
    zz = math.sqrt(max(1.0 - cxz**2 - zy**2, 0.0))
    return np.array([[1.0, cxy, cxz], [0.0, sxy, zy], [0.0, 0.0, zz]])


def tilted(nominal: np.ndarray, tilt_deg: np.ndarray) -> np.ndarray:
    """A unit vector tilted by two angles (…, 2) deg about two axes perpendicular
    to it (the first ⟂ to both it and W, or U when it lies along W). (…, 3)."""
    nominal = np.asarray(nominal, dtype=float)
    helper = np.array([0.0, 0.0, 1.0]) if abs(nominal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    p1 = np.cross(nominal, helper)
    p1 /= np.linalg.norm(p1)
    p2 = np.cross(nominal, p1)
    t = np.radians(np.asarray(tilt_deg, dtype=float))
    v = nominal + np.tan(t[..., :1]) * p1 + np.tan(t[..., 1:2]) * p2
    return np.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True))


def _tilt(nominal: np.ndarray, tilt_deg: tuple[float, float]) -> np.ndarray:
    return tilted(nominal, np.asarray(tilt_deg, dtype=float))


#: stream kinds of :meth:`BenchModel._stream` (one independent stream per kind)
_STREAM_CONVERSION = 1
_STREAM_LANDING = 2
#: a conversion's index is floor(t / period + this): a read spaced exactly one
#: period after another must not fall back into its conversion by rounding
_INDEX_GUARD = 1e-9
#: position changes remembered, so a conversion taken before the last moves sees
#: the stage where it was (a conversion is at most one period old)
_HISTORY = 256


class BenchModel:
    """State and physics of one simulated bench. Thread-safe."""

    def __init__(
        self,
        cfg: SimConfig,
        clock: Clock | None = None,
        *,
        work_centre_mm: tuple[float, float, float] | None = None,
        adc_clock: Clock | None = None,
    ) -> None:
        """``work_centre_mm``: where the operator centred the sensors when the bench
        file does not say (``gauge_block.zero_at_mm``): the middle of the volume the
        campaign visits. Without either, the centre of travel.

        ``adc_clock``: the time base of the ADC's conversions and of the drift when
        it is not the model's clock (the wire simulators at ``time_scale`` 0, whose
        motion is instantaneous but whose clients read on the wall clock); then a
        conversion sees the stage as it stands when it is first read."""
        self.cfg = cfg
        self.clock = clock or Clock()
        self.adc_clock = adc_clock or self.clock
        self._adc_on_model_time = adc_clock is None
        self.rng = np.random.default_rng(cfg.seed)
        # stream keys need a non-negative seed; the geometry above keeps cfg.seed
        self._seed = cfg.seed % 2**64
        self._lock = threading.RLock()
        st = cfg.stage
        a = st.angles_deg
        self.axes = rotation_matrix(st.rotation_deg) @ axes_from_angles(a.xy, a.xz, a.yz)
        self.travel: dict[str, tuple[float, float]] = {
            ax: (float(st.travel_mm[ax][0]), float(st.travel_mm[ax][1])) for ax in AXES
        }
        gb = cfg.gauge_block
        if gb.zero_at_mm is not None:
            self.zero = np.array(gb.zero_at_mm, dtype=float)
        elif work_centre_mm is not None:
            self.zero = np.array(work_centre_mm, dtype=float)
        else:
            self.zero = np.array([0.5 * (self.travel[ax][0] + self.travel[ax][1]) for ax in AXES])
        # Smooth straightness: two perpendicular sinusoids per axis, seeded phases.
        self._straight = []
        for j in range(3):
            axis = self.axes[:, j]
            helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0, 0])
            p1 = np.cross(axis, helper)
            p1 /= np.linalg.norm(p1)
            p2 = np.cross(axis, p1)
            phases = self.rng.uniform(0, 2 * math.pi, size=2)
            self._straight.append((p1, p2, phases))
        # Gauge block: faces A (+U), B (+V), C (+W) of a box centred on the block origin.
        self.block_rotation = rotation_matrix(gb.rotation_deg)
        half = 0.5 * np.asarray(gb.size_mm, dtype=float)
        self.half_size = half
        normals = np.eye(3)
        if gb.face_squareness_deg:
            normals[:, 2] = _tilt(normals[:, 2], (gb.face_squareness_deg, 0.0))
        self.face_normals = self.block_rotation @ normals  # outward, columns A, B, C
        self.face_offsets = half  # face i is at distance half[i] from the centre along normal i
        centre_d, half_range, _ = HGC_MODELS[cfg.sensors.model]
        self.d_ref = centre_d
        self.half_range = half_range
        self.scale = preset_scale(cfg.sensors.model)
        # Sensor rays: each beam passes through its face's centre at the zero position.
        self.beams = np.zeros((3, 3))
        self.mounts = np.zeros((3, 3))
        for i, name in enumerate(SENSOR_NAMES):
            tilt = cfg.sensors.tilt_deg.get(name, (0.0, 0.0))
            beam = -_tilt(np.eye(3)[:, i], tilt)
            face_centre0 = self.face_normals[:, i] * half[i]
            self.beams[i] = beam
            self.mounts[i] = face_centre0 - self.d_ref * beam
        self.actual = np.array(st.home_mm, dtype=float)  # true axis coordinates
        self.commanded = self.actual.copy()
        self._last_dir = np.zeros(3)
        self._move_end_t = -1e9
        # (time the stage took this position, time its move ends, position)
        self._history: deque[tuple[float, float, np.ndarray]] = deque(maxlen=_HISTORY)
        self._history.append((-math.inf, -math.inf, self.actual.copy()))
        self.drift_mm_per_min = np.array(cfg.sensors.drift_rates_mm_per_min, dtype=float)
        self.moves = 0
        self.reads = 0
        self.conversions = 0  # conversions the ADC made that a read returned
        self._conversion_key: tuple[int, ...] | None = None
        self._conversion_values = np.full(3, np.nan)
        self._epoch_ns = 0  # period 0: conversions are counted from this bench time
        self._epoch_conversions = 0
        self._epoch_moves = 0

    def centre_sensors_at(self, q: tuple[float, float, float]) -> None:
        """Re-mount the sensors to read mid-range with the axes at ``q`` — what an
        operator does before a campaign — unless the bench file fixes the zero."""
        if self.cfg.gauge_block.zero_at_mm is None:
            with self._lock:
                self.zero = np.asarray(q, dtype=float)

    # -- stage ---------------------------------------------------------------
    def move(self, target: tuple[float, float, float]) -> float:
        """Move the axes to ``target``; returns the motion time in s.

        The carriage follows the command through a backlash dead band and
        lands with a small positioning scatter, as an open-loop ball screw does.
        """
        st = self.cfg.stage
        with self._lock:
            tgt = np.asarray(target, dtype=float)
            start = self.commanded.copy()
            dist = float(np.linalg.norm(tgt - self.commanded))
            delta = tgt - self.commanded
            direction = np.sign(delta)
            lag = np.where(direction != 0, direction, self._last_dir) * (st.backlash_mm / 2)
            self._last_dir = np.where(direction != 0, direction, self._last_dir)
            # Landing scatter grows with the length of the move (lead error, step
            # loss) and is a small fraction of it for a short correction move.
            sd = st.positioning_sd_mm * min(1.0, dist / 1.0)
            now = self.clock.now()
            if dist > 0 and sd > 0:
                rank = self.moves - self._epoch_moves
                scatter = self._stream(_STREAM_LANDING, self._epoch_ns, rank).normal(0, sd, 3)
            else:
                scatter = np.zeros(3)
            self.actual = tgt - lag + scatter
            self.commanded = tgt
            self.moves += 1
            # the controller clamps the feed to its max rate and accelerates ($11x, $12x)
            rate, accel = (st.max_rate_mm_min,) * 3, (st.accel_mm_s2,) * 3
            duration = move_time_s(start, tgt, st.feed_mm_min, rate, accel)
            self._move_end_t = now + duration
            self._history.append((now, self._move_end_t, self.actual.copy()))
            return duration

    def stop(self) -> None:
        """The model's state changes at the start of a move; see :meth:`halt`."""

    def halt(self, start: np.ndarray, fraction: float) -> None:
        """A move was stopped part-way: the carriage stands ``fraction`` of the way."""
        with self._lock:
            f = min(max(fraction, 0.0), 1.0)
            self.actual = start + f * (self.actual - start)
            self.commanded = self.actual.copy()
            now = self.clock.now()
            self._move_end_t = now
            self._history.append((now, now, self.actual.copy()))

    def resume_at(self) -> None:
        """A run resumes at the bench time now (the clock moved on to the run's time):
        a module with a period of 0 counts its conversions, and the stage its
        landings, from here, so the resumed run draws fresh noise instead of the
        run's first draws again."""
        with self._lock:
            self._epoch_ns = _ns(self.adc_clock.now())
            self._epoch_conversions = self.conversions
            self._epoch_moves = self.moves

    def _stream(self, kind: int, *key: int) -> np.random.Generator:
        """An independent random stream for one event (a conversion, a landing)."""
        return np.random.default_rng([self._seed, kind, *key])

    def _state_at(self, t: float) -> tuple[np.ndarray, float]:
        """Where the stage stood at bench time ``t`` and when the move that put it
        there ended (s)."""
        for start, end, q in reversed(self._history):
            if start <= t:
                return q, end
        _, end, q = self._history[0]
        return q, end

    def block_displacement(self, q: np.ndarray | None = None) -> np.ndarray:
        """World displacement of the block centre for axis coordinates q."""
        q = self.actual if q is None else q
        d = self.axes @ (q - self.zero)
        amp = self.cfg.stage.straightness_um * 1e-3
        if amp:
            period = self.cfg.stage.straightness_period_mm
            for j, (p1, p2, ph) in enumerate(self._straight):
                s = q[j]
                d = d + amp * (
                    math.sin(2 * math.pi * s / period + ph[0]) * p1
                    + math.sin(2 * math.pi * s / (0.6 * period) + ph[1]) * p2
                )
        return np.asarray(d)

    # -- sensors -------------------------------------------------------------
    def true_readings_mm(self, q: np.ndarray | None = None) -> np.ndarray:
        """Noise-free, drift-free readings of A, B, C (mm, + nearer) with the axes at
        ``q`` (default: where they are); NaN where the beam misses."""
        with self._lock:
            centre = self.block_displacement(q)
        out = np.full(3, np.nan)
        for i in range(3):
            n = self.face_normals[:, i]
            point = centre + n * self.face_offsets[i]
            b = self.beams[i]
            denom = float(b @ n)
            if denom >= -1e-12:
                continue
            t = float((point - self.mounts[i]) @ n) / denom
            hit = self.mounts[i] + t * b
            # the spot must land on the face (two in-plane extents of the box)
            local = self.block_rotation.T @ (hit - centre)
            others = [k for k in range(3) if k != i]
            if any(abs(local[k]) > self.half_size[k] for k in others):
                continue
            out[i] = self.d_ref - t
        return out

    def read_raw(self) -> list[int]:
        """One read of the three channels as 16-bit ADC codes: the module's latest
        conversion (what its registers hold)."""
        cfg = self.cfg.sensors
        with self._lock:
            noisy = self._latest_conversion()
            self.reads += 1
            reads = self.reads
        faults = self.cfg.faults
        forced_alarm = (
            faults.sensor_out_of_range_after_reads is not None
            and reads > faults.sensor_out_of_range_after_reads
        )
        raws = []
        for value in noisy:
            if forced_alarm or not np.isfinite(value) or abs(value) > self.half_range:
                volts = ALARM_V
            else:
                volts = self.scale.volts(float(value))
            raws.append(volts_to_raw(volts, cfg.encoding, cfg.input_range_v))
        return raws

    def _latest_conversion(self) -> np.ndarray:
        """The readings (mm) of the last conversion at or before now; made on demand.

        A conversion is fixed once made: reading it again returns the same values.
        Its noise comes from the stream of its own index: k = ⌊t / period⌋
        (period > 0), or with a period of 0 its rank among the conversions since
        the epoch (:meth:`resume_at`).
        """
        period = self.cfg.sensors.sample_period_s
        now = self.adc_clock.now()
        if period > 0:
            k = math.floor(now / period + _INDEX_GUARD)
            key: tuple[int, ...] = (0, k) if k >= 0 else (1, -k)
            t = k * period
        else:
            # no clock to index conversions by: count them from the epoch (the bench
            # time the bench started or a run resumed at, see resume_at)
            key = (2, self._epoch_ns, self.conversions - self._epoch_conversions)
            t = now
        if key != self._conversion_key:
            self._conversion_values = self._convert(t, key)
            self._conversion_key = key
            self.conversions += 1
        return self._conversion_values

    def _convert(self, t: float, key: tuple[int, ...]) -> np.ndarray:
        """One conversion of all channels at bench time ``t`` (mm, before the ADC)."""
        cfg = self.cfg.sensors
        if self._adc_on_model_time:
            q, move_end = self._state_at(t)
            since = t - move_end
        else:
            q, since = self.actual, self.clock.now() - self._move_end_t
        true = self.true_readings_mm(q)
        sd = cfg.noise_sd_mm
        settle = self.cfg.stage.settle_s
        if settle > 0 and since < settle:
            # residual vibration after a move, dying out over settle_s
            sd = math.hypot(sd, 5 * max(sd, 0.001) * math.exp(-3 * max(since, 0) / settle))
        rng = self._stream(_STREAM_CONVERSION, *key)
        noisy = true + self.drift_mm_per_min * (t / 60.0) + rng.normal(0.0, sd, size=3)
        faults = self.cfg.faults
        if faults.sensor_glitch_probability:
            hit = rng.random(3) < faults.sensor_glitch_probability
            noisy = noisy + hit * faults.sensor_glitch_mm
        return np.asarray(noisy)

    def raw_to_mm(self, raws: list[int]) -> dict[str, float]:
        """The HG-C path back to mm; out-of-range channels raise, never a number."""
        cfg = self.cfg.sensors
        out: dict[str, float | None] = {}
        bad = []
        for name, raw in zip(SENSOR_NAMES, raws, strict=True):
            volts = raw_to_volts(raw, cfg.encoding, cfg.input_range_v)
            if volts >= FULL_SCALE_V or at_code_limit(raw, cfg.encoding):
                out[name] = None
                bad.append(f"sensor {name} ({volts:.3f} V)")
            else:
                out[name] = self.scale.mm(volts)
        if bad:
            first = next(k for k, v in out.items() if v is None)
            raise SensorOutOfRange(
                f"{', '.join(bad)} out of range", sensor=first, readings=out, device="sim-sensors"
            )
        return {k: v for k, v in out.items() if v is not None}  # none is None here

    @property
    def sensor_resolution_mm(self) -> float:
        return self.cfg.sensors.resolution_mm()

    # -- encoders ------------------------------------------------------------
    def read_encoders_mm(self) -> np.ndarray:
        res = self.cfg.encoders.resolution_mm
        with self._lock:
            # whole counts of the ruler; the second round drops float noise (24.9992, not
            # 24.999200000000002), well below any resolution
            return np.asarray(np.round(np.round(self.actual / res) * res, 9))


def predict_readings_mm(model: BenchModel, q: np.ndarray) -> np.ndarray:
    """Noise-free readings the model would give with the axes at ``q`` (no state change).

    NaN where a beam would miss its face; the caller compares with the range.
    """
    return model.true_readings_mm(np.asarray(q, dtype=float))


def _ns(t: float) -> int:
    """Bench time as whole ns (a stream key: ints, and equal for equal times)."""
    return max(round(t * 1e9), 0)
