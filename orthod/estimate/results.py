"""results.json as typed models (pydantic v2): what the estimator writes and
every reader (report, daemon, CLI, machine export) reads through attributes.

One convention for every document of orthod: a pydantic ``BaseModel`` per
record, fields named as the JSON keys, units in the names (``_mm``, ``_deg``,
``_um_per_m``) and frames in the docstrings (readings in the measurement
frame Q-UVW, stage directions in O-XYZ). :class:`Results` is the document of
docs/reference.md §5; :func:`results_schema` its JSON Schema
(``orthod schema results``).

Compatibility: a field orthod does not always write (a monte-carlo interval,
a two-pass line's reversal, a calibration) is optional and absent from the
file when unset, so ``to_json`` of a document read back gives the same keys
in the same order as the estimator wrote them. Readers accept keys they do
not know (``extra="allow"``: an older orthod reads a newer file, a newer one
reads an older file whose records lack what was added since); the tests pin
that the estimator writes none.

Reading: :func:`read_results_json` (the JSON, for the report and the export)
and :func:`read_results` (the models) read a file bounded and check it with
:func:`results_problems` — the models are the rules, each problem names its
field in the readers' words; :func:`parse_results` checks a document already
parsed (the daemon's answer). One check, whatever reads the document.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)
from pydantic_core import ErrorDetails

from orthod.errors import UserInputError
from orthod.estimate.angles import Verdict
from orthod.safe_read import read_text

__all__ = [
    "RESULTS_SCHEMA",
    "AngleDecision",
    "AngleRecord",
    "BudgetComponent",
    "Calibration",
    "Compensation",
    "LineRecord",
    "Results",
    "RunDecision",
    "UncertaintyBudget",
    "Verdict",
    "parse_results",
    "read_results",
    "read_results_json",
    "results_problems",
    "results_schema",
]

RESULTS_SCHEMA = "orthod.results/1"

#: a number written as the estimator computed it: a float, or an int where an
#: integral setting (``k: 2``) is echoed as one, so a round trip keeps its form
Number = int | float
UVW = dict[str, float]  # per reading axis u, v, w


def _three(v: list[float]) -> list[float]:
    if len(v) != 3:
        raise ValueError("three numbers expected")
    return v


def _three_by_three(m: list[list[float]]) -> list[list[float]]:
    if len(m) != 3 or any(len(r) != 3 for r in m):
        raise ValueError("a 3×3 matrix of numbers expected")
    return m


#: a vector of three numbers (a point in mm, a unit direction)
Vector3 = Annotated[list[float], AfterValidator(_three)]
#: a 3×3 matrix, rows
Matrix3 = Annotated[list[list[float]], AfterValidator(_three_by_three)]


class _Record(BaseModel):
    """Base of every results.json record: attributes by their JSON key."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)

    def unknown_keys(self) -> list[str]:
        """Keys of this record and its sub-records that the model does not name
        (dotted paths): what an older reader would carry along untyped."""
        out = [str(k) for k in (self.model_extra or {})]
        for name in type(self).model_fields:
            value = getattr(self, name)
            items: list[tuple[str, Any]] = []
            if isinstance(value, _Record):
                items = [(name, value)]
            elif isinstance(value, dict):
                items = [(f"{name}.{k}", v) for k, v in value.items()]
            elif isinstance(value, list):
                items = [(f"{name}[{i}]", v) for i, v in enumerate(value)]
            for prefix, v in items:
                if isinstance(v, _Record):
                    out += [f"{prefix}.{k}" for k in v.unknown_keys()]
        return out


# ----------------------------------------------------------------- lines


class StraightnessPlane(_Record):
    """One of the two planes through the line (e1, e2 ⟂ the direction), mm."""

    lsq: float
    min_zone: float
    deviation_direction: list[float]  # unit, Q-UVW


class Straightness(_Record):
    """Straightness of a line about its fitted TLS line, mm (worse plane)."""

    lsq: float
    min_zone: float
    planes: dict[str, StraightnessPlane] | None = None


class StraightnessUm(_Record):
    lsq: float
    min_zone: float


class StraightnessUPlane(_Record):
    noise_sd_mm: float
    noise_floor_lsq_mm: float
    noise_floor_min_zone_mm: float
    u_lsq_mm: float
    U_lsq_mm: float
    u_min_zone_mm: float
    U_min_zone_mm: float
    noise_limited: bool


