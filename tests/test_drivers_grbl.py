"""Byte-exact tests of the GRBL 1.1 stage driver (request bytes → reply bytes)."""

from __future__ import annotations

import pytest

from drivers.bus import Bus
from drivers.errors import DeviceTimeout, StageAlarm, StageError, TravelLimitError
from drivers.grbl import GrblStage, classify_line, move_timeout_s, parse_status
from drivers.testing import FakeTransport

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
LOCKED = b"[MSG:'$H'|'$X' to unlock]\r\n"
TRAVEL = {"x": (0.0, 50.0), "y": (0.0, 50.0), "z": (0.0, 50.0)}


class TickingClock:
    """Virtual time: sleep advances it, and so does every look (so waits on a silent fake end)."""

    def __init__(self) -> None:
        self.t = 0.0
        self.slept = 0.0

    def now(self) -> float:
        self.t += 0.001
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds
        self.slept += seconds


def status(state: str, x: float, y: float, z: float, extra: str = "|FS:0,0") -> bytes:
    return f"<{state}|MPos:{x:.3f},{y:.3f},{z:.3f}{extra}>\r\n".encode()


def stage_with(steps, **kw) -> tuple[GrblStage, FakeTransport, TickingClock]:
    fake = FakeTransport(steps)
    bus = Bus("motion", "socket://fake", baudrate=115200, transport=fake, timeout_s=1.0, retries=0)
    clock = TickingClock()
    kw.setdefault("poll_interval_s", 0.1)
    stage = GrblStage(bus, travel_mm=TRAVEL, feed_mm_min=600, clock=clock, **kw)
    return stage, fake, clock


def test_classify_every_line_by_first_character() -> None:
    kinds = {
        "ok": ("ok", None),
        "error:22": ("error", 22),
        "ALARM:1": ("alarm", 1),
        "<Idle|MPos:0.000,0.000,0.000|FS:0,0>": ("status", None),
        "[MSG:'$H'|'$X' to unlock]": ("message", None),
        "[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]": ("message", None),
        "Grbl 1.1h ['$' for help]": ("banner", None),
        "$110=500.000": ("setting", None),
        "okay": ("other", None),
    }
    for text, (kind, code) in kinds.items():
        line = classify_line(text)
        assert (line.kind, line.code) == (kind, code), text


def test_parse_status_fields_and_substate() -> None:
    st = parse_status("<Hold:1|MPos:1.500,-2.250,30.000|Bf:15,128|FS:120,0|WCO:1.000,2.000,3.000>")
    assert st.state == "Hold" and st.substate == 1
    assert st.mpos == (1.5, -2.25, 30.0)
    assert st.wco == (1.0, 2.0, 3.0)
    assert st.fields["FS"] == "120,0"


def test_move_timeout_follows_length_and_feed() -> None:
    # 30 mm at 600 mm/min = 3 s → 3 × 1.5 + 5 = 9.5 s
    assert move_timeout_s((0, 0, 0), (30, 0, 0), 600) == pytest.approx(9.5)
    assert move_timeout_s((0, 0, 0), (3, 4, 0), 60) == pytest.approx(5 / 1 * 1.5 + 5)


def test_position_waits_for_banner_and_never_unlocks() -> None:
    stage, fake, _ = stage_with([(b"", BANNER + LOCKED), (b"?", status("Alarm", 0, 0, 0))])
    assert stage.position() == (0.0, 0.0, 0.0)
    fake.assert_done()  # no $X, no G-code: reading only
    assert b"$X" not in fake.written


