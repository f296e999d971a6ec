"""Byte-exact tests of the Zaber ASCII stage driver (request bytes → reply bytes).

Each test plays a conversation as Zaber's ASCII protocol manual describes it
through the scripted line of :mod:`fake_transport` (tests/): every byte the
driver writes must be the next one expected, every reply byte must be read,
and nothing may be discarded unread. Time is virtual (the clock advances on
every look), so waits on a silent line end without sleeping.
"""

from __future__ import annotations

import threading

import pytest
from fake_transport import FakeTransport

from drivers.bus import Bus
from drivers.errors import (
    DeviceTimeout,
    DriverAlarm,
    FrameError,
    MoveStopped,
    NotReferencedAlarm,
    ProtocolError,
    StageError,
    StallAlarm,
    TravelLimitError,
)
from drivers.zaber import (
    ZaberAxisSettings,
    accel_data,
    encode_command,
    lrc,
    parse_line,
    parse_warnings,
    speed_data,
)
from drivers.zaber.session import ZaberRejected
from drivers.zaber.stage import ZaberAxis, ZaberLimitError, ZaberStage

STEP = 0.001  # mm per microstep in these tests (1 µm)
CHAIN = {a: ZaberAxis(device=i + 1, axis=1, microstep_mm=STEP) for i, a in enumerate("xyz")}
CONTROLLER = {a: ZaberAxis(device=1, axis=i + 1, microstep_mm=STEP) for i, a in enumerate("xyz")}
# per axis: limit.min, limit.max (0..50 mm), maxspeed (10 mm/s), accel (100 mm/s²), resolution
SETTINGS = {
    "limit.min": "0",
    "limit.max": "50000",
    "maxspeed": str(speed_data(10.0, STEP)),
    "accel": str(accel_data(100.0, STEP)),
    "resolution": "64",
}


class TickingClock:
    """Virtual time: sleep advances it, and so does every look."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        self.t += 0.001
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)


class Script:
    """Builds the conversation: each ``ask`` is one command with the next message id."""

    def __init__(self, axes: dict[str, ZaberAxis] = CHAIN, *, checksums: bool = False) -> None:
        self.axes = axes
        self.checksums = checksums
        self.steps: list[tuple[bytes, bytes | None]] = []
        self.next_id = 1

    def _id(self) -> int:
        mid = self.next_id
        self.next_id = 0 if mid >= 99 else mid + 1
        return mid

    def ask(
        self,
        axis: str,
        command: str,
        data: str = "0",
        *,
        status: str = "IDLE",
        warning: str = "--",
        flag: str = "OK",
        reply: bytes | None = None,
    ) -> Script:
        ax = self.axes[axis]
        mid = self._id()
        req = encode_command(ax.device, ax.axis, command, message_id=mid, checksum=self.checksums)
        if reply is None:
            reply = (
                f"@{ax.device:02d} {ax.axis} {mid} {flag} {status} {warning} {data}\r\n".encode()
            )
        self.steps.append((req, reply))
        return self

    def silent(self, axis: str, command: str) -> Script:
        """A command the device never answers (the read times out)."""
        ax = self.axes[axis]
        self.steps.append((encode_command(ax.device, ax.axis, command, message_id=self._id()), b""))
        return self

    def settings(self, **override: dict[str, str]) -> Script:
        for a in "xyz":
            for key, value in SETTINGS.items():
                self.ask(a, f"get {key}", override.get(a, {}).get(key, value))
        return self

    def connected(self, pos: tuple[int, int, int] = (0, 0, 0)) -> Script:
        """Settings, then connect's look at each axis: its pos and (no) warnings."""
        self.settings()
        for a, p in zip("xyz", pos, strict=True):
            self.ask(a, "get pos", str(p)).ask(a, "warnings", "00")
        return self


def stage_of(script: Script, *, retries: int = 0, **kw) -> tuple[ZaberStage, FakeTransport]:
    fake = FakeTransport(script.steps)
    bus = Bus(
        "zaber", "socket://fake", baudrate=115200, transport=fake, timeout_s=0.5, retries=retries
    )
    kw.setdefault("poll_interval_s", 0.05)
    stage = ZaberStage(
        bus, axes=script.axes, clock=TickingClock(), checksums=script.checksums, **kw
    )
    return stage, fake


# -- lines ------------------------------------------------------------------------------
def test_commands_carry_device_axis_id_and_an_optional_lrc() -> None:
    assert encode_command(1, 0, "get pos") == b"/1 0 get pos\n"
    assert encode_command(2, 1, "move abs 1000", message_id=7) == b"/2 1 7 move abs 1000\n"
    framed = encode_command(1, 1, "get pos", message_id=3, checksum=True)
    body, cc = framed[1:-1].split(b":")
    assert (sum(body) + int(cc, 16)) % 256 == 0  # the manual's rule: bytes + LRC ≡ 0
    assert cc == f"{lrc(b'1 1 3 get pos'):02X}".encode()


