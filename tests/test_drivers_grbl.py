"""Byte-exact tests of the GRBL 1.1 stage driver (request bytes → reply bytes).

Each test plays the conversation real GRBL 1.1 has (docs/reference.md §5) through the
scripted line of :mod:`fake_transport` (tests/): every byte the driver writes must be
the next one expected, and nothing may be left over. Time is virtual: the
clock advances on every look, so "within a second" is a bound on protocol
time, never a stopwatch.
"""

from __future__ import annotations

import threading

import pytest
from fake_transport import FakeTransport

from drivers.bus import Bus
from drivers.errors import DeviceTimeout, StageAlarm, StageError, TravelLimitError
from drivers.grbl import GrblSettings, classify_line, move_timeout_s, parse_status
from drivers.grbl.stage import GrblStage

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
LOCKED = b"[MSG:'$H'|'$X' to unlock]\r\n"
TRAVEL = {"x": (0.0, 50.0), "y": (0.0, 50.0), "z": (0.0, 50.0)}
NEG_TRAVEL = {"x": (-50.0, 0.0), "y": (-50.0, 0.0), "z": (-50.0, 0.0)}


def dollars(
    steps: float = 250.0,
    rate: float = 1000.0,
    accel: float = 100.0,
    travel: float = 50.0,
    *,
    mask: int = 1,
    soft: int = 0,
    homing: int = 1,
) -> bytes:
    """A GRBL 1.1 ``$$`` dump (settings.md numbering) and its ok."""
    rows = [f"$10={mask}", f"$20={soft}", f"$22={homing}", "$25=500.000", "$27=1.000"]
    for base, value in ((100, steps), (110, rate), (120, accel), (130, travel)):
        rows += [f"${base + i}={value:.3f}" for i in range(3)]
    return "".join(r + "\r\n" for r in rows).encode() + b"ok\r\n"


SETTINGS = (b"$$\n", dollars())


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


# a board that resets on open and starts locked: its banner, '?' (Alarm), '$$', '?'
OPENS_LOCKED = [
    (b"", BANNER + LOCKED),
    (b"?", status("Alarm", 0, 0, 0)),
    SETTINGS,
    (b"?", status("Alarm", 0, 0, 0)),
]


def stage_with(steps, travel=TRAVEL, **kw) -> tuple[GrblStage, FakeTransport, TickingClock]:
    fake = FakeTransport(steps)
    bus = Bus("motion", "socket://fake", baudrate=115200, transport=fake, timeout_s=1.0, retries=0)
    clock = TickingClock()
    kw.setdefault("poll_interval_s", 0.1)
    stage = GrblStage(bus, travel_mm=travel, feed_mm_min=600, clock=clock, **kw)
    return stage, fake, clock


def opened(*extra, idle=(0, 0, 0), settings=SETTINGS, banner: bytes = b""):
    """Steps of a gentle open (no banner unless given, '?', '$$') then ``extra``."""
    first = [(b"", banner)] if banner else []
    return [*first, (b"?", status("Idle", *idle)), settings, *extra]


def connected(
    extra_steps, settings=SETTINGS, **kw
) -> tuple[GrblStage, FakeTransport, TickingClock]:
    return stage_with(
        opened((b"?", status("Idle", 0, 0, 0)), (b"G90 G21\n", b"ok\r\n"), settings=settings)
        + list(extra_steps),
        **kw,
    )


# -- lines, reports, settings -----------------------------------------------------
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


def test_parse_status_with_pn_wco_ov_fields_and_substate() -> None:
    st = parse_status(
        "<Hold:1|MPos:1.500,-2.250,30.000|Bf:15,128|FS:120,0|Pn:XZ|WCO:1.000,2.000,3.000"
        "|Ov:100,100,100>"
    )
    assert st.state == "Hold" and st.substate == 1
    assert st.mpos == (1.5, -2.25, 30.0)
    assert st.wco == (1.0, 2.0, 3.0)
    assert (st.fields["FS"], st.fields["Pn"], st.fields["Ov"]) == ("120,0", "XZ", "100,100,100")


