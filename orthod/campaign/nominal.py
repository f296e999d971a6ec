"""Sensor readings predicted from orthod's own nominal bench geometry (no simulator).

One prediction serves ``orthod check`` (simulated and hardware benches alike),
the run's hardware pre-flight and the planner. Frames and units: stage
coordinates q (mm); sensors a, b, c read along x, y, z; readings in mm,
0 at mid-range, positive as the face comes nearer.

The nominal bench: with the stage at its zero z every sensor reads mid-range,
and moving the stage by q − z moves the gauge block by the same vector in the
sensors' frame, so

    reading(q) = q − z                       (sensor a ← x, b ← y, c ← z)

and sensor i's spot sits on its face at (q − z)_k, k ≠ i, from the face's
centre: it misses the face when one of those exceeds half the block's side
there. Where the zero is comes from the bench file: ``sim.gauge_block.zero_at_mm``;
else the work centre (the middle of the box the campaign visits, where the
operator centres the sensors before a campaign); else the centre of travel.
On hardware it comes at the start of the run from a first reading
(:meth:`NominalBench.zeroed_at`): z = p0 − reading(p0).

What it ignores, and why it is small against the range. A flat face moved
by d is read as r_i = d·n_i / cos φ_i (n_i the face's normal, φ_i the angle of
the beam from it; the ray–plane intersection of the paper's eqs. 15–16 is
exactly linear in d). Against the nominal r_i = (q − z)_i that leaves

- the stage's non-orthogonality and rotation, and the gauge block's rotation
  on the stage (and its face squareness): they turn the axes against the face
  normals, a reading picks up (q − z) times their angle — first order in the
  angle: at most ``misalignment_rad`` · |q − z|, the sum of the rotations and
  the root-sum-square of the three axis deviations (about 0.025 rad, 0.1 mm over
  the ±5 mm of an HG-C1030, on the shipped bench);
- the sensors' assembly tilts: the beam's tilt φ from its normal scales the
  axial reading by 1/cos φ — second order (1.5°: 3·10⁻⁴ of the reading) —,
  and shifts the spot on its face by |q − z|·tan φ (0.1 mm over 5 mm), against a
  face of tens of mm;
- the axes' straightness: at most 3·√2 times its amplitude (µm).

So the true reading lies within ``margin_mm(q)`` = |q − z|·(misalignment +
1/cos φ − 1) + straightness of the nominal one; :func:`range_problems` keeps
that margin (the largest over the campaign's targets) from each end of the
range, and the spot that margin from the face's edges. On a simulated bench
the misalignments are the bench file's ``sim:`` truth; on hardware, which
states none, :data:`DEFAULT_MISALIGNMENT_DEG` is assumed (and every real
reading is checked at every point anyway: a sensor that leaves its range
fails the run safely).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import AXES, Vec3, vec3

if TYPE_CHECKING:
    from orthod.campaign.plan import Plan
    from orthod.campaign.problems import Problem
    from orthod.config import BenchConfig

#: misalignment of the sensors' frame to the stage assumed on hardware (the
#: bench file states none): a carefully assembled bench is within a degree
DEFAULT_MISALIGNMENT_DEG = 1.0
#: reads per straightness error: each of the three axes adds two sinusoids
_STRAIGHTNESS_TERMS = 3.0 * math.sqrt(2.0)


@dataclass(frozen=True)
class NominalBench:
    """What the bench file states of its geometry, and the readings that follow (mm).

    ``half_range_mm``: each sensor's half measuring range R (it reads ±R about
    mid-range); ``zero_mm``: the stage position where every sensor reads 0;
    ``block_mm``: the gauge block's sides (L, W, H along x, y, z), None when the
    bench file does not say (then no miss is predicted); ``misalignment_rad``:
    the first-order angle of the stage axes to the face normals,
    ``beam_tilt_rad`` the largest angle of a beam from its face's normal,
    ``straightness_mm`` the bound of the axes' straightness on a reading.
    """

    half_range_mm: dict[str, float]
    zero_mm: Vec3
    zero_source: str
    block_mm: Vec3 | None = None
    misalignment_rad: float = math.radians(DEFAULT_MISALIGNMENT_DEG)
    beam_tilt_rad: float = 0.0
    straightness_mm: float = 0.0

    @property
    def half_range_min_mm(self) -> float:
        """The smallest sensor's half range, mm."""
        return min(self.half_range_mm.values())

    def readings_mm(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """Readings of a, b, c with the stage at ``q`` (3,), mm; NaN where a spot
        would leave its face (by more than the margin: see :meth:`spot_margin_mm`)."""
        d: np.ndarray = np.asarray(q, dtype=float) - np.asarray(self.zero_mm, dtype=float)
        out = d.copy()
        if self.block_mm is not None:
            room = 0.5 * np.asarray(self.block_mm) - self.spot_margin_mm(q)
            for i in range(3):
                if any(abs(d[k]) > room[k] for k in range(3) if k != i):
                    out[i] = np.nan
        return out

    def distance_mm(self, q: Sequence[float] | np.ndarray) -> float:
        """|q − z|, mm: how far the stage stands from the sensors' zero."""
        return float(np.linalg.norm(np.asarray(q, dtype=float) - np.asarray(self.zero_mm)))

    def margin_mm(self, q: Sequence[float] | np.ndarray) -> float:
        """How far the true reading at ``q`` may lie from the nominal one, mm (module)."""
        scale = self.misalignment_rad + (1.0 / math.cos(self.beam_tilt_rad) - 1.0)
        return self.distance_mm(q) * scale + self.straightness_mm

    def spot_margin_mm(self, q: Sequence[float] | np.ndarray) -> float:
        """How far a spot at ``q`` may lie from its nominal place on the face, mm."""
        scale = self.misalignment_rad + math.tan(self.beam_tilt_rad)
        return self.distance_mm(q) * scale + self.straightness_mm

    def room_mm(self) -> float:
        """The farthest the stage may stand from the zero along an axis with its
        axial sensor still in range, margin kept (mm)."""
        scale = 1.0 + self.misalignment_rad + (1.0 / math.cos(self.beam_tilt_rad) - 1.0)
        return max(self.half_range_min_mm - self.straightness_mm, 0.0) / scale

    def spot_room_mm(self, side_mm: float) -> float:
        """The farthest a spot may stand from the centre of a face ``side_mm`` wide,
        the stage moving along that face from the zero, margin kept (mm)."""
        scale = 1.0 + self.misalignment_rad + math.tan(self.beam_tilt_rad)
        return max(0.5 * side_mm - self.straightness_mm, 0.0) / scale

    def zeroed_at(self, q: Sequence[float], readings: Sequence[float]) -> NominalBench:
        """The same bench with its zero found from a reading: ``readings`` (a, b, c,
        mm) taken with the stage at ``q`` put the zero at q − readings."""
        zero = np.asarray(q, dtype=float) - np.asarray(readings, dtype=float)
        where = ", ".join(f"{v:.4f}" for v in q)
        return replace(self, zero_mm=vec3(zero), zero_source=f"a first reading at ({where}) mm")


def nominal_bench(
    bench: BenchConfig,
    *,
    centre_mm: Vec3 | None = None,
    travel_mm: dict[str, tuple[float, float]] | None = None,
) -> NominalBench:
    """The nominal geometry a bench file states (module docstring).

    ``centre_mm``: where the operator centres the sensors when the bench file
    fixes no zero (the campaign's work centre); without it, the centre of
    ``travel_mm`` (default the bench's own travel). ValueError when neither
    says where the zero is.
    """
    from drivers.analog import HGC_MODELS

    travel = travel_mm if travel_mm is not None else bench.travel_mm
    sim = bench.sim
    fixed = sim.gauge_block.zero_at_mm if sim is not None else None
    if fixed is not None:
        zero, source = vec3(fixed), "bench sim.gauge_block.zero_at_mm"
    elif centre_mm is not None:
        zero, source = vec3(centre_mm), "the work centre (the sensors centred there)"
    elif travel is not None and set(travel) >= set(AXES):
        zero = vec3(0.5 * (travel[a][0] + travel[a][1]) for a in AXES)
        source = "the centre of travel (sensors centred there)"
    else:
        raise ValueError(f"bench {bench.name!r}: no zero for the sensors (no travel, no centre)")
    if sim is None:
        from orthod.campaign.plan import sensor_half_ranges_mm

        return NominalBench(sensor_half_ranges_mm(bench), zero, source)
    st, gb = sim.stage, sim.gauge_block
    half = HGC_MODELS[sim.sensors.model][1]
    deviations = [st.angles_deg.xy - 90.0, st.angles_deg.xz - 90.0, st.angles_deg.yz - 90.0]
    misalignment_deg = (
        sum(abs(v) for v in gb.rotation_deg)
        + sum(abs(v) for v in st.rotation_deg)
        + math.sqrt(sum(v * v for v in deviations))
        + abs(gb.face_squareness_deg)
    )
    tilt = max(
        (
            math.atan(math.hypot(*(math.tan(math.radians(v)) for v in t)))
            for t in sim.sensors.tilt_deg.values()
        ),
        default=0.0,
    )
    # the beam's angle from its face's normal: its own tilt and the face's turn
    beam_tilt = tilt + math.radians(misalignment_deg)
    return NominalBench(
        dict.fromkeys("abc", half),
        zero,
        source,
        block_mm=vec3(gb.size_mm),
        misalignment_rad=math.radians(misalignment_deg),
        beam_tilt_rad=beam_tilt,
        straightness_mm=_STRAIGHTNESS_TERMS * st.straightness_um * 1e-3,
    )


def range_problems(plan: Plan, nominal: NominalBench) -> list[Problem]:
    """The plan's targets whose predicted readings leave a sensor's range or face,
    the margin kept (the largest over the targets, module docstring)."""
    from orthod.campaign.plan import check_sensor_ranges

    margin = max(nominal.margin_mm(p.target) for p in plan.all_targets())
    return check_sensor_ranges(plan, nominal.readings_mm, nominal.half_range_min_mm, margin)