def test_connect_unlocks_when_locked_then_absolute_mm_mode() -> None:
    stage, fake, _ = stage_with(
        [
            (b"", BANNER + LOCKED),
            (b"?", status("Alarm", 0, 0, 0)),
            (b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        ]
    )
    stage.connect()
    fake.assert_done()
    assert "[MSG:Caution: Unlocked]" in stage.messages


def test_connect_homes_when_configured() -> None:
    stage, fake, _ = stage_with(
        [
            (b"", BANNER + LOCKED),
            (b"?", status("Alarm", 0, 0, 0)),
            (b"$H\n", b"ok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        ],
        home_on_start=True,
    )
    stage.connect()
    fake.assert_done()


def test_no_banner_sends_one_soft_reset_then_proceeds() -> None:
    stage, fake, _ = stage_with(
        [(b"\x18", BANNER), (b"?", status("Idle", 1, 2, 3)), (b"G90 G21\n", b"ok\r\n")],
        banner_timeout_s=0.05,
    )
    stage.connect()
    fake.assert_done()
    assert fake.written.startswith(b"\x18?")


def test_no_banner_at_all_fails_naming_the_port() -> None:
    stage, fake, _ = stage_with([(b"\x18", b"")], banner_timeout_s=0.05)
    with pytest.raises(DeviceTimeout, match=r"no GRBL banner on socket://fake"):
        stage.position()
    fake.assert_done()


def connected(extra_steps) -> tuple[GrblStage, FakeTransport, TickingClock]:
    return stage_with(
        [(b"", BANNER), (b"?", status("Idle", 0, 0, 0)), (b"G90 G21\n", b"ok\r\n"), *extra_steps]
    )


def test_move_sends_absolute_machine_move_and_polls_until_idle_at_target() -> None:
    stage, fake, clock = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X10.0000 Y5.5000 Z0.2500 F600\n", b"ok\r\n"),
            (b"?", status("Run", 2.0, 1.1, 0.05)),
            (b"?", status("Run", 8.0, 4.4, 0.2)),
            (b"?", status("Idle", 10.0, 5.5, 0.25)),
        ]
    )
    stage.move_to((10.0, 5.5, 0.25))
    fake.assert_done()
    assert clock.slept == pytest.approx(0.2)  # two polls of 0.1 s before Idle


def test_idle_at_target_via_wpos_plus_wco() -> None:
    stage, fake, _ = connected(
        [
            (b"?", b"<Idle|WPos:0.000,0.000,0.000|FS:0,0|WCO:5.000,5.000,0.000>\r\n"),
            (b"G53 G1 X6.0000 Y5.0000 Z1.0000 F600\n", b"ok\r\n"),
            (b"?", b"<Idle|WPos:1.000,0.000,1.000|FS:0,0>\r\n"),
        ]
    )
    stage.move_to((6.0, 5.0, 1.0))
    fake.assert_done()


def test_idle_short_of_target_after_grace_is_an_error() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X1.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Idle", 0.5, 0, 0)),
            (b"?", status("Idle", 0.5, 0, 0)),
            (b"?", status("Idle", 0.5, 0, 0)),
        ]
    )
    with pytest.raises(StageError, match=r"idle at \(0\.5000, 0\.0000, 0\.0000\)"):
        stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()


def test_within_one_micron_is_at_target() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X1.0004 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Idle", 1.001, 0, 0)),  # 0.0006 mm off: at target
        ]
    )
    stage.move_to((1.0004, 0.0, 0.0))
    fake.assert_done()


def test_error_n_is_a_stage_error_with_its_message() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X1.0000 Y1.0000 Z1.0000 F600\n", b"error:22\r\n"),
        ]
    )
    with pytest.raises(StageError, match=r"error:22: feed rate has not yet been set") as exc:
        stage.move_to((1.0, 1.0, 1.0))
    fake.assert_done()
    assert "G53 G1 X1.0000" in str(exc.value) and "'stage'" in str(exc.value)


def test_alarm_mid_move_raises_and_latches() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Run", 10, 0, 0)),
            (b"?", b"ALARM:1\r\n" + status("Alarm", 12.345, 0, 0)),
        ]
    )
    with pytest.raises(StageAlarm, match=r"ALARM:1 .*hard limit triggered") as exc:
        stage.move_to((40.0, 0.0, 0.0))
    assert exc.value.code == 1
    fake.assert_done()
    # the next move refuses without sending anything: an alarm is not unlocked silently
    with pytest.raises(StageAlarm):
        stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()