def test_settings_from_dollar_dollar() -> None:
    text = dollars(steps=250, rate=300, accel=10, travel=200, soft=1).decode().split("\r\n")
    s = GrblSettings.parse(text)
    assert s.steps_per_mm == (250.0, 250.0, 250.0)
    assert s.step_mm == (0.004, 0.004, 0.004)
    assert (s.soft_limits, s.homing_enabled, s.homing_pulloff_mm) == (True, True, 1.0)
    assert s.soft_limit_box() == {a: (-200.0, 0.0) for a in "xyz"}
    # half a step (2 µm) + 0.0005 mm
    assert s.at_target((21.352, 0, 0), (21.35, 0, 0))
    assert not s.at_target((21.353, 0, 0), (21.35, 0, 0))
    # F600 clamped to $110=300 mm/min; 30 mm at 5 mm/s with 10 mm/s²: 6 s + 0.5 s
    assert s.rate_mm_min((0, 0, 0), (30, 0, 0), 600) == 300
    assert s.move_time_s((0, 0, 0), (30, 0, 0), 600) == pytest.approx(6.5)
    assert s.move_timeout_s((0, 0, 0), (30, 0, 0), 600) == pytest.approx(6.5 * 1.5 + 5)
    # a short move never reaches the rate: 2·√(L/a)
    assert s.move_time_s((0, 0, 0), (0.1, 0, 0), 600) == pytest.approx(2 * (0.1 / 10) ** 0.5)
    # a hold decelerates from the clamped rate: 5 mm/s / 10 mm/s² + 1 s
    assert s.stop_timeout_s(600) == pytest.approx(1.5)
    assert move_timeout_s((0, 0, 0), (3, 4, 0), 60) == pytest.approx(5 / 1 * 1.5 + 5)


# -- opening ----------------------------------------------------------------------
def test_open_without_banner_asks_status_and_never_resets() -> None:
    stage, fake, clock = stage_with(opened(idle=(1, 2, 3)))
    assert stage.position() == (1.0, 2.0, 3.0)
    fake.assert_done()
    assert b"\x18" not in fake.written and b"$X" not in fake.written
    assert fake.written == b"?$$\n"
    assert clock.t < 1.0  # well under a second of protocol time
    assert stage.settings is not None and stage.settings.steps_per_mm == (250.0,) * 3


def test_open_with_banner_of_a_board_that_resets_on_open() -> None:
    stage, fake, _ = stage_with(opened(banner=BANNER + LOCKED))
    assert stage.position() == (0.0, 0.0, 0.0)
    fake.assert_done()
    assert b"\x18" not in fake.written


def test_board_moving_for_another_program_is_read_never_reset_and_connect_refuses() -> None:
    stage, fake, _ = stage_with([(b"?", status("Run", 5, 0, 0)), (b"?", status("Run", 6, 0, 0))])
    assert stage.position() == (5.0, 0.0, 0.0)  # no $$ during motion (GRBL: error:8)
    with pytest.raises(StageError, match="reports Run: another program is moving"):
        stage.connect()
    fake.assert_done()
    assert b"\x18" not in fake.written


def test_silent_board_is_soft_reset_once_then_proceeds() -> None:
    stage, fake, _ = stage_with(
        [(b"?", b""), (b"\x18", BANNER), (b"?", status("Idle", 1, 2, 3)), SETTINGS],
        boot_wait_s=0.5,
    )
    assert stage.position() == (1.0, 2.0, 3.0)
    fake.assert_done()
    assert fake.written == b"?\x18?$$\n"


def test_booting_board_is_waited_for_not_reset() -> None:
    # The board reset on open and was still booting: '?' lost, the banner comes later.
    stage, fake, _ = stage_with([(b"?", b""), (b"", BANNER), *opened()])
    stage.position()
    fake.assert_done()
    assert b"\x18" not in fake.written


def test_no_answer_at_all_fails_naming_the_port() -> None:
    # the reset is sent once more when no banner comes (GRBL may have discarded it)
    stage, fake, _ = stage_with([(b"?", b""), (b"\x18", b""), (b"\x18", b"")], boot_wait_s=0.3)
    with pytest.raises(DeviceTimeout, match=r"no banner after the soft reset, sent twice"):
        stage.position()
    fake.assert_done()


