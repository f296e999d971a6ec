"""What every stage keeps of the contract (drivers.base.Stage), checked on a live stage.

:func:`check_stage_contract` plays the contract's promises against a stage that
is connected to a controller (real or emulated) with nothing else moving it:
the event sink (set, routed, restored), the declared capabilities
(``limits``/``step_mm`` agreeing, ``can_home``/``home``), a target outside
``travel_mm`` refused before anything moves, a move landing on its target
within the step grid, and ``stop`` on an idle stage (prompt, idempotent,
position kept). ``tests/test_stage_conformance.py`` runs it for every
controller the simulated bench can serve; a new controller gets it by
adding its wire emulator's row.
"""

from __future__ import annotations

from typing import Any

import pytest

from drivers.base import STAGE_EVENTS, Stage, Vec3
from drivers.errors import StageError, TravelLimitError


def _inside(stage: Stage, fraction: float) -> Vec3:
    """A point ``fraction`` of the way through the stage's travel on every axis."""
    x, y, z = (lo + fraction * (hi - lo) for lo, hi in (stage.travel_mm[a] for a in "xyz"))
    return (x, y, z)


def check_stage_contract(stage: Stage) -> None:
    """Every promise of the stage contract this stage can be held to without faults."""
    events: list[dict[str, Any]] = []
    earlier: list[dict[str, Any]] = []
    stage.connect()
    # -- the event sink: set, routed, restored ---------------------------------
    stage.set_event_sink(earlier.append)
    previous = stage.set_event_sink(events.append)
    assert previous is not None, "set_event_sink must return the sink it replaces"
    previous({"event": "probe"})
    assert earlier == [{"event": "probe"}], "the returned sink is the one set before"
    # -- declared capabilities ---------------------------------------------------
    assert isinstance(stage.controller_name, str) and stage.controller_name
    assert isinstance(stage.position_name, str) and stage.position_name
    limits = stage.limits()
    step = stage.step_mm()
    if limits is not None and limits.step_mm is not None:
        assert step == pytest.approx(limits.step_mm), "step_mm() is the limits' step"
    if limits is not None and limits.box_mm is not None:
        for axis, (lo, hi) in limits.box_mm.items():
            assert lo < hi, f"the box of {axis} is empty"
    # -- a target outside travel: refused, nothing moved -------------------------
    start = stage.position()
    hi_x = stage.travel_mm["x"][1]
    with pytest.raises(TravelLimitError):
        stage.move_to((hi_x + 1.0, start[1], start[2]))
    assert stage.position() == pytest.approx(start, abs=1e-9)
    # -- a move lands on its target, on the step grid ------------------------------
    target = _inside(stage, 0.4)
    stage.move_to(target)
    slack = [0.5 * s + 0.0011 for s in (step or (0.001, 0.001, 0.001))]
    at = stage.position()
    for a, (p, t, tol) in enumerate(zip(at, target, slack, strict=True)):
        assert abs(p - t) <= tol, f"axis {'xyz'[a]} at {p}, target {t}"
    # -- stop on an idle stage: prompt, idempotent, position kept ------------------
    stage.stop()
    stage.stop()
    assert stage.position() == pytest.approx(at, abs=1e-9)
    stage.move_to(_inside(stage, 0.5))  # and it still moves after a stop
    # -- homing, where the controller has it ---------------------------------------
    if stage.can_home:
        stage.home()
        assert any(e["event"] == "homed" for e in events), "home() emits homed"
    else:
        with pytest.raises(StageError):
            stage.home()
    # -- mark_position_lost reaches the sink ---------------------------------------
    stage.mark_position_lost("conformance check")
    lost = [e for e in events if e["event"] == "position_lost"]
    assert lost and lost[-1]["device"] == stage.name
    assert lost[-1]["reason"] == "conformance check"
    assert {e["event"] for e in events} <= set(STAGE_EVENTS), "only declared events"
    # -- restoring the sink: events go back where they went -----------------------
    stage.set_event_sink(previous)
    count = len(events)
    stage.emit_event("stage_stopped", held=True, state="conformance")
    assert len(events) == count
    assert earlier[-1] == {
        "event": "stage_stopped",
        "device": stage.name,
        "held": True,
        "state": "conformance",
    }