def test_a_reply_is_one_typed_record_parsed_once() -> None:
    line = parse_line(b"@02 1 17 OK BUSY FS 12345\r\n")
    assert (line.kind, line.device, line.axis, line.message_id) == ("reply", 2, 1, 17)
    assert (line.flag, line.status, line.warning, line.integer()) == ("OK", "BUSY", "FS", 12345)
    assert line.busy and not line.rejected
    no_id = parse_line("@01 0 OK IDLE -- 100 200 300")
    assert no_id.message_id is None and no_id.values == ["100", "200", "300"]
    rj = parse_line("@01 1 4 RJ IDLE WR BADDATA")
    assert rj.rejected and rj.data == "BADDATA" and rj.warning == "WR"
    alert = parse_line("!01 1 IDLE --")
    assert (alert.kind, alert.status, alert.warning) == ("alert", "IDLE", "--")
    info = parse_line("#01 0 5 Zaber firmware: 7.38")
    assert (info.kind, info.message_id, info.data) == ("info", 5, "Zaber firmware: 7.38")


def test_reply_checksums_are_verified_and_malformed_lines_refused() -> None:
    body = b"01 1 2 OK IDLE -- 42"
    good = b"@" + body + b":" + f"{lrc(body):02X}".encode()
    assert parse_line(good).integer() == 42
    bad = b"@" + body + b":" + f"{(lrc(body) + 1) % 256:02X}".encode()
    with pytest.raises(FrameError, match="bad checksum"):
        parse_line(bad)
    # a malformed line on a serial link is a garbled reply: FrameError, asked again
    for text in ("@01 x OK IDLE -- 0", "@01 1 OK", "%01 1 OK IDLE -- 0", "@01 1 3 MAYBE IDLE -- 0"):
        with pytest.raises(FrameError) as exc:
            parse_line(text)
        assert exc.value.transient
    assert parse_warnings(parse_line("@01 1 OK IDLE FS 02 FS WR")) == ["FS", "WR"]
    with pytest.raises(ProtocolError, match="counts 3"):
        parse_warnings(parse_line("@01 1 OK IDLE FS 03 FS WR"))


def test_units_follow_the_manual_maxspeed_over_1_6384_and_accel_times_10000_over_1_6384() -> None:
    s = ZaberAxisSettings(STEP, 0, 50000, maxspeed=16384, accel=1, resolution=64)
    assert s.speed_mm_s == pytest.approx(10000 * STEP)  # 16384 / 1.6384 µsteps/s
    assert s.accel_mm_s2 == pytest.approx(10000 / 1.6384 * STEP)
    assert s.limits_mm == (0.0, 50.0)
    assert s.to_microsteps(21.3506) == 21351 and s.to_microsteps(-0.0004) == 0
    assert s.to_microsteps(0.0005) == 1  # halves away from zero
    assert speed_data(10.0, STEP) == 16384 and accel_data(100.0, STEP) == 16


# -- reading -------------------------------------------------------------------------------
def test_position_is_one_get_pos_per_axis_in_microsteps_times_the_step() -> None:
    script = (
        Script()
        .ask("x", "get pos", "12345")
        .ask("y", "get pos", "-20")
        .ask("z", "get pos", "50000")
    )
    stage, fake = stage_of(script)
    assert stage.position() == pytest.approx((12.345, -0.020, 50.0))
    fake.assert_done()


def test_axes_of_one_controller_are_addressed_by_axis_number() -> None:
    script = (
        Script(CONTROLLER)
        .ask("x", "get pos", "1")
        .ask("y", "get pos", "2")
        .ask("z", "get pos", "3")
    )
    stage, fake = stage_of(script)
    assert stage.position() == pytest.approx((0.001, 0.002, 0.003))
    assert fake.written.startswith(b"/1 1 1 get pos\n/1 2 2 get pos\n/1 3 3 get pos\n")
    fake.assert_done()


def test_a_late_reply_is_skipped_by_its_id_and_alerts_pass_by() -> None:
    # the reply to x's get pos comes after an alert and a stale reply with another id
    stale = b"!02 1 IDLE --\r\n@01 1 98 OK IDLE -- 7\r\n@01 1 1 OK IDLE -- 5\r\n"
    script = (
        Script().ask("x", "get pos", reply=stale).ask("y", "get pos", "0").ask("z", "get pos", "0")
    )
    stage, fake = stage_of(script)
    assert stage.position()[0] == pytest.approx(0.005)
    assert [line.message_id for line in stage.skipped] == [98]
    assert stage.alerts[0].device == 2
    fake.assert_done()