# -- connect, home ----------------------------------------------------------------
def test_connect_unlocks_when_locked_then_absolute_mm_mode() -> None:
    stage, fake, _ = stage_with(
        [
            *OPENS_LOCKED,
            (b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        ]
    )
    stage.connect()
    stage.connect()  # already connected: nothing more sent
    fake.assert_done()
    assert "[MSG:Caution: Unlocked]" in stage.messages


def test_home_on_start_homes_without_polling_during_homing() -> None:
    # GRBL may not answer '?' during $H: the driver asks none, it waits for the ok.
    stage, fake, _ = stage_with(
        [
            *OPENS_LOCKED,
            (b"$H\n", b""),
            (b"", b"ok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        ],
        home_on_start=True,
    )
    stage.connect()
    fake.assert_done()
    assert fake.written.count(b"?") == 2


def test_homing_failure_sequence_raises_alarm_9_and_recovery_skips_the_late_ok() -> None:
    stage, fake, _ = stage_with(
        opened(
            (b"?", status("Idle", 0, 0, 0)),
            (b"$H\n", b"ALARM:9\r\nok\r\n" + BANNER + LOCKED),
        )
    )
    with pytest.raises(StageAlarm, match=r"ALARM:9 .*could not find limit switch") as exc:
        stage.home()
    assert exc.value.code == 9
    # recovery: soft reset (the late ok, GRBL's own banner and ours are read past)
    fake.steps += [
        (b"\x18", BANNER + LOCKED),
        (b"?", status("Alarm", 0, 0, 0)),
        (b"$H\n", b"ok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
    ]
    stage.connect()
    fake.assert_done()
    assert [e["event"] for e in stage.events] == ["position_lost", "homed", "stage_recovered"]


# -- moves ------------------------------------------------------------------------
def test_move_polls_until_idle_at_target_on_the_step_grid() -> None:
    # $100=250: 21.35 is not a whole step; GRBL ends at 21.352 and says so
    stage, fake, clock = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X21.3500 Y12.2500 Z7.1250 F600\n", b"ok\r\n"),
            (b"?", status("Run", 2.0, 1.1, 0.05)),
            (b"?", status("Run", 8.0, 4.4, 0.2)),
            (b"?", status("Idle", 21.352, 12.252, 7.124)),
        ]
    )
    stage.move_to((21.35, 12.25, 7.125))
    fake.assert_done()
    assert clock.slept == pytest.approx(0.2)  # two polls of 0.1 s before Idle
    assert stage.step_mm() == (0.004, 0.004, 0.004)


def test_idle_more_than_half_a_step_off_is_not_at_target() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X21.3500 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            *[(b"?", status("Idle", 21.353, 0, 0))] * 3,
        ]
    )
    with pytest.raises(StageError, match=r"idle at \(21\.3530, 0\.0000, 0\.0000\)"):
        stage.move_to((21.35, 0.0, 0.0))
    fake.assert_done()


def test_idle_at_target_via_wpos_plus_wco_when_dollar_10_reports_wpos() -> None:
    stage, fake, _ = connected(
        [
            (b"?", b"<Idle|WPos:0.000,0.000,0.000|FS:0,0|WCO:5.000,5.000,0.000>\r\n"),
            (b"G53 G1 X6.0000 Y5.0000 Z1.0000 F600\n", b"ok\r\n"),
            (b"?", b"<Idle|WPos:1.000,0.000,1.000|FS:0,0|Ov:100,100,100>\r\n"),
        ],
        settings=(b"$$\n", dollars(mask=0)),
    )
    stage.move_to((6.0, 5.0, 1.0))
    fake.assert_done()
    assert stage.settings is not None and stage.settings.reports_wpos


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


def test_target_outside_travel_sends_nothing() -> None:
    stage, fake, _ = stage_with([])
    with pytest.raises(
        TravelLimitError, match=r"y=50\.5000 mm is outside travel_mm\.y \[0, 50\]"
    ) as exc:
        stage.move_to((1.0, 50.5, 0.0))
    assert fake.written == b""
    assert (exc.value.axis, exc.value.limits) == ("y", (0.0, 50.0))


def test_target_outside_the_soft_limit_box_sends_nothing() -> None:
    stage, fake, _ = connected([], settings=(b"$$\n", dollars(soft=1)))
    with pytest.raises(
        StageError, match=r"x=10\.0000 mm is outside GRBL's soft-limit box x \[-50, 0\]"
    ):
        stage.move_to((10.0, 0.0, 0.0))
    assert fake.written.endswith(b"G90 G21\n")


