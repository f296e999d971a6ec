"""events.jsonl's records are typed (orthod.documents.events): each kind reads as its
model, writes back byte for byte in the writer's key order, and a line orthod does
not model — an older or newer kind, fields that do not fit — still reads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.base import STAGE_EVENTS
from orthod.documents.events import (
    EVENT_TYPES,
    Correction,
    Fault,
    Look,
    OtherEvent,
    PositionLost,
    SampleNotice,
    Start,
    Stop,
    TrajectoryStart,
    WarningEvent,
    parse_event,
)
from orthod.store import RunStore, dumps_json, read_events, read_run_events

T = "2026-12-24T22:30:05.793+00:00"

#: one line of each kind as orthod writes it (keys in the writer's order)
LINES = [
    {
        "t": T,
        "event": "start",
        "campaign": "demo",
        "bench": "bench-sim",
        "total_points": 75,
        "already_done": 0,
        "estimated_duration_s": 54.28305546106178,
        "compensation": "20261216T163048.452Z-demo",
        "orthod_version": "0.1.0",
        "campaign_file": {"file": "campaign-demo.yaml", "sha256": "ab"},
        "bench_file": None,
    },
    {
        "t": T,
        "event": "resume_run",
        "campaign": "demo",
        "bench": "bench-sim",
        "total_points": 75,
        "already_done": 30,
        "estimated_duration_s": 12,
        "compensation": "firmware",
        "firmware": {"xy": 0.001, "xz": 0.0, "yz": -0.002},
    },
    {"t": T, "event": "warning", "message": "settle_s is short"},
    {"t": T, "event": "warning", "device": "grbl", "reason": "unlocked", "message": "m"},
    {"t": T, "event": "pause"},
    {"t": T, "event": "resume"},
    {"t": T, "event": "trajectory_start", "points": 25, "trajectory": "x", "pass": 0},
    {"t": T, "event": "trajectory_start", "points": 8, "trajectory": "y", "pass": 1, "round": 2},
    {"t": T, "event": "trajectory_end", "trajectory": "x", "pass": 0},
    {
        "t": T,
        "event": "correction",
        "trajectory": "x",
        "index": 5,
        "attempt": 1,
        "error_mm": [0.0012000000000043087, None, 0.0],
        "command_mm": [21.788, 25.0, 25.0],
    },
    {
        "t": T,
        "event": "tolerance_not_met",
        "trajectory": "x",
        "index": 5,
        "error_mm": [0.002, 0.0, 0.0],
        "tolerance_mm": 0.001,
    },
    {
        "t": T,
        "event": "fault",
        "trajectory": "x",
        "index": 3,
        "attempt": 1,
        "device": "sensors",
        "error": "timeout",
        "retrying": True,
    },
    {"t": T, "event": "fault", "device": "stage", "error": "stop failed: x"},
    {
        "t": T,
        "event": "retry",
        "bus": "rs485",
        "device": "sensors",
        "request": "#01",
        "attempt": 1,
        "retries": 2,
        "error": "DeviceTimeout",
        "message": "no reply",
    },
    {"t": T, "event": "preflight_reading", "readings_mm": [0.1, -0.2, 0.0], "at_mm": [1, 2, 3]},
    {"t": T, "event": "preflight_out_of_range", "readings_mm": {"a": 2.6, "b": None}, "error": "e"},
    {
        "t": T,
        "event": "look",
        "look": 1,
        "of": 3,
        "points": 32,
        "fraction": 0.3333333333333333,
        "k_look": 3.47,
        "pairs": {
            "xy": {
                "angle_deg": 89.8,
                "deviation_deg": -0.2,
                "u_deg": 0.01,
                "U_deg": 0.02,
                "k_look": 3.47,
                "U_look_deg": 0.0347,
                "verdict": "non-orthogonal",
                "final": True,
                "decided_at": 1,
                "k_decided": 3.47,
            }
        },
        "all_final": False,
    },
    {
        "t": T,
        "event": "look",
        "look": 2,
        "of": 3,
        "points": 2,
        "fraction": 0.5,
        "k_look": 2.5,
        "error": "too few points",
        "pairs": {},
        "all_final": False,
    },
    {"t": T, "event": "position_lost", "device": "zaber", "axis": 1, "flag": "FF", "reason": "r"},
    {"t": T, "event": "position_lost", "device": "grbl", "alarm": 1, "reason": "hard limit"},
    {"t": T, "event": "homed", "device": "grbl"},
    {"t": T, "event": "stage_recovery", "device": "grbl", "action": "$H", "reason": "lost"},
    {
        "t": T,
        "event": "stage_recovered",
        "device": "zaber",
        "cleared": {"1": ["WR"]},
        "position_lost": False,
        "message": "warnings cleared",
    },
    {
        "t": T,
        "event": "stage_stopped",
        "device": "grbl",
        "held": False,
        "state": "Idle",
        "reset_during_motion": True,
    },
    {"t": T, "event": "stop_failed", "device": "grbl", "error": "e", "after": "a"},
    {
        "t": T,
        "event": "limit_switch_pressed",
        "device": "grbl",
        "pins": "X",
        "alarm": 1,
        "message": "",
    },
    {"t": T, "event": "stop", "status": "completed", "reason": ""},
]


@pytest.mark.parametrize("line", LINES, ids=lambda d: str(d["event"]))
def test_each_kind_reads_as_its_model_and_writes_back_byte_for_byte(line: dict) -> None:
    event = parse_event(line)
    assert type(event) is EVENT_TYPES[line["event"]]
    assert dumps_json(event.to_json()) == dumps_json(line)


def test_fields_read_through_attributes() -> None:
    start, _, _, warning, *_ = (parse_event(d) for d in LINES)
    assert isinstance(start, Start) and start.total_points == 75 and start.t == T
    assert isinstance(warning, WarningEvent) and warning.device == "grbl"
    look = parse_event(LINES[16])
    assert isinstance(look, Look) and look.pairs["xy"].decided_at == 1
    assert look.pairs["xy"].U_look_deg == pytest.approx(0.0347)
    traj = parse_event(LINES[7])
    assert isinstance(traj, TrajectoryStart) and (traj.pass_, traj.round) == (1, 2)


def test_an_integral_number_stays_an_int_and_a_float_a_float() -> None:
    """1 and 1.0 are different bytes in the file: neither is turned into the other."""
    resumed = parse_event(LINES[1])
    assert dumps_json(resumed.to_json()).count('"estimated_duration_s": 12,') == 1
    assert '"at_mm": [1, 2, 3]' in dumps_json(parse_event(LINES[14]).to_json())


def test_a_record_is_written_in_the_order_given_not_the_models() -> None:
    """A stage's event puts its own fields first (Zaber: axis, flag before reason);
    the model's declaration order does not reorder the line."""
    info = {"event": "position_lost", "device": "z", "reason": "r", "flag": "FF", "axis": 2}
    event = parse_event(info)
    assert isinstance(event, PositionLost)
    assert list(event.to_json()) == ["event", "device", "reason", "flag", "axis"]
    built = Fault(error="e", device="stage")
    assert list(built.to_json()) == ["event", "error", "device"]


