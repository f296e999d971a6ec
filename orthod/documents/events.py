"""events.jsonl's records as typed models (pydantic v2): what the runner, the
sequencer and the stage's event sink write, and what the daemon, the CLI and
the report read through attributes.

One line of events.jsonl is one JSON object ``{"t": UTC ISO time to the ms,
"event": kind, …fields}`` (docs/reference.md §6). Each kind orthod writes has
its model here (:data:`EVENT_TYPES`, keyed by kind); :data:`RunEvent` is their
union, discriminated on ``event``. The convention is that of
:mod:`orthod.estimate.results`: fields named as the JSON keys, units in the
names (``_mm``, ``_s``), a field a kind does not always carry optional and
absent from the line when unset, keys a model does not name kept
(``extra="allow"``).

Compatibility: a line whose kind orthod does not know (an older or a newer
orthod, a driver's own event) or whose fields do not fit its kind's model
reads as :class:`OtherEvent`, with every key kept — so an old file still
reads, and nothing of a line is lost on the way to the daemon's feed.

A record is written with its keys in the order they were given (the writer's
order, as the dict it replaced), whatever the order of the model's fields:
``t`` and ``event`` first, then the fields as passed, then those it was given
no value for are absent. That keeps events.jsonl byte-identical to what the
untyped writer wrote.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal, Self

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    ModelWrapValidatorHandler,
    PrivateAttr,
    Tag,
    TypeAdapter,
    ValidationError,
    model_validator,
)

#: a number as written: a float, or an int where an integral value is echoed as one
Number = int | float
#: a vector of mm as written (null where the writer had a NaN)
VecMm = list[Number | None]


class Event(BaseModel):
    """One line of events.jsonl: its time and kind, and the fields of its kind."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)

    #: UTC, ISO 8601 to the millisecond; set when the store writes the record
    t: str | None = None
    event: str | None = None
    _order: tuple[str, ...] = PrivateAttr(default=())

    @model_validator(mode="wrap")
    @classmethod
    def _keep_order(cls, data: Any, handler: ModelWrapValidatorHandler[Event]) -> Event:
        record = handler(data)
        if isinstance(data, Mapping):
            fields = cls.model_fields
            record._order = tuple((fields[k].alias or k) if k in fields else str(k) for k in data)
        return record

    def stamped(self, t: str) -> Self:
        """The same record with its time ``t`` (the store's, at writing)."""
        out = self.model_copy(update={"t": t})
        out._order = self._order
        return out

    def to_json(self) -> dict[str, Any]:
        """The line as written: ``t``, ``event``, then the fields in the order given."""
        data = self.model_dump(mode="python", by_alias=True, exclude_unset=True)
        head: dict[str, Any] = {}
        if "t" in data:
            head["t"] = data.pop("t")
        data.pop("event", None)
        if self.event is not None:
            head["event"] = self.event
        first = [k for k in self._order if k in data]
        rest = [k for k in data if k not in self._order]
        return head | {k: data[k] for k in first + rest}


# ----------------------------------------------------------------- the run


class Start(Event):
    """A run begins (``start``) or an interrupted one goes on (``resume_run``)."""

    event: Literal["start", "resume_run"] = "start"
    campaign: str
    bench: str
    total_points: int
    already_done: int = 0
    estimated_duration_s: Number
    #: a verification run: the run whose C commands it, or "firmware"
    compensation: str | None = None
    firmware: dict[str, Number] | None = None  # the controller's skew factors in force
    orthod_version: str | None = None
    #: {"file": name, "sha256": hex} of the campaign and bench files (null: unreadable)
    campaign_file: dict[str, str] | None = None
    bench_file: dict[str, str] | None = None


class Stop(Event):
    """The run ended: its status (completed, aborted, interrupted, failed) and why."""

    event: Literal["stop"] = "stop"
    status: str
    reason: str = ""


class WarningEvent(Event):
    """What the operator should know though nothing failed (the run's, or a stage's
    with its ``device`` and ``reason``)."""

    event: Literal["warning"] = "warning"
    device: str | None = None
    reason: str | None = None
    message: str = ""


class Pause(Event):
    event: Literal["pause"] = "pause"


class Resume(Event):
    event: Literal["resume"] = "resume"


class TrajectoryStart(Event):
    """A pass of a trajectory begins: ``points`` still to acquire in it."""

    event: Literal["trajectory_start"] = "trajectory_start"
    points: int
    trajectory: str
    pass_: int = Field(0, alias="pass")
    round: int | None = None  # until: decided: the round (1-based)