def test_move_timeout_follows_the_clamped_rate_and_acceleration() -> None:
    # F600 clamped to $110=300: 6 mm at 5 mm/s with 100 mm/s² = 1.25 s → ×1.5 + 5 = 6.875 s
    stage, fake, clock = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X6.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            # (every '?' until then answered Run, below)
            # the failed wait ends with the stop procedure: never left moving
            (b"!", b""),
            (b"?", status("Hold:0", 1.1, 0, 0)),
            (b"\x18", BANNER),
        ],
        settings=(b"$$\n", dollars(rate=300)),
    )
    write = fake.write

    def board(data: bytes) -> int:
        if data == b"?" and fake.steps and fake.steps[0][0] == b"!":
            fake.push(status("Run", 1, 0, 0))  # still running
            return 1
        return write(data)

    fake.write = board  # type: ignore[method-assign]
    with pytest.raises(DeviceTimeout, match=r"within 6\.9 s.*the stage was stopped"):
        stage.move_to((6.0, 0.0, 0.0))
    fake.assert_done()
    assert 6.875 <= clock.t <= 7.5
    assert stage.events[-1]["event"] == "stage_stopped" and stage.events[-1]["held"] is True


def test_no_ok_within_bus_timeout() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X1.0000 Y0.0000 Z0.0000 F600\n", b""),
            (b"!", b""),
            (b"?", status("Hold:0", 0.2, 0, 0)),
            (b"\x18", BANNER),
        ]
    )
    with pytest.raises(DeviceTimeout, match=r"no 'ok' within 1 s.*the stage was stopped"):
        stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()