class StraightnessU(_Record):
    """The straightness against the noise floor of the readings (mm)."""

    noise_source: str
    k: Number
    noise_floor_lsq_mm: float
    noise_floor_min_zone_mm: float
    U_lsq_mm: float
    U_min_zone_mm: float
    noise_limited: bool
    planes: dict[str, StraightnessUPlane] | None = None


class Residuals(_Record):
    """Each point's deviation from the line: σ (mm) at angle η (deg) about it."""

    index: list[int]
    sigma_mm: list[float | None]
    eta_deg: list[float | None]
    eta_reference: str | None = None
    pass_: list[int] | None = Field(None, alias="pass")


class LineRecord(_Record):
    """One trajectory's fitted line (Q-UVW, mm) and its rejection."""

    point_mm: Vector3 | None = None  # the centroid of the points used
    direction: Vector3 | None = None  # unit, oriented along the travel
    direction_angles_deg: list[float] | None = None
    points: int | None = None
    used: int | None = None
    rejected: list[int] = Field(default_factory=list)  # point indices dropped
    rms_residual_mm: float | None = None
    straightness_mm: Straightness | None = None
    residuals: Residuals | None = None
    stage_direction: Vector3 | None = None  # O-XYZ, unit
    travel_mm: float | None = None
    span_mm: float | None = None
    rejection_threshold_mm: float | None = None
    passes: int | None = None  # 2: out and back
    rejected_pass: list[int] | None = None
    reversal_mm: float | None = None
    reversal_u_mm: float | None = None
    reversal_vector_mm: list[float] | None = None
    straightness_u: StraightnessU | None = None
    straightness_um: StraightnessUm | None = None


# ----------------------------------------------------------------- angles


class AngleDecision(_Record):
    """A pair's sequential verdict (``until: decided``): the look that decided it."""

    look: int  # 1-based; the last look taken for a pair still open at the end
    final: bool
    k_look: float  # the coverage factor of that look's boundary


class AngleRecord(_Record):
    """The included angle of a pair of lines and its verdict (deg)."""

    angle_deg: float
    deviation_deg: float | None = None  # angle − 90°: positive is obtuse
    deviation_urad: float | None = None
    deviation_arcsec: float | None = None
    deviation_um_per_m: float | None = None  # ISO 230-1 squareness
    u_deg: float | None = None  # standard uncertainty
    U_deg: float | None = None  # expanded, k·u (monte-carlo: shortest 95 % interval)
    U_um_per_m: float | None = None
    k: Number | None = None
    verdict: Verdict | None = None
    coverage_interval_deg: list[float] | None = None
    u_closed_form_deg: float | None = None
    u_drift_deg: float | None = None
    decision: AngleDecision | None = None  # until: decided runs only


# ------------------------------------------------------ uncertainty budget


class BudgetComponent(_Record):
    """One row of a pair's GUM budget (ISO/IEC Guide 98-3)."""

    name: str
    type: Literal["A", "B"]
    input: str
    u_input: float | UVW | None
    unit: str
    distribution: str
    sensitivity_deg_per_unit: float | None
    u_deg: float
    notes: str
    share: float


class PairBudget(_Record):
    components: list[BudgetComponent]
    u_deg: float
    U_deg: float
    u_reported_deg: float


class UncertaintyBudget(_Record):
    method: str
    k: Number
    pairs: dict[str, PairBudget]


# ---------------------------------------------------------- compensation


class Compensation(_Record):
    """The stage axes (columns, Q-UVW) and C = the matrix that squares them.

    ``axes`` and ``matrix`` are None with a ``reason`` when the lines do not
    determine three axes.
    """

    axes: Matrix3 | None = None
    matrix: Matrix3 | None = None
    frame_in_measurement: list[list[float]] | None = None
    reason: str | None = None


class FirmwareFactors(_Record):
    """The skew factors a controller applied to every move (docs/reference.md §9, §12)."""

    xy: float
    xz: float
    yz: float


class CompensationApplied(_Record):
    """A verification run's compensation: whose C its moves went through
    (``run``, ``matrix``), or the controller's own skew correction (``firmware``,
    its ``profile``, and ``run`` when the measured run is known)."""

    run: str | None = None
    matrix: list[list[float]] | None = None
    firmware: FirmwareFactors | None = None
    profile: str | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> CompensationApplied:
        if (self.matrix is None) == (self.firmware is None):
            raise ValueError("give either matrix (with run) or firmware")
        if self.matrix is not None and self.run is None:
            raise ValueError("run: required with matrix")
        return self


