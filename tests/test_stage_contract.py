"""The stage contract (drivers.base.Stage, SPEC §12): its declared defaults, its
event sink, its neutral limits, the registry and the transport rule.

A minimal stage implementing only the four abstract methods stands for a
controller that has none of the optional capabilities.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import pytest
from pydantic import ValidationError

from drivers import registry
from drivers.base import AxisLimits, Stage, StageLimits, Vec3
from drivers.base import Bench as Bench
from drivers.bus import Bus
from drivers.config import KNOWN_DRIVERS
from drivers.errors import (
    HomingAlarm,
    LimitAlarm,
    StageAlarm,
    StageError,
    StallAlarm,
    TravelLimitError,
)
from drivers.grbl.session import alarm_kind
from drivers.hardware_bench import open_hardware_bench
from drivers.settings import BusConfig, DeviceSettings, SensorsSettings, StageSettings
from orthod.campaign.plan import Plan
from orthod.campaign.problems import messages
from orthod.campaign.stage_limits import check_stage_limits
from orthod.config import BenchConfig, CampaignConfig

TRAVEL = {"x": (0.0, 50.0), "y": (0.0, 50.0), "z": (0.0, 50.0)}


class BareStage(Stage):
    """Only what every stage must do: connect, move, report its position, stop."""

    def __init__(self) -> None:
        self.travel_mm = dict(TRAVEL)
        self.feed_mm_min = 300.0
        self.at: Vec3 = (0.0, 0.0, 0.0)
        self.stops = 0

    def connect(self) -> None:
        pass

    def move_to(self, target: Vec3) -> None:
        self.check_target(target)
        self.at = target

    def position(self) -> Vec3:
        return self.at

    def stop(self) -> None:
        self.stops += 1
        self.emit_event("stage_stopped", held=True, state="idle")


def test_a_stage_missing_a_required_method_cannot_be_built() -> None:
    class NoStop(Stage):
        def connect(self) -> None: ...
        def move_to(self, target: Vec3) -> None: ...
        def position(self) -> Vec3:
            return (0.0, 0.0, 0.0)

    with pytest.raises(TypeError, match="stop"):
        NoStop()  # type: ignore[abstract]


def test_declared_defaults_of_a_controller_that_lacks_the_capabilities() -> None:
    stage = BareStage()
    assert stage.can_home is False
    with pytest.raises(StageError, match="has no homing cycle"):
        stage.home()
    assert stage.limits() is None
    assert stage.step_mm() is None
    assert stage.controller_name == "stage controller"
    assert stage.position_name == "controller position"
    with pytest.raises(TravelLimitError, match=r"x=60\.0000 mm is outside travel_mm\.x"):
        stage.move_to((60.0, 0.0, 0.0))
    assert stage.at == (0.0, 0.0, 0.0)  # nothing moved


def test_events_go_to_the_sink_and_the_previous_sink_comes_back() -> None:
    stage = BareStage()
    first: list[dict[str, Any]] = []
    second: list[dict[str, Any]] = []
    assert stage.set_event_sink(first.append) is None
    stage.mark_position_lost("an earlier session reset it in motion")
    previous = stage.set_event_sink(second.append)
    assert previous is not None
    stage.stop()
    assert first == [
        {
            "event": "position_lost",
            "device": "stage",
            "reason": "an earlier session reset it in motion",
        }
    ]
    assert second == [{"event": "stage_stopped", "device": "stage", "held": True, "state": "idle"}]
    stage.set_event_sink(previous)
    stage.emit_event("homed")
    assert first[-1] == {"event": "homed", "device": "stage"}


def test_a_failing_sink_changes_nothing_the_stage_does() -> None:
    stage = BareStage()

    def broken(info: dict[str, Any]) -> None:
        raise RuntimeError("disk full")

    stage.set_event_sink(broken)
    stage.stop()
    assert stage.stops == 1


def test_step_mm_defaults_to_the_step_of_the_limits() -> None:
    class Stepped(BareStage):
        def limits(self) -> StageLimits:
            return StageLimits(
                x=AxisLimits(step_mm=0.001),
                y=AxisLimits(step_mm=0.002),
                z=AxisLimits(step_mm=0.004),
            )

    assert Stepped().step_mm() == (0.001, 0.002, 0.004)
    # one axis without a step grid: no grid for the stage
    half = StageLimits(x=AxisLimits(step_mm=0.001), y=AxisLimits(), z=AxisLimits(step_mm=0.001))
    assert half.step_mm is None


def test_alarm_kinds_carry_axis_and_position_loss() -> None:
    stall = StallAlarm("FS", "axis stalled", axis="y", device="stage")
    assert isinstance(stall, StageAlarm) and isinstance(stall, StageError)
    assert (stall.code, stall.axis, stall.position_lost) == ("FS", "y", True)
    assert LimitAlarm(2, "soft limit").position_lost is False
    assert LimitAlarm(1, "hard limit", position_lost=True).position_lost is True
    # GRBL's alarms by meaning
    assert [alarm_kind(c) for c in (1, 2, 3, 9)] == [
        LimitAlarm,
        LimitAlarm,
        StageAlarm,
        HomingAlarm,
    ]


# -- the plan against neutral limits ----------------------------------------------
def _campaign(tolerance: float) -> CampaignConfig:
    return CampaignConfig.model_validate(
        {
            "name": "t",
            "bench": "b.yaml",
            "trajectories": [
                {
                    "name": "x",
                    "direction": "x",
                    "start_mm": [10, 10, 10],
                    "step_mm": 5,
                    "points": 3,
                },
                {
                    "name": "y",
                    "direction": "y",
                    "start_mm": [10, 10, 10],
                    "step_mm": 5,
                    "points": 3,
                },
            ],
            "acquisition": {"position_tolerance_mm": tolerance},
        }
    )


def _plan(campaign: CampaignConfig) -> Plan:
    from orthod.campaign.plan import build_plan

    return build_plan(campaign)


def test_a_controller_without_grbl_words_is_checked_in_neutral_words() -> None:
    bench = BenchConfig.model_validate(
        {"name": "b", "sim": {"stage": {"feed_mm_min": 900, "travel_mm": TRAVEL}}}
    )
    campaign = _campaign(0.0005)
    box = AxisLimits(step_mm=0.001, max_rate_mm_min=600.0, box_mm=(0.0, 40.0))
    limits = StageLimits.uniform(box, source="read from the device")
    found, warned = check_stage_limits(campaign, _plan(campaign), bench, limits)
    problems, warnings = [p.message for p in found], [w.message for w in warned]
    # each names its field as data: the campaign's tolerance, the bench's travel and feed
    assert [p.path for p in found] == [
        ("acquisition", "position_tolerance_mm"),
        ("acquisition", "position_tolerance_mm"),
        ("bench", "sim", "stage", "travel_mm"),
    ]
    assert [w.field for w in warned] == ["bench.sim.stage.feed_mm_min"] * 2
    assert problems == [
        *(
            f"acquisition.position_tolerance_mm 0.0005 mm is finer than one step of axis {a} "
            "(0.001 mm = 1/1000 steps/mm, read from the device): the controller moves in "
            "whole steps; set it to at least 0.001 mm"
            for a in "xy"
        ),
        "stage travel_mm {x: [0, 50], y: [0, 50], z: [0, 50]} leaves the controller's "
        "accepted box {x: [0, 40], y: [0, 40], z: [0, 40]} on x, y, z (its own travel "
        "limits); it refuses every move outside it. Set travel_mm inside the box",
    ]
    assert warnings == [
        f"stage feed_mm_min 900 is above axis {a}'s max rate 600 mm/min: the controller "
        "moves it at 600 mm/min"
        for a in "xy"
    ]
    text = " ".join(problems + warnings)
    assert "GRBL" not in text and "$" not in text


def test_the_simulated_grbl_reports_its_limits_in_grbls_words() -> None:
    bench = BenchConfig.model_validate(
        {
            "name": "b",
            "sim": {
                "stage": {
                    "steps_per_mm": 250,
                    "max_rate_mm_min": 500,
                    "soft_limits": True,
                    "travel_mm": TRAVEL,
                }
            },
        }
    )
    assert bench.sim is not None
    limits = bench.sim.stage.controller_limits()
    assert limits.controller == "GRBL"
    assert limits.x == AxisLimits(
        step_mm=0.004, max_rate_mm_min=500.0, accel_mm_s2=50.0, box_mm=(-50.0, 0.0)
    )
    assert limits.rate_settings == ("$110", "$111", "$112")
    assert limits.source == "sim.stage.steps_per_mm 250"


def test_a_controller_without_a_simulator_is_refused_naming_the_ones_there_are(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from sim_backends.controllers import SIM_CONTROLLERS

    # every controller named has a simulator now: take one away to see the refusal
    missing = "klipper"
    monkeypatch.delitem(SIM_CONTROLLERS, missing)
    with pytest.raises(
        ValidationError, match=rf"{missing}' has no simulator yet \(simulated: .*grbl"
    ):
        BenchConfig.model_validate({"name": "b", "sim": {"stage": {"controller": missing}}})
    with pytest.raises(ValidationError, match="controller"):
        BenchConfig.model_validate({"name": "b", "sim": {"stage": {"controller": "marlin"}}})


# -- the registry -----------------------------------------------------------------
_INTERFACES = {"sensors": "DisplacementSensors", "encoders": "LinearEncoders", "stage": "Stage"}


@pytest.mark.parametrize("driver", sorted(registry.DRIVERS))
def test_every_registered_driver_resolves_to_its_model_and_a_device_opener(driver: str) -> None:
    from drivers import base

    reg = registry.DRIVERS[driver]
    model = registry.settings_model(driver)
    assert model.model_fields["driver"].annotation == Literal[driver]  # type: ignore[valid-type]
    if reg.section == "stage":
        assert issubclass(model, StageSettings)
    if reg.section == "sensors":
        assert issubclass(model, SensorsSettings)
    opener = registry.opener(driver)
    device_class = getattr(opener, "__self__", None)  # a classmethod opener: its class
    if isinstance(device_class, type):
        assert issubclass(device_class, getattr(base, _INTERFACES[reg.section]))
    assert driver in KNOWN_DRIVERS[reg.section]


# -- the transport rule ---------------------------------------------------------------
class UrlStageConfig(StageSettings):
    """A stage on its own transport: a network controller reached by url."""

    driver: Literal["url-stage"]
    url: str
    own_transport: ClassVar[bool] = True

    def endpoint(self) -> str | None:
        return self.url


class UrlStage(BareStage):
    def __init__(self, cfg: UrlStageConfig, bus: Bus | None) -> None:
        super().__init__()
        self.url = cfg.url
        self.bus = bus


class BusStageConfig(StageSettings):
    driver: Literal["bus-stage"]
    bus: str


def test_a_section_names_a_bus_unless_its_driver_has_its_own_transport() -> None:
    cfg = UrlStageConfig.model_validate(
        {"driver": "url-stage", "url": "http://127.0.0.1:7125", "travel_mm": TRAVEL}
    )
    assert cfg.bus is None and cfg.endpoint() == "http://127.0.0.1:7125"
    with pytest.raises(ValidationError, match=r"bus\n +Field required"):
        BusStageConfig.model_validate({"driver": "bus-stage", "travel_mm": TRAVEL})

    class Plain(DeviceSettings):
        driver: Literal["plain"]

    with pytest.raises(ValidationError, match="bus: required"):
        Plain.model_validate({"driver": "plain"})


class _Sections:
    """A bench as open_hardware_bench needs it (drivers.config.HardwareBenchSettings)."""

    def __init__(self, stage: StageSettings) -> None:
        self.name = "net"
        self.buses: dict[str, BusConfig] = {}
        self.sensors = None
        self.encoders = None
        self.stage = stage
        self.wire_log = None


def test_a_stage_with_its_own_transport_opens_without_a_bus(monkeypatch) -> None:
    monkeypatch.setitem(
        registry.DRIVERS,
        "url-stage",
        registry.Registration("stage", f"{__name__}:UrlStageConfig", f"{__name__}:UrlStage"),
    )
    cfg = UrlStageConfig.model_validate(
        {"driver": "url-stage", "url": "http://127.0.0.1:7125", "travel_mm": TRAVEL}
    )
    with open_hardware_bench(_Sections(cfg)) as bench:
        assert isinstance(bench.stage, UrlStage)
        assert (bench.stage.url, bench.stage.bus) == ("http://127.0.0.1:7125", None)


def test_a_misregistered_driver_is_named(monkeypatch) -> None:
    monkeypatch.setitem(
        registry.DRIVERS,
        "url-stage",
        registry.Registration("stage", f"{__name__}:UrlStageConfig", f"{__name__}:_not_a_stage"),
    )
    cfg = UrlStageConfig.model_validate(
        {"driver": "url-stage", "url": "http://127.0.0.1:7125", "travel_mm": TRAVEL}
    )
    with pytest.raises(TypeError, match="driver 'url-stage' opened a dict, not a stage"):
        open_hardware_bench(_Sections(cfg))


def _not_a_stage(cfg: object, bus: object) -> dict[str, str]:
    return {}


def test_a_device_on_its_own_transport_is_locked_by_its_endpoint() -> None:
    from types import SimpleNamespace

    from orthod.locks import bench_keys

    stage = UrlStageConfig.model_validate(
        {"driver": "url-stage", "url": "HTTP://127.0.0.1:7125", "travel_mm": TRAVEL}
    )
    cfg = SimpleNamespace(
        sim=None,
        buses={"rs485": BusConfig(port="socket://127.0.0.1:5020")},
        sensors=None,
        encoders=None,
        stage=stage,
    )
    assert bench_keys(cfg, None, None) == [  # type: ignore[arg-type]
        "socket://127.0.0.1:5020",
        "http://127.0.0.1:7125",
    ]


def test_grbl_declares_what_it_has() -> None:
    from drivers.grbl.stage import GrblStage

    assert (GrblStage.controller_name, GrblStage.position_name) == ("GRBL", "GRBL MPos")
    assert GrblStage.can_home is True


def test_simbench_refuses_a_controller_without_a_wire_simulator(
    tmp_path, capsys, monkeypatch
) -> None:
    from orthod.cli.main import main
    from sim_backends.wire import bench as wire_bench

    monkeypatch.delitem(wire_bench.WIRE_CONTROLLERS, "grbl")
    bench = tmp_path / "sim.yaml"
    bench.write_text("name: s\nsim: {stage: {controller: grbl}}\n")
    code = main(["simbench", str(bench), "--write-bench", str(tmp_path / "w.yaml")])
    err = capsys.readouterr().err
    assert code == 2
    assert "sim.stage.controller 'grbl' has no wire simulator yet" in err
    assert not (tmp_path / "w.yaml").exists()


# -- a travel left to the controller ---------------------------------------------------
class BoxStageConfig(StageSettings):
    """A stage whose controller states the box it accepts moves in."""

    driver: Literal["box-stage"]
    bus: str
    travel_from_controller: ClassVar[bool] = True


def test_travel_may_be_left_out_only_where_the_controller_states_its_box() -> None:
    cfg = BoxStageConfig.model_validate({"driver": "box-stage", "bus": "m"})
    assert cfg.travel_mm is None
    with pytest.raises(ValidationError, match="travel_mm: required"):
        BusStageConfig.model_validate({"driver": "bus-stage", "bus": "m"})
    with pytest.raises(ValidationError, match="lower limit must be below upper"):
        BoxStageConfig.model_validate(
            {"driver": "box-stage", "bus": "m", "travel_mm": {**TRAVEL, "x": (5.0, 1.0)}}
        )


class _TravelLeftToController:
    """The two things check_stage_limits reads of a bench whose travel_mm is left out."""

    travel_mm = None
    feed_mm_min = 300.0
    sim = None


def test_a_travel_left_to_the_controller_checks_every_point_against_its_box() -> None:
    campaign = _campaign(0.001)
    plan = _plan(campaign)
    bench: Any = _TravelLeftToController()
    inside = StageLimits.uniform(AxisLimits(box_mm=(0.0, 50.0)), controller="the device")
    assert check_stage_limits(campaign, plan, bench, inside) == ([], [])
    tight = StageLimits.uniform(AxisLimits(box_mm=(0.0, 15.0)), controller="the device")
    found, _ = check_stage_limits(campaign, plan, bench, tight)
    # point 2 of each line is outside: the line's own field (its step × points), not its start
    assert [p.field for p in found] == ["trajectories[0]", "trajectories[1]"]
    assert [p.message for p in found] == [
        "trajectory 'x' point 2 (20.0000, 10.0000, 10.0000): x=20.0000 mm outside "
        "travel_mm.x [0, 15]",
        "trajectory 'y' point 2 (10.0000, 20.0000, 10.0000): y=20.0000 mm outside "
        "travel_mm.y [0, 15]",
    ]
    no_box = StageLimits.uniform(AxisLimits(step_mm=0.001), controller="the device")
    assert messages(check_stage_limits(campaign, plan, bench, no_box)[0]) == [
        "stage travel_mm: not given, and the device states no box it accepts moves in on "
        "x, y, z; give travel_mm in the bench file"
    ]
    assert messages(check_stage_limits(campaign, plan, bench, None)[0]) == [
        "stage travel_mm: not given, and the controller states no box it accepts moves "
        "in; give travel_mm in the bench file"
    ]