# -- alarms and recovery --------------------------------------------------------------
def test_alarm_1_mid_move_is_reported_at_once_then_recovered_by_reset_and_homing() -> None:
    # In a critical alarm GRBL answers no '?': the ALARM line itself must end the wait.
    stage, fake, clock = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Run", 10, 0, 0)),
            (b"?", b"ALARM:1\r\n[MSG:Reset to continue]\r\n"),
        ]
    )
    t0 = clock.t
    with pytest.raises(StageAlarm, match=r"ALARM:1 .*hard limit triggered") as exc:
        stage.move_to((40.0, 0.0, 0.0))
    assert exc.value.code == 1
    assert clock.t - t0 < 1.0  # the alarm ended the wait, not a 1 s status timeout
    fake.assert_done()
    # latched: the next move refuses without sending anything
    with pytest.raises(StageAlarm):
        stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()
    # recovery in the same process: reset first (no '?'), banner, $H (position lost, $22=1)
    fake.steps += [
        (b"\x18", BANNER + LOCKED),
        (b"?", status("Alarm", 12.0, 0, 0)),
        (b"$H\n", b"ok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
        (b"?", status("Idle", 0, 0, 0)),
        (b"G53 G1 X1.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
        (b"?", status("Idle", 1, 0, 0)),
    ]
    stage.connect()
    stage.move_to((1.0, 0.0, 0.0))
    fake.assert_done()
    written = bytes(fake.written)
    assert written[written.rindex(b"ALARM") if b"ALARM" in written else 0 :].count(b"?") >= 0
    after_alarm = written.split(b"F600\n")[1]
    assert after_alarm.startswith(b"??\x18")  # the two polls, then the reset: no '?' between
    recovered = [e for e in stage.events if e["event"] == "stage_recovered"]
    assert recovered and recovered[0]["alarm"] == 1 and recovered[0]["action"] == "$H"
    assert recovered[0]["position_lost"] is True


def test_alarm_2_then_the_late_ok_after_reset_is_not_taken_for_the_next_answer() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ALARM:2\r\n[MSG:Reset to continue]\r\n"),
        ]
    )
    with pytest.raises(StageAlarm, match=r"ALARM:2 .*soft limit") as exc:
        stage.move_to((40.0, 0.0, 0.0))
    assert exc.value.code == 2
    fake.steps += [
        # GRBL answers the line that caused the alarm only after the reset, before the banner
        (b"\x18", b"ok\r\n" + BANNER + LOCKED),
        (b"?", status("Alarm", 0, 0, 0)),
        (b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n"),  # position retained: unlock
        (b"G90 G21\n", b"ok\r\n"),
    ]
    stage.connect()
    fake.assert_done()
    assert any("late 'ok' ignored" in m for m in stage.messages)
    assert stage.events[-1]["action"] == "$X" and stage.events[-1]["position_lost"] is False


# -- stop -------------------------------------------------------------------------
def test_stop_is_feed_hold_then_reset_only_at_hold_0() -> None:
    stage, fake, _ = connected(
        [
            (b"!", b""),
            (b"?", status("Hold:1", 3.0, 0, 0)),
            (b"?", status("Hold:1", 3.4, 0, 0)),
            (b"?", status("Hold:0", 3.5, 0, 0)),
            (b"\x18", BANNER),  # from Hold:0: no ALARM:3, no lock
        ]
    )
    stage.connect()
    stage.stop()
    fake.assert_done()
    assert fake.written.endswith(b"!???\x18")
    assert stage.events[-1] == {
        "event": "stage_stopped",
        "device": "stage",
        "held": True,
        "state": "Hold:0",
        "reset_during_motion": False,
    }
    # the position is kept: the next move only restores the modes
    fake.steps += [
        (b"?", status("Idle", 3.5, 0, 0)),
        (b"G90 G21\n", b"ok\r\n"),
        (b"?", status("Idle", 3.5, 0, 0)),
        (b"G53 G1 X4.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
        (b"?", status("Idle", 4, 0, 0)),
    ]
    stage.move_to((4.0, 0.0, 0.0))
    fake.assert_done()


def test_stop_that_never_holds_resets_anyway_and_the_next_connect_homes() -> None:
    # 600 mm/min at 100 mm/s²: 0.1 s of deceleration + 1 s bound; the board keeps
    # answering Run (a hold that never completes) until the reset.
    stage, fake, clock = connected([(b"!", b"")])
    stage.connect()
    polls: list[float] = []
    write = fake.write

    def board(data: bytes) -> int:
        if data == b"?" and not fake.steps:
            polls.append(clock.t)
            fake.push(status("Run", 3, 0, 0))
            return 1
        return write(data)

    t0 = clock.t

    def after_hold(data: bytes) -> int:
        if data == b"\x18":
            assert clock.t - t0 >= 1.1  # the reset waited out the bound first
            fake.steps.append((b"\x18", b"ALARM:3\r\n" + BANNER + LOCKED))
        return board(data)

    fake.write = after_hold  # type: ignore[method-assign]
    stage.stop()
    fake.write = write  # type: ignore[method-assign]
    fake.assert_done()
    assert len(polls) >= 2 and fake.written.endswith(b"!\x18")  # polls answered aside
    kinds = [e["event"] for e in stage.events]
    assert kinds == ["position_lost", "stage_stopped"]
    assert stage.events[-1]["reset_during_motion"] is True
    fake.steps += [
        (b"\x18", BANNER + LOCKED),
        (b"?", status("Alarm", 3, 0, 0)),
        (b"$H\n", b"ok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
    ]
    stage.connect()
    fake.assert_done()


def test_stop_before_any_connection_sends_nothing() -> None:
    stage, fake, _ = stage_with([])
    stage.stop()
    assert fake.written == b""


def test_stop_from_another_thread_ends_a_move_and_keeps_the_position() -> None:
    stage, fake, _ = connected(
        [
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Run", 1, 0, 0)),
            (b"!", b""),
            (b"?", status("Hold:0", 1.2, 0, 0)),
            (b"\x18", BANNER),
        ]
    )
    orig_sleep = stage.clock.sleep
    stopper: list[threading.Thread] = []

    def sleep_and_stop(seconds: float) -> None:
        if not stopper:
            stopper.append(threading.Thread(target=stage.stop))
            stopper[0].start()
            while not fake.written.endswith(b"!"):
                pass  # the other thread has sent the feed hold
        orig_sleep(seconds)

    stage.clock.sleep = sleep_and_stop  # type: ignore[method-assign]
    with pytest.raises(StageError, match="move stopped"):
        stage.move_to((40.0, 0.0, 0.0))
    stopper[0].join(5)
    assert not stopper[0].is_alive()
    fake.assert_done()
    assert fake.written.endswith(b"?!?\x18")


def test_a_position_known_lost_elsewhere_is_homed_at_connect() -> None:
    stage, fake, _ = stage_with(
        opened(
            (b"?", status("Idle", 3, 0, 0)),
            (b"$H\n", b"ok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        )
    )
    stage.mark_position_lost("a previous session reset the stage during motion")
    stage.connect()
    fake.assert_done()
    assert [e["event"] for e in stage.events] == ["position_lost", "stage_recovery", "homed"]