# ----------------------------------------------------------------- method


class TypeBInputs(_Record):
    sensor_scale_rel: float
    face_squareness_deg: float
    encoder_resolution_mm: float
    sensor_linearity_mm: float


class UncertaintyMethod(_Record):
    method: Literal["closed-form", "monte-carlo"]
    k: Number
    trials: int | None = None
    seed: int | None = None
    noise_sd_mm: UVW | None = None


class DriftMethod(_Record):
    mode: str
    passes: int
    estimated: bool
    reversals_removed: bool


class OutlierRule(_Record):
    method: str
    k: float
    max_fraction: float
    threshold_mm: float


class Method(_Record):
    """How the results were obtained: the analysis settings in effect."""

    analysis: str
    line_fit: str
    outliers: OutlierRule
    scale_calibration: str
    scale_calibration_note: str | None = None
    uncertainty: UncertaintyMethod
    type_b: TypeBInputs | None = None
    resolution_mm: float | None = None
    drift: DriftMethod | None = None


# ------------------------------------------------------- drift, calibration


class SensorDrift(_Record):
    rate_mm_per_min: float
    u_mm_per_min: float
    reading: str  # the reading axis (u, v, w) of the sensor


class Calibration(_Record):
    """The encoder-referenced scale calibration (gain G readings/positions)."""

    scale_factors: UVW
    tilt_deg: UVW | None = None
    gain_mm_per_mm: list[list[float]] | None = None
    source: str | None = None
    scale_factor_u: UVW | None = None
    scale_factor_U: UVW | None = None
    k: Number | None = None
    tilt_interval_deg: dict[str, list[float]] | None = None
    tilt_upper_bound_deg: UVW | None = None
    below_one: list[str] | None = None


class RunDecision(_Record):
    """How a run with ``until: decided`` stopped (orthod.estimate.decisions)."""

    until: Literal["decided"]
    looks_planned: int
    looks_used: int
    stopped: Literal["decided", "complete"]
    rule: str


class RunRef(_Record):
    name: str
    dir: str


# --------------------------------------------------------------- document


class ToDecide(_Record):
    """The planner's campaign, from this run, that would decide the pairs U left undecided
    (orthod.campaign.runner.planner_answer; docs/reference.md §5)."""

    pairs: list[str]
    tur: float
    reachable: bool | None = None
    U_deg: dict[str, float] | None = None  # the planned U of each pair
    duration_s: float | None = None
    passes: int | None = None
    limiting: str | None = None
    max_time_min: float | None = None
    error: str | None = None  # why the planner could not plan


class Results(_Record):
    """results.json (docs/reference.md §5), in the order the estimator writes it."""

    schema_: str = Field(RESULTS_SCHEMA, alias="schema")
    lines: dict[str, LineRecord] = Field(default_factory=dict)
    angles: dict[str, AngleRecord] = Field(default_factory=dict)
    threshold_deg: float | None = None
    orthogonal: bool | None = None
    verdict: Verdict | None = None
    deviation_sign: str | None = None
    reason: str | None = None  # why there are no angles (a run cut short)
    compensation: Compensation | None = None
    method: Method | None = None
    uncertainty_budget: UncertaintyBudget | None = None
    warnings: list[str] | None = None
    drift: dict[str, SensorDrift] | None = None
    calibration: Calibration | None = None
    incomplete: dict[str, int] | None = None  # trajectories with < 3 points
    decision: RunDecision | None = None  # until: decided runs only
    to_decide: ToDecide | None = None  # a run with pairs U left undecided
    run: RunRef | None = None
    compensation_applied: CompensationApplied | None = None
    meta: dict[str, Any] | None = None  # orthod.traceability.run_meta

    def to_json(self) -> dict[str, Any]:
        """The document as written: the keys set, by their JSON names."""
        return self.model_dump(mode="python", by_alias=True, exclude_unset=True)


def results_schema() -> dict[str, Any]:
    """results.json's JSON Schema (draft 2020-12), from :class:`Results`."""
    schema = Results.model_json_schema(by_alias=True, mode="validation")
    schema["$id"] = RESULTS_SCHEMA
    schema["title"] = "orthod results.json"
    return schema