def _checked(text: str) -> bytes:
    body = text.encode()
    return b"@" + body + b":" + f"{lrc(body):02X}".encode() + b"\r\n"


def test_a_bad_checksum_is_retried_and_a_silent_device_times_out_naming_it() -> None:
    x = encode_command(1, 1, "get pos", message_id=1, checksum=True)
    y = encode_command(2, 1, "get pos", message_id=2, checksum=True)
    z = encode_command(3, 1, "get pos", message_id=3, checksum=True)
    steps: list[tuple[bytes, bytes | None]] = [
        (x, b"@01 1 1 OK IDLE -- 5:00\r\n"),  # corrupt: retried
        (x, _checked("01 1 1 OK IDLE -- 5")),
        (y, _checked("02 1 2 OK IDLE -- 0")),
        (z, b""),  # silent, and silent again on the retry
        (z, b""),
    ]
    script = Script(checksums=True)
    script.steps = steps
    events: list[dict] = []
    stage, fake = stage_of(script, retries=1)
    stage.bus.on_retry = events.append
    with pytest.raises(DeviceTimeout, match=r"no reply within 0.5 s .after 2 attempts.") as exc:
        stage.position()
    assert "'/3 1 3 get pos:" in str(exc.value) and "device 'stage'" in str(exc.value)
    assert [e["error"] for e in events] == ["FrameError", "DeviceTimeout"]
    fake.assert_done()


def test_a_rejection_is_a_typed_error_with_its_reason() -> None:
    script = Script().ask("x", "get pos", "BADAXIS", flag="RJ")
    stage, fake = stage_of(script)
    with pytest.raises(ZaberRejected, match=r"RJ BADAXIS .the axis number does not exist") as exc:
        stage.position()
    assert exc.value.rejection == "BADAXIS" and not exc.value.transient
    fake.assert_done()


# -- moving -------------------------------------------------------------------------------
def test_an_off_grid_target_goes_to_the_nearest_microsteps_and_waits_for_idle() -> None:
    script = Script().connected()
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("x", "move abs 10000").ask("y", "move abs 20001").ask("z", "move abs 3")
    script.ask("x", "get pos", "5000", status="BUSY").ask("y", "get pos", "9000", status="BUSY")
    script.ask("z", "get pos", "3")
    script.ask("x", "get pos", "10000").ask("y", "get pos", "20001")
    stage, fake = stage_of(script)
    stage.move_to((10.0, 20.0006, 0.0031))
    fake.assert_done()
    assert stage.travel_mm == {"x": (0.0, 50.0), "y": (0.0, 50.0), "z": (0.0, 50.0)}


def test_a_target_past_limit_max_is_refused_before_any_move_is_sent() -> None:
    stage, fake = stage_of(Script().settings())
    with pytest.raises(
        ZaberLimitError, match=r"y=50.1 mm is beyond limit.max of axis y \(device 2 axis 1\)"
    ) as exc:
        stage.move_to((1.0, 50.1, 1.0))
    assert isinstance(exc.value, TravelLimitError) and exc.value.axis == "y"
    assert exc.value.which == "limit.max"
    assert b"move" not in bytes(fake.written)
    fake.assert_done()


def test_travel_mm_inside_the_limits_is_the_box_and_one_outside_them_is_refused() -> None:
    stage, fake = stage_of(
        Script().settings(), travel_mm={"x": (0, 10), "y": (0, 10), "z": (0, 10)}
    )
    with pytest.raises(TravelLimitError, match=r"outside travel_mm.x \[0, 10\]"):
        stage.move_to((10.5, 1.0, 1.0))
    fake.assert_done()
    wide, fake = stage_of(Script().settings(), travel_mm={"x": (0, 60), "y": (0, 10), "z": (0, 10)})
    with pytest.raises(StageError, match=r"travel_mm.x \[0, 60\] leaves axis x .* limits"):
        wide.move_to((1.0, 1.0, 1.0))
    fake.assert_done()


