"""What the estimator is told: the ``analysis`` block of a campaign (or an
analysis file), as pydantic models.

This module imports neither ``drivers`` nor ``sim_backends``: the estimator
(:mod:`orthod.estimate`) depends on it alone, so analysing recorded data
loads no device code. :mod:`orthod.config` re-exports these names.
"""

from __future__ import annotations

from typing import Literal, TypedDict

from pydantic import BaseModel, ConfigDict, Field


class _Strict(BaseModel):
    # inf and nan are not settings: `settle_s: .inf` would wait forever
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


RejectionMethod = Literal["robust", "fixed", "none"]


class RejectionRule(TypedDict):
    """The gross-error rule as the rejecting functions take it, by keyword.

    ``lines.fit_with_rejection``, ``batch.reject``, ``batch.analyze_batch``
    and ``uncertainty.monte_carlo`` all take these four; the one place that
    spells them out from the settings is :meth:`OutlierConfig.rule`.
    """

    method: RejectionMethod
    k: float
    max_fraction: float
    threshold_mm: float


class OutlierConfig(_Strict):
    method: RejectionMethod = "robust"
    k: float = Field(3.0, gt=0, le=100.0, description="robust: threshold = k × robust RMS distance")
    max_fraction: float = Field(0.2, ge=0, lt=1, description="most of a line's points removed")
    threshold_mm: float = Field(0.02, gt=0, le=100.0, description="fixed: the paper's 0.02 mm")

    def rule(self) -> RejectionRule:
        """These settings as the rejecting functions' keyword arguments."""
        return {
            "method": self.method,
            "k": self.k,
            "max_fraction": self.max_fraction,
            "threshold_mm": self.threshold_mm,
        }


class UncertaintyConfig(_Strict):
    method: Literal["closed-form", "monte-carlo"] = "closed-form"
    k: float = Field(2.0, gt=0, le=10.0, description="coverage factor: U = k·u")
    trials: int = Field(20000, ge=100, le=2_000_000)
    seed: int = Field(0, ge=0, le=2**63 - 1)


class ArtifactConfig(_Strict):
    """Type-B inputs from the gauge block's calibration certificate."""

    face_squareness_deg: float = Field(
        0.0,
        ge=0,
        le=10.0,
        description="standard uncertainty of the squareness of its faces, deg",
    )


class SensorBudgetConfig(_Strict):
    """Type-B inputs of the sensors (defaults zero)."""

    # bounded: the budget squares them (1e300² overflows), and beyond these no
    # sensor measures anything
    scale_rel: float = Field(
        0.0, ge=0, le=1.0, description="relative standard uncertainty of scale"
    )
    linearity_mm: float = Field(
        0.0, ge=0, le=100.0, description="standard uncertainty of linearity, mm"
    )


class EncoderBudgetConfig(_Strict):
    """Type-B inputs of the encoders (default zero)."""

    resolution_mm: float = Field(
        0.0, ge=0, le=10.0, description="quantisation step of the encoder readings, mm (uniform)"
    )


class AnalysisConfig(_Strict):
    method: Literal["orthod", "paper"] = Field(
        "orthod",
        description="paper: plain TLS, fixed 0.02 mm rejection, no scale calibration",
    )
    outliers: OutlierConfig = Field(default_factory=OutlierConfig)
    threshold_deg: float = Field(0.05, gt=0, le=45.0, description="T_abc of the paper's Table 1")
    scale_calibration: Literal["auto", "encoder", "none"] = "auto"
    drift: Literal["auto", "estimate", "none"] = Field(
        "auto",
        description="sensor drift: auto estimates it (jointly with the lines) when the run "
        "went out and back (passes: 2); estimate always (one pass cannot separate it: an "
        "error); none never. Two passes always have each line's reversal removed",
    )
    uncertainty: UncertaintyConfig = Field(default_factory=UncertaintyConfig)
    artifact: ArtifactConfig = Field(default_factory=ArtifactConfig)
    sensors: SensorBudgetConfig = Field(default_factory=SensorBudgetConfig)
    encoders: EncoderBudgetConfig = Field(default_factory=EncoderBudgetConfig)

    def effective(self) -> AnalysisConfig:
        """The settings actually used: ``method: paper`` fixes the paper's choices."""
        if self.method != "paper":
            return self
        return self.model_copy(
            update={
                "outliers": OutlierConfig(method="fixed", threshold_mm=0.02),
                "scale_calibration": "none",
            }
        )