class TrajectoryEnd(Event):
    event: Literal["trajectory_end"] = "trajectory_end"
    trajectory: str
    pass_: int = Field(0, alias="pass")
    round: int | None = None


class Correction(Event):
    """One closed-loop correction of a point's position (encoders): the error
    left and the command sent next (mm, stage frame)."""

    event: Literal["correction"] = "correction"
    trajectory: str
    index: int
    attempt: int
    error_mm: VecMm
    command_mm: VecMm


class ToleranceNotMet(Event):
    """A point read where the corrections left it, outside ``position_tolerance_mm``."""

    event: Literal["tolerance_not_met"] = "tolerance_not_met"
    trajectory: str
    index: int
    error_mm: VecMm
    tolerance_mm: Number


class Fault(Event):
    """A device error: at a point (its attempt, and whether it is retried) or when
    stopping the stage."""

    event: Literal["fault"] = "fault"
    trajectory: str | None = None
    index: int | None = None
    attempt: int | None = None
    device: str | None = None
    error: str = ""
    retrying: bool | None = None


class Retry(Event):
    """A bus request retried after a transient error (drivers.bus)."""

    event: Literal["retry"] = "retry"
    bus: str
    device: str
    request: str
    attempt: int
    retries: int
    error: str  # the error's type
    message: str


class PreflightReading(Event):
    """The sensors at the first point before a hardware run (mm), and that point."""

    event: Literal["preflight_reading"] = "preflight_reading"
    readings_mm: VecMm
    at_mm: VecMm


class PreflightOutOfRange(Event):
    """A sensor out of its range at the pre-flight: each one's reading (mm)."""

    event: Literal["preflight_out_of_range"] = "preflight_out_of_range"
    readings_mm: dict[str, Number | None] | None = None
    error: str = ""


class LookPair(BaseModel):
    """One pair at one look of a sequential run (orthod.estimate.decisions.PairLook)."""

    model_config = ConfigDict(extra="allow")

    angle_deg: Number | None = None
    deviation_deg: Number | None = None
    u_deg: Number | None = None
    U_deg: Number | None = None
    k_look: Number | None = None
    U_look_deg: Number | None = None
    verdict: str | None = None
    final: bool = False
    decided_at: int | None = None
    k_decided: Number | None = None


class Look(Event):
    """One look of an ``until: decided`` run: what was acquired, its boundary, each
    pair's verdict then (``error``: the look could not be analysed)."""

    event: Literal["look"] = "look"
    look: int
    of: int
    points: int
    fraction: Number
    k_look: Number
    error: str | None = None
    pairs: dict[str, LookPair] = Field(default_factory=dict)
    all_final: bool = False


# ----------------------------------------------------------------- the stage's


class PositionLost(Event):
    """The controller can no longer vouch for its position (drivers.base.STAGE_EVENTS)."""

    event: Literal["position_lost"] = "position_lost"
    device: str | None = None
    axis: int | None = None
    flag: str | None = None
    alarm: int | None = None
    reason: str = ""


class Homed(Event):
    event: Literal["homed"] = "homed"
    device: str | None = None


class StageRecovery(Event):
    event: Literal["stage_recovery"] = "stage_recovery"
    device: str | None = None
    action: str = ""
    reason: str = ""


class StageRecovered(Event):
    event: Literal["stage_recovered"] = "stage_recovered"
    device: str | None = None
    alarm: int | None = None
    action: str | None = None
    position_lost: bool | None = None
    message: str = ""


class StageStopped(Event):
    """A stop completed: ``held`` (decelerated, position kept) where the stage says."""

    event: Literal["stage_stopped"] = "stage_stopped"
    device: str | None = None
    held: bool | None = None
    state: str | None = None
    reset_during_motion: bool | None = None


class StopFailed(Event):
    event: Literal["stop_failed"] = "stop_failed"
    device: str | None = None
    error: str = ""
    after: str = ""  # the failed move's error


class LimitSwitchPressed(Event):
    event: Literal["limit_switch_pressed"] = "limit_switch_pressed"
    device: str | None = None
    pins: str = ""
    alarm: int | None = None
    message: str = ""


class OtherEvent(Event):
    """A line of a kind orthod does not model, or whose fields do not fit it: every key kept."""


class SampleNotice(Event):
    """Not in events.jsonl: a point acquired, told to the store's listeners (the
    daemon's feed) with the run's progress."""

    event: Literal["sample"] = "sample"
    sample: dict[str, Any]
    done: int
    total: int