def test_a_stall_mid_move_ends_the_wait_at_once_naming_the_axis_and_stops_the_others() -> None:
    script = Script().connected()
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("x", "move abs 30000").ask("y", "move abs 30000").ask("z", "move abs 30000")
    script.ask("x", "get pos", "4000", status="BUSY").ask("y", "get pos", "4000", status="BUSY")
    script.ask("z", "get pos", "4000", status="BUSY")
    script.ask("x", "get pos", "8000", status="BUSY")
    script.ask("y", "get pos", "7512", warning="FS")  # y stalled and stopped
    # the stop procedure: stop every axis, wait for idle
    for a in "xyz":
        script.ask(a, "stop", warning="NI" if a != "y" else "FS")
    script.ask("x", "get pos", "8100", warning="NI").ask("y", "get pos", "7512", warning="FS")
    script.ask("z", "get pos", "8050", warning="NI")
    events: list[dict] = []
    stage, fake = stage_of(script, on_event=events.append)
    with pytest.raises(
        StallAlarm, match=r"axis y \(device 2 axis 1\): FS \(stalled and stopped\) at 7.512000 mm"
    ) as exc:
        stage.move_to((30.0, 30.0, 30.0))
    assert exc.value.axis == "y" and exc.value.code == "FS" and exc.value.exit_code == 1
    fake.assert_done()
    assert b"estop" not in bytes(fake.written)
    kinds = [e["event"] for e in events]
    assert kinds == ["position_lost", "stage_stopped"]
    assert events[1]["positions_mm"] == pytest.approx({"x": 8.1, "y": 7.512, "z": 8.05})


def test_the_next_connect_clears_the_latched_fault_says_so_and_homes() -> None:
    script = Script().connected()
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("x", "move abs 1000")
    script.ask("x", "get pos", "500", warning="FS")
    for a in "xyz":
        script.ask(a, "stop")
    for a in "xyz":
        script.ask(a, "get pos", "500" if a == "x" else "0")
    # move again: connect looks at every axis, clears x's FS, then the move
    script.ask("x", "get pos", "500", warning="FS").ask("x", "warnings", "01 FS", warning="FS")
    script.ask("x", "warnings clear", "01 FS", warning="FS")
    for a in "yz":
        script.ask(a, "get pos", "0").ask(a, "warnings", "00")
    # the stall lost the position: connect homes every axis before the move
    for a in "xyz":
        script.ask(a, "home", status="BUSY")
    for a in "xyz":
        script.ask(a, "get pos", "0")
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("x", "move abs 1000")
    script.ask("x", "get pos", "1000").ask("y", "get pos", "0").ask("z", "get pos", "0")
    events: list[dict] = []
    stage, fake = stage_of(script, on_event=events.append)
    with pytest.raises(StallAlarm):
        stage.move_to((1.0, 0.0, 0.0))
    stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()
    assert [e["event"] for e in events] == [
        "position_lost",
        "stage_stopped",
        "stage_recovered",
        "stage_recovery",
        "homed",
    ]
    recovered = [e for e in events if e["event"] == "stage_recovered"]
    assert recovered[0]["cleared"] == {"x": ["FS"]} and recovered[0]["position_lost"]
    assert "FS (stalled and stopped)" in recovered[0]["message"]


def test_no_reference_position_is_refused_naming_the_axis_unless_home_on_start() -> None:
    script = Script().settings()
    script.ask("x", "get pos", "0", warning="WR").ask("x", "warnings", "01 WR", warning="WR")
    for a in "yz":
        script.ask(a, "get pos", "0").ask(a, "warnings", "00")
    stage, fake = stage_of(script)
    with pytest.raises(
        NotReferencedAlarm, match=r"axis x \(device 1 axis 1\) has no reference"
    ) as e:
        stage.connect()
    assert e.value.axis == "x" and e.value.code == "WR"
    fake.assert_done()

    script = Script().settings()
    script.ask("x", "get pos", "0", warning="WR").ask("x", "warnings", "01 WR", warning="WR")
    for a in "yz":
        script.ask(a, "get pos", "0").ask(a, "warnings", "00")
    for a in "xyz":
        script.ask(a, "home", status="BUSY")
    for a in "xyz":
        script.ask(a, "get pos", "0")
    events: list[dict] = []
    stage, fake = stage_of(script, home_on_start=True, on_event=events.append)
    stage.connect()
    fake.assert_done()
    assert [e["event"] for e in events] == ["homed"]


def test_a_driver_that_is_off_is_refused_and_never_enabled_behind_the_operator() -> None:
    script = Script().settings()
    script.ask("x", "get pos", "0", warning="FD").ask("x", "warnings", "01 FD", warning="FD")
    stage, fake = stage_of(script)
    with pytest.raises(DriverAlarm, match=r"axis x .*FD \(driver disabled\): enable the driver"):
        stage.connect()
    fake.assert_done()
    assert b"driver enable" not in bytes(fake.written)


