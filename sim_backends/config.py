"""The ``sim:`` mapping of a bench file: the physical truth of a simulated bench.

Frames: the world frame is Q-UVW, the sensors' nominal frame (sensor A looks
along −U at the block's +U face, B along −V, C along −W). Stage axes are given
by their true included angles; the X axis lies along U, Y in the UV plane,
before the optional whole-stage rotation ``rotation_deg``.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.analog import check_input_range_v, check_model, preset_scale, reading_resolution_mm
from drivers.base import StageLimits
from drivers.settings import check_travel
from sim_backends.controllers import ControllerName, sim_controller
from sim_backends.wire.faults import WireFaults


class _Strict(BaseModel):
    # inf and nan are not settings: `settle_s: .inf` would wait forever
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


Range = tuple[float, float]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class SimAnglesConfig(_Strict):
    xy: float = Field(90.0, gt=0, lt=180, description="true included angle X–Y, deg")
    xz: float = Field(90.0, gt=0, lt=180, description="true included angle X–Z, deg")
    yz: float = Field(90.0, gt=0, lt=180, description="true included angle Y–Z, deg")


def _default_travel() -> dict[Literal["x", "y", "z"], Range]:
    return {"x": (0.0, 50.0), "y": (0.0, 50.0), "z": (0.0, 50.0)}


class SimStageConfig(_Strict):
    angles_deg: SimAnglesConfig = Field(default_factory=SimAnglesConfig)
    travel_mm: dict[Literal["x", "y", "z"], Range] = Field(default_factory=_default_travel)
    feed_mm_min: float = Field(300.0, gt=0, le=100_000.0)
    rotation_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="rotation of the whole stage in Q-UVW (about U, V, W), deg"
    )
    straightness_um: float = Field(
        0.5, ge=0, description="amplitude of each axis's smooth straightness error, µm"
    )
    straightness_period_mm: float = Field(40.0, gt=0)
    positioning_sd_mm: float = Field(
        0.0005, ge=0, description="open-loop positioning scatter per move (ball screw, steps)"
    )
    backlash_mm: float = Field(0.002, ge=0, description="reversal lost motion per axis")
    settle_s: float = Field(
        0.05, ge=0, le=3600.0, description="time for vibration to die out after a move"
    )
    home_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # The physical stage's drive (docs/reference.md §7): the controller named by
    # `controller` reports these in its own terms (GRBL: $100-$102, $110-$112,
    # $120-$122, $20); positions are whole motor steps.
    controller: ControllerName = Field(
        "grbl",
        description="the controller driving the stage, whose protocol the wire simulator "
        "speaks (orthod simbench) and whose limits check and run apply: grbl | zaber | klipper",
    )
    steps_per_mm: float = Field(
        1000.0, gt=0, description="motor (micro)steps per mm, every axis: the step grid"
    )
    max_rate_mm_min: float = Field(
        1000.0, gt=0, description="the stage's top speed, mm/min: a faster feed is clamped to it"
    )
    accel_mm_s2: float = Field(50.0, gt=0, description="the drive's acceleration, mm/s²")
    soft_limits: bool = Field(
        False,
        description="true: the controller enforces the travel as its own limits and refuses "
        "(or alarms on) a move outside them; for GRBL that is $20=1 over its negative "
        "machine space [−$13x, 0], $13x the travel length (travel_mm must lie in it)",
    )

    @field_validator("controller")
    @classmethod
    def _simulated(cls, v: str) -> str:
        sim_controller(v)  # ValueError naming the simulated ones
        return v

    def controller_limits(self) -> StageLimits:
        """What the controller (``controller``) reports for this physical stage."""
        return sim_controller(self.controller).limits(self)

    _travel = field_validator("travel_mm")(classmethod(lambda cls, v: check_travel(v)))


class SimSensorsConfig(_Strict):
    model: str = "HG-C1050"
    noise_sd_mm: float = Field(0.01, ge=0, le=10.0, description="repeatability (1 σ) of one read")
    tilt_deg: dict[Literal["a", "b", "c"], tuple[float, float]] = Field(
        default_factory=dict,
        description="beam tilt of each sensor from its face's normal, two angles in deg",
    )
    encoding: Literal["offset-binary", "twos-complement"] = "offset-binary"
    input_range_v: Range = (-5.0, 5.0)
    read_time_s: float = Field(0.002, ge=0, le=60.0, description="time one read of all three takes")
    sample_period_s: float = Field(
        0.0,
        ge=0,
        le=3600,
        allow_inf_nan=False,
        description="the analog-input module's conversion period over all channels, s "
        "(ADAM-4017+ class: 0.1); a read sooner returns the previous conversion. "
        "0: every read is a new conversion",
    )
    drift_mm_per_min: Finite | dict[Literal["a", "b", "c"], Finite] = Field(
        0.0,
        description="each sensor's reading drift, linear in bench time, as a bench warms "
        "(mm/min; one number for all three, or per sensor {a, b, c}, missing ones 0)",
    )

    _model = field_validator("model")(classmethod(lambda cls, v: check_model(v)))
    _input_range = field_validator("input_range_v")(
        classmethod(lambda cls, v: check_input_range_v(v))
    )

    @property
    def drift_rates_mm_per_min(self) -> tuple[float, float, float]:
        """Drift of sensors A, B, C, mm/min."""
        d = self.drift_mm_per_min
        if isinstance(d, dict):
            return (d.get("a", 0.0), d.get("b", 0.0), d.get("c", 0.0))
        return (d, d, d)

    def resolution_mm(self) -> float:
        """mm per ADC count of the simulated module (its HG-C preset's scale)."""
        return reading_resolution_mm(self.encoding, self.input_range_v, [preset_scale(self.model)])


class SimEncodersConfig(_Strict):
    enabled: bool = True
    resolution_mm: float = Field(0.0001, gt=0)


class SimGaugeBlockConfig(_Strict):
    size_mm: tuple[float, float, float] = Field((30.0, 30.0, 30.0))
    rotation_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="θu, θv, θw of the block on the stage, deg"
    )
    face_squareness_deg: float = Field(
        0.0, description="error of the C face's normal from square to A and B (artifact)"
    )
    zero_at_mm: tuple[float, float, float] | None = Field(
        None,
        description="stage position at which every sensor reads mid-range (default: "
        "the middle of the volume a campaign visits, as an operator would centre the "
        "sensors; with no campaign, e.g. devices and simbench, the centre of travel)",
    )

    @field_validator("size_mm")
    @classmethod
    def _size(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0:
            raise ValueError("every side must be positive")
        return v


class SimFaultsConfig(_Strict):
    """In-process fault injection (the wire simulators have their own)."""

    sensor_out_of_range_after_reads: int | None = Field(
        None, ge=0, description="every read after this many reads raises out-of-range"
    )
    sensor_glitch_probability: float = Field(
        0.0, ge=0, le=1, description="chance that one read of one sensor is a gross error"
    )
    sensor_glitch_mm: float = 0.1


class SimConfig(_Strict):
    seed: int = Field(0, ge=0, le=2**63 - 1, description="of every random draw of the bench")
    time_scale: float = Field(0.0, ge=0, le=100.0, description="0: virtual clock; 1: real time")
    stage: SimStageConfig = Field(default_factory=SimStageConfig)
    sensors: SimSensorsConfig = Field(default_factory=SimSensorsConfig)
    encoders: SimEncodersConfig = Field(default_factory=SimEncodersConfig)
    gauge_block: SimGaugeBlockConfig = Field(default_factory=SimGaugeBlockConfig)
    faults: SimFaultsConfig = Field(default_factory=SimFaultsConfig)
    wire_faults: WireFaults | None = Field(
        None, description="fault injection of the wire-level simulators (orthod simbench)"
    )

    @model_validator(mode="after")
    def _angles_realisable(self) -> SimConfig:
        import math

        a = self.stage.angles_deg
        cxy, cxz, cyz = (math.cos(math.radians(t)) for t in (a.xy, a.xz, a.yz))
        # Gram determinant of the three unit axes must be positive
        det = 1 - cxy**2 - cxz**2 - cyz**2 + 2 * cxy * cxz * cyz
        if det <= 1e-12:
            raise ValueError(
                "stage.angles_deg: these three angles cannot be realised by three axes"
            )
        return self