#: fields whose value is a vector of three numbers / a 3×3 matrix (for the phrase)
_VECTORS = {"point_mm", "direction", "stage_direction"}
_MATRICES = {"axes", "matrix"}
#: what a field should be, in the readers' words, by pydantic's error type
_PHRASES = {
    "dict_type": "a mapping expected",
    "model_type": "a mapping expected",
    "model_attributes_type": "a mapping expected",
    "float_type": "a number expected",
    "float_parsing": "a number expected",
    "finite_number": "a number expected",
    "int_type": "a whole number expected",
    "int_parsing": "a whole number expected",
    "int_from_float": "a whole number expected",
    "string_type": "a word expected",
    "bool_type": "true or false expected",
    "bool_parsing": "true or false expected",
    "list_type": "a list expected",
    "missing": "required",
}
#: whole fields, said of themselves
_FIELDS = {
    "lines": "a mapping of line name to line expected",
    "angles": "a mapping of pair name to angle expected",
    "run": "a mapping with name and dir expected",
    "calibration.scale_factors": "u, v and w numbers expected",
}
#: the names pydantic gives a union's members in an error's location
_UNION_MEMBERS = {"int", "float", "str", "bool", "none"}


def _problem(err: ErrorDetails) -> tuple[str, str]:
    """(field path, what it should be) of one validation error."""
    loc = [p for p in err["loc"] if not (isinstance(p, str) and (p in _UNION_MEMBERS or "[" in p))]
    names = [str(p) for p in loc]
    phrase = _PHRASES.get(err["type"], err["msg"])
    if err["type"] == "value_error":
        phrase = err["msg"].removeprefix("Value error, ")
    # an element of a vector, a matrix, the rejected indices: the field itself is wrong
    for i, p in enumerate(loc):
        if isinstance(p, str) and (p in _VECTORS or p in _MATRICES or p == "rejected"):
            if i + 1 < len(loc) or err["type"] == "list_type":
                names = names[: i + 1]
                phrase = (
                    "three numbers expected"
                    if p in _VECTORS
                    else "a list of point indices expected"
                    if p == "rejected"
                    else "a 3×3 matrix of numbers expected"
                )
            break
    if names and names[0] == "run":
        names, phrase = ["run"], _FIELDS["run"]
    elif names[:2] == ["calibration", "scale_factors"]:
        names, phrase = names[:2], _FIELDS["calibration.scale_factors"]
    elif len(names) == 1 and names[0] in _FIELDS and phrase == "a mapping expected":
        phrase = _FIELDS[names[0]]
    return ".".join(names), phrase


def results_problems(data: Any) -> list[str]:
    """What in a results document (parsed JSON) has the wrong shape for
    :class:`Results`, each problem naming its field ("angles.xy.u_deg: a
    number expected"); an empty list is a document every reader can read.

    The one check of a results document: the models are the rules, this says
    what they found in the readers' words (a field given two ways, as a
    union's members, is one problem).
    """
    return _checked(data)[1]


def _checked(data: Any) -> tuple[Results | None, list[str]]:
    """The document as :class:`Results` and no problems, or None and its problems."""
    if not isinstance(data, dict):
        return None, ["not a JSON object"]
    try:
        return Results.model_validate(data), []
    except ValidationError as exc:
        found: dict[str, str] = {}
        for err in exc.errors():
            where, phrase = _problem(err)
            if where not in found or phrase == "a number expected":
                found[where] = phrase
        return None, [f"{where}: {phrase}" if where else phrase for where, phrase in found.items()]


def read_results_json(path: Path) -> dict[str, Any]:
    """results.json at ``path`` read bounded (:mod:`orthod.safe_read`) and checked
    (:func:`results_problems`), as the JSON it holds; anything else is a
    :class:`~orthod.errors.UserInputError` naming the file and the fields."""
    return _read(path)[0]


def _read(path: Path) -> tuple[dict[str, Any], Results]:
    text = read_text(path, "results")
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise UserInputError(
            f"{path}: not a readable results document (JSON: {exc}); a truncated file?"
        ) from None
    res, problems = _checked(doc)
    if res is None:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise UserInputError(f"{path}: " + "; ".join(problems[:3]) + more)
    assert isinstance(doc, dict)
    return doc, res


def read_results(path: Path) -> Results:
    """results.json at ``path`` as :class:`Results` (read and checked as by
    :func:`read_results_json`; UserInputError naming the file and fields)."""
    return _read(path)[1]


def parse_results(data: Any, source: str = "results.json") -> Results:
    """A results document (parsed JSON) as :class:`Results`, or ValueError
    naming ``source`` and the fields (:func:`results_problems`)."""
    res, problems = _checked(data)
    if res is None:
        raise ValueError(f"{source}: " + "; ".join(problems[:3]))
    return res