def test_an_axis_moving_for_someone_else_is_refused_with_nothing_sent() -> None:
    script = Script().settings().ask("x", "get pos", "100", status="BUSY")
    stage, fake = stage_of(script)
    with pytest.raises(StageError, match=r"is moving .BUSY.: another program"):
        stage.connect()
    assert b"move" not in bytes(fake.written) and b"stop" not in bytes(fake.written)
    fake.assert_done()


def test_a_rejected_move_is_a_typed_error_naming_its_reason() -> None:
    script = Script().connected()
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("x", "move abs 1000", "PARKED", flag="RJ")
    stage, fake = stage_of(script)
    with pytest.raises(ZaberRejected, match=r"RJ PARKED \(the axis is parked"):
        stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()


# -- stopping -------------------------------------------------------------------------------
def test_stop_is_stop_on_every_axis_and_keeps_the_position() -> None:
    script = Script().connected()
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("x", "move abs 40000")
    script.ask("x", "get pos", "1000", status="BUSY").ask("y", "get pos", "0").ask(
        "z", "get pos", "0"
    )
    for a in "xyz":
        script.ask(a, "stop", status="BUSY" if a == "x" else "IDLE")
    script.ask("x", "get pos", "1400", status="BUSY", warning="NI")
    script.ask("y", "get pos", "0").ask("z", "get pos", "0")
    script.ask("x", "get pos", "1500", warning="NI")
    events: list[dict] = []
    stage, fake = stage_of(script, on_event=events.append)
    original = stage.clock.sleep
    calls = {"n": 0}

    def sleep_and_stop(seconds: float) -> None:  # the stop arrives during the first wait
        calls["n"] += 1
        if calls["n"] == 1:
            stage._stop.set()
        original(seconds)

    stage.clock.sleep = sleep_and_stop  # type: ignore[method-assign]
    with pytest.raises(MoveStopped, match=r"stopped .'stop': decelerated, position kept"):
        stage.move_to((40.0, 0.0, 0.0))
    fake.assert_done()
    assert b"estop" not in bytes(fake.written)
    assert events[-1] == {
        "event": "stage_stopped",
        "device": "stage",
        "held": True,
        "state": "IDLE",
        "positions_mm": pytest.approx({"x": 1.5, "y": 0.0, "z": 0.0}),
        "estop": [],
    }


def test_estop_only_when_an_axis_is_still_busy_after_the_deceleration_bound() -> None:
    script = Script().connected()
    for a in "xyz":
        script.ask(a, "get pos", "0")
    script.ask("z", "move abs 40000")
    script.ask("x", "get pos", "0").ask("y", "get pos", "0").ask(
        "z", "get pos", "100", status="BUSY"
    )
    for a in "xyz":
        script.ask(a, "stop")
    script.ask("x", "get pos", "0").ask("y", "get pos", "0")
    # the deceleration bound: 10 mm/s at ~98 mm/s² ≈ 0.1 s, + 1 s; polls every 0.05 s
    for _ in range(22):
        script.ask("z", "get pos", "200", status="BUSY")
    script.ask("z", "estop")
    events: list[dict] = []
    stage, fake = stage_of(script, on_event=events.append)
    original = stage.clock.sleep

    def sleep_and_stop(seconds: float) -> None:
        stage._stop.set()
        original(seconds)

    stage.clock.sleep = sleep_and_stop  # type: ignore[method-assign]
    with pytest.raises(StageError, match="stopped"):
        stage.move_to((0.0, 0.0, 40.0))
    fake.assert_done()
    written = bytes(fake.written)
    assert written.count(b"estop") == 1 and written.index(b" stop\n") < written.index(b"estop")
    assert [e["event"] for e in events] == ["position_lost", "stage_stopped"]
    assert events[-1]["estop"] == ["z"]


def test_stop_from_another_thread_goes_out_at_once_and_the_mover_finishes_it() -> None:
    script = Script().settings()
    for a in "xyz":  # the stops go out at once; their replies are the mover's to skip
        script.silent(a, "stop")
    stage, fake = stage_of(script)
    stage._attach()
    stage._begin_motion()  # a move in progress in "another" thread
    stage._mover = -1
    done = threading.Event()

    def finish() -> None:
        stage._end_motion()
        done.set()

    threading.Timer(0.05, finish).start()
    stage.stop()
    assert done.is_set()
    assert bytes(fake.written).endswith(b"/1 1 16 stop\n/2 1 17 stop\n/3 1 18 stop\n")
    assert stage._stop.is_set()
    fake.assert_done()


def test_stop_of_a_stage_never_connected_sends_nothing() -> None:
    stage, fake = stage_of(Script())
    stage.stop()
    assert fake.written == b""