@pytest.mark.parametrize(
    "line",
    [
        {"t": T, "event": "calibrated", "gain": 1.01},  # a kind this orthod does not know
        {"t": T, "event": "stop", "reason": "no status: an older writer"},
        {"t": T, "event": "look", "look": "first"},  # fields that do not fit
        {"t": T, "note": "no kind at all"},
    ],
)
def test_a_line_orthod_does_not_model_reads_with_every_key_kept(line: dict) -> None:
    event = parse_event(line)
    assert isinstance(event, OtherEvent)
    assert event.to_json() == line
    assert event.t == T and event.event == line.get("event")


def test_every_stage_event_kind_has_its_model() -> None:
    assert set(STAGE_EVENTS) <= set(EVENT_TYPES)


def test_the_store_writes_typed_records_as_lines_and_reads_them_back(tmp_path: Path) -> None:
    store = RunStore.create(tmp_path, "ev", {"name": "ev"})
    told: list[object] = []
    store.listeners.append(told.append)
    try:
        store.event(TrajectoryStart(points=3, trajectory="x", pass_=0))
        store.event(
            Correction(
                trajectory="x",
                index=0,
                attempt=1,
                error_mm=[float("nan"), 0.0, 1e-4],
                command_mm=[1.0, 2.0, 3.0],
            ),
            durable=False,
        )
        store.notify(SampleNotice(sample={"index": 0}, done=1, total=3))
        store.event(Stop(status="completed"))
    finally:
        store.close()
    lines = store.events_path.read_text(encoding="utf-8").splitlines()
    assert [json.loads(x)["event"] for x in lines] == ["trajectory_start", "correction", "stop"]
    first = json.loads(lines[0])
    assert list(first) == ["t", "event", "points", "trajectory", "pass"]
    assert json.loads(lines[1])["error_mm"] == [None, 0.0, 1e-4]  # NaN is null
    events = read_run_events(store.events_path)
    assert [type(e) for e in events] == [TrajectoryStart, Correction, Stop]
    assert [dumps_json(e.to_json()) for e in events] == [
        dumps_json(d) for d in read_events(store.events_path)
    ]
    # the listeners got each record as written (stamped), and the notice
    assert [getattr(e, "event", None) for e in told] == [
        "trajectory_start",
        "correction",
        "sample",
        "stop",
    ]
    assert isinstance(told[0], TrajectoryStart) and told[0].t == first["t"]


def test_lines_that_are_not_objects_are_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    path.write_text('{"t": "x", "event": "pause"}\n[1, 2]\nnot json\n{"event": "resume"}\n')
    skipped: list[int] = []
    events = read_run_events(path, skipped)
    assert [e.event for e in events] == ["pause", "resume"] and skipped == [2, 3]


def test_orthod_schema_events_prints_one_lines_schema_with_every_kind() -> None:
    from typer.testing import CliRunner

    from orthod.cli.main import app

    out = CliRunner().invoke(app, ["schema", "events"])
    assert out.exit_code == 0, out.output
    schema = json.loads(out.output)
    assert schema["$id"] == "orthod.events/1" and "oneOf" not in schema
    kinds = {
        kind
        for d in schema["$defs"].values()
        if "event" in d.get("properties", {})
        for kind in d["properties"]["event"].get("enum", [d["properties"]["event"].get("const")])
    }
    assert set(EVENT_TYPES) <= kinds
    assert len(schema["anyOf"]) == len(set(EVENT_TYPES.values())) + 1  # and OtherEvent