def test_target_outside_travel_sends_nothing() -> None:
    stage, fake, _ = stage_with([(b"", BANNER)])
    with pytest.raises(
        TravelLimitError, match=r"y=50\.5000 mm is outside travel_mm\.y \[0, 50\]"
    ) as exc:
        stage.move_to((1.0, 50.5, 0.0))
    assert fake.written == b""
    assert (exc.value.axis, exc.value.limits) == ("y", (0.0, 50.0))
    assert exc.value.value == pytest.approx(50.5)


def test_move_that_never_ends_times_out_by_its_length_not_the_bus() -> None:
    # 6 mm at 600 mm/min: 0.6 s × 1.5 + 5 s = 5.9 s of polling at 0.1 s
    polls = [(b"?", status("Run", 1, 0, 0))] * 60
    stage, _fake, clock = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X6.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            *polls,
        ]
    )
    with pytest.raises(DeviceTimeout, match=r"within 5\.9 s"):
        stage.move_to((6.0, 0.0, 0.0))
    assert 5.9 <= clock.t <= 6.2


def test_no_ok_within_bus_timeout() -> None:
    stage, fake, _ = connected(
        [(b"?", status("Idle", 0, 0, 0)), (b"G53 G1 X1.0000 Y0.0000 Z0.0000 F600\n", b"")]
    )
    with pytest.raises(DeviceTimeout, match=r"no 'ok' within 1 s"):
        stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()


def test_stop_is_feed_hold_then_soft_reset() -> None:
    stage, fake, _ = stage_with([(b"", BANNER), (b"!", b""), (b"\x18", BANNER)])
    stage.stop()  # needs no connect and no lock: real-time bytes go straight out
    assert fake.written == b"!\x18"


def test_stop_from_another_thread_ends_a_move() -> None:
    import threading

    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Run", 1, 0, 0)),
            (b"!", b""),
            (b"\x18", b"ALARM:3\r\n" + BANNER + LOCKED),
        ]
    )
    orig_sleep = stage.clock.sleep

    def sleep_and_stop(seconds: float) -> None:
        t = threading.Thread(target=stage.stop)
        t.start()
        t.join()
        orig_sleep(seconds)

    stage.clock.sleep = sleep_and_stop  # type: ignore[method-assign]
    with pytest.raises(StageError, match="move stopped"):
        stage.move_to((40.0, 0.0, 0.0))
    assert fake.written.endswith(b"?!\x18")
    # the reset left GRBL in ALARM:3 and locked: the next move reads that, unlocks, moves
    stage.clock.sleep = orig_sleep  # type: ignore[method-assign]
    fake.steps += [
        (b"?", status("Alarm", 1, 0, 0)),
        (b"$X\n", b"ok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
        (b"?", status("Idle", 1, 0, 0)),
        (b"G53 G1 X2.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
        (b"?", status("Idle", 2, 0, 0)),
    ]
    stage.move_to((2.0, 0.0, 0.0))
    fake.assert_done()


def test_critical_alarm_needs_soft_reset_before_unlock() -> None:
    stage, fake, _ = stage_with(
        [
            (b"", BANNER + b"ALARM:2\r\n[MSG:Reset to continue]\r\n"),
            (b"?", status("Alarm", 0, 0, 0)),
            (b"\x18", BANNER + LOCKED),
            (b"?", status("Alarm", 0, 0, 0)),
            (b"$X\n", b"ok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        ]
    )
    stage.connect()
    fake.assert_done()


def test_banner_wait_is_shorter_over_a_socket_than_on_a_serial_port() -> None:
    sock = GrblStage(Bus("m", "socket://127.0.0.1:1"), travel_mm=TRAVEL)
    uart = GrblStage(Bus("m", "/dev/ttyACM0"), travel_mm=TRAVEL)
    assert (sock.banner_timeout_s, uart.banner_timeout_s) == (0.5, 5.0)