#: every kind events.jsonl holds that orthod models, and its model
EVENT_TYPES: dict[str, type[Event]] = {
    "start": Start,
    "resume_run": Start,
    "stop": Stop,
    "warning": WarningEvent,
    "pause": Pause,
    "resume": Resume,
    "trajectory_start": TrajectoryStart,
    "trajectory_end": TrajectoryEnd,
    "correction": Correction,
    "tolerance_not_met": ToleranceNotMet,
    "fault": Fault,
    "retry": Retry,
    "preflight_reading": PreflightReading,
    "preflight_out_of_range": PreflightOutOfRange,
    "look": Look,
    "position_lost": PositionLost,
    "homed": Homed,
    "stage_recovery": StageRecovery,
    "stage_recovered": StageRecovered,
    "stage_stopped": StageStopped,
    "stop_failed": StopFailed,
    "limit_switch_pressed": LimitSwitchPressed,
}

OTHER = "other"


def _kind(data: Any) -> str:
    """The union's tag of a record: its kind where modelled (``resume_run`` is a
    :class:`Start`), else :data:`OTHER`."""
    kind = data.get("event") if isinstance(data, Mapping) else getattr(data, "event", None)
    if kind == "resume_run":
        return "start"
    return kind if isinstance(kind, str) and kind in EVENT_TYPES else OTHER


RunEvent = Annotated[
    Annotated[Start, Tag("start")]
    | Annotated[Stop, Tag("stop")]
    | Annotated[WarningEvent, Tag("warning")]
    | Annotated[Pause, Tag("pause")]
    | Annotated[Resume, Tag("resume")]
    | Annotated[TrajectoryStart, Tag("trajectory_start")]
    | Annotated[TrajectoryEnd, Tag("trajectory_end")]
    | Annotated[Correction, Tag("correction")]
    | Annotated[ToleranceNotMet, Tag("tolerance_not_met")]
    | Annotated[Fault, Tag("fault")]
    | Annotated[Retry, Tag("retry")]
    | Annotated[PreflightReading, Tag("preflight_reading")]
    | Annotated[PreflightOutOfRange, Tag("preflight_out_of_range")]
    | Annotated[Look, Tag("look")]
    | Annotated[PositionLost, Tag("position_lost")]
    | Annotated[Homed, Tag("homed")]
    | Annotated[StageRecovery, Tag("stage_recovery")]
    | Annotated[StageRecovered, Tag("stage_recovered")]
    | Annotated[StageStopped, Tag("stage_stopped")]
    | Annotated[StopFailed, Tag("stop_failed")]
    | Annotated[LimitSwitchPressed, Tag("limit_switch_pressed")]
    | Annotated[OtherEvent, Tag(OTHER)],
    Discriminator(_kind),
]
"""A line of events.jsonl: the model of its kind, :class:`OtherEvent` for any other."""

_RUN_EVENT: TypeAdapter[RunEvent] = TypeAdapter(RunEvent)


EVENTS_SCHEMA = "orthod.events/1"


def events_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one line of events.jsonl, from :data:`RunEvent`.

    ``anyOf``, not pydantic's ``oneOf``: :class:`OtherEvent` accepts every object,
    so a line of a modelled kind matches its model and it both.
    """
    schema = _RUN_EVENT.json_schema(by_alias=True, mode="validation")
    schema["anyOf"] = schema.pop("oneOf")
    schema["$id"] = EVENTS_SCHEMA
    schema["title"] = "orthod events.jsonl line"
    return schema


def parse_event(data: Mapping[str, Any]) -> Event:
    """One record (a parsed line, or a stage's event dict) as its kind's model.

    A record that does not fit its kind's model (an older orthod's fields) is an
    :class:`OtherEvent` with every key kept, never an error.
    """
    try:
        return _RUN_EVENT.validate_python(data)
    except ValidationError:
        pass
    try:
        return OtherEvent.model_validate(
            {k: v for k, v in data.items() if k not in ("t", "event") or isinstance(v, str)}
        )
    except ValidationError:  # pragma: no cover - every value fits an extra key
        return OtherEvent()


__all__ = [
    "EVENTS_SCHEMA",
    "EVENT_TYPES",
    "Correction",
    "Event",
    "Fault",
    "Homed",
    "LimitSwitchPressed",
    "Look",
    "LookPair",
    "OtherEvent",
    "Pause",
    "PositionLost",
    "PreflightOutOfRange",
    "PreflightReading",
    "Resume",
    "Retry",
    "RunEvent",
    "SampleNotice",
    "StageRecovered",
    "StageRecovery",
    "StageStopped",
    "Start",
    "Stop",
    "StopFailed",
    "ToleranceNotMet",
    "TrajectoryEnd",
    "TrajectoryStart",
    "WarningEvent",
    "events_schema",
    "parse_event",
]
