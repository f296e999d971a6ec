"""GRBL as the real firmware behaves (issue 23): the emulator's bytes, and the driver on them.

The emulator's behaviours come from GRBL 1.1's sources (their docstrings cite
them): report_alarm_message's 500 ms before ``[MSG:Reset to continue]`` and
the reset discarded meanwhile; the override bytes 0x90–0x97 and ``Ov:``;
``Pn:``; ``[MSG:Check Limits]``; ALARM:1 again when a pressed limit switch
lets go. The driver waits for the message, confirms the banner (retrying
the reset once), stops the stage after any failed wait, follows ``Ov:`` in
its timeouts, and advises on a pressed switch instead of looping.
"""

from __future__ import annotations

import time

import pytest
from fake_transport import FakeTransport
from test_drivers_grbl import BANNER as BANNER_BYTES
from test_drivers_grbl import LOCKED, TRAVEL, TickingClock, dollars, status
from test_wire_grbl_dro import QUIET, Client, bench_on, make_grbl, state_of, unlocked

from drivers.bus import Bus
from drivers.errors import DeviceTimeout, StageAlarm, StageError, TravelLimitError
from drivers.grbl import GrblSettings
from drivers.grbl.stage import GrblStage
from drivers.hardware_bench import open_hardware_bench
from sim_backends.config import SimConfig
from sim_backends.wire.bench import WireBench
from sim_backends.wire.grbl import BANNER

RESET_MSG = b"[MSG:Reset to continue]\r\n"


# -- the emulator ---------------------------------------------------------------------
def hard_limit_tripped(c: Client, clock, emu) -> None:
    """Unlock, start a move along X, let the fault's switch trip halfway: ALARM:1."""
    unlocked(c)
    assert c.ask("G1 X20 F600") == ["ok"]
    clock.advance(60)
    assert c.line() == "ALARM:1"


def test_a_reset_within_the_500_ms_after_a_critical_alarm_is_discarded() -> None:
    emu, _, clock = make_grbl(faults={"alarm_at_move": 1, "alarm_code": 1})
    with emu:
        c = Client(emu.url)
        hard_limit_tripped(c, clock, emu)
        c.send(b"\x18")  # at once, as a hasty driver would
        # report_alarm_message's delay, then the message: no banner came first
        assert c.line(2.0) == "[MSG:Reset to continue]"
        assert emu.discarded_resets == 1 and emu.resets == 0
        assert c.line(0.2) is None  # still waiting for a reset
        c.send(b"\x18")
        assert c.lines_until(BANNER) == ["", BANNER]
        assert emu.resets == 1
        c.close()


def test_check_limits_and_re_alarm_when_a_pressed_switch_releases() -> None:
    emu, model, clock = make_grbl(
        homing_enabled=False, faults={"alarm_at_move": 1, "alarm_code": 1}
    )
    with emu:
        c = Client(emu.url)
        assert c.ask("G1 X20 F600") == ["ok"]  # $22=0: unlocked at power-up
        clock.advance(60)
        assert c.line() == "ALARM:1"
        assert c.line(2.0) == "[MSG:Reset to continue]"
        c.send(b"\x18")
        assert c.lines_until(BANNER) == ["", BANNER]
        assert c.line() == "[MSG:Check Limits]"
        assert c.line() == "[MSG:'$H'|'$X' to unlock]"
        assert "|Pn:X" in c.status()
        unlocked(c)
        # moving back off the switch lets it go: the pin change is ALARM:1 again
        assert c.ask("G1 X0 F600") == ["ok"]
        clock.advance(60)
        assert c.line() == "ALARM:1"
        stopped_at = float(model.commanded[0])
        assert 9.85 < stopped_at < 10.0  # 0.1 mm off the switch at X10
        assert c.line(2.0) == "[MSG:Reset to continue]"
        c.send(b"\x18")
        # released now: no Check Limits, and the next move runs
        assert c.lines_until("[MSG:") == ["", BANNER, "[MSG:'$H'|'$X' to unlock]"]
        assert "Pn:" not in c.status()
        unlocked(c)
        assert c.ask("G1 X0 F600") == ["ok"]
        clock.advance(60)
        assert state_of(c.status()) == "Idle" and float(model.commanded[0]) == 0.0
        c.close()


def test_feed_override_bytes_change_ov_and_the_move_time() -> None:
    emu, model, clock = make_grbl(homing_enabled=False, max_rate_mm_min=3000.0, accel_mm_s2=1e4)
    with emu:
        c = Client(emu.url)
        assert "|WCO:" in c.status()  # the first report after power-up carries WCO
        for _ in range(12):
            c.send(b"\x92")  # −10 %, down to the 10 % floor
        c.send(b"\x93")  # +1 %
        c.send(b"\x94")  # −1 %
        for _ in range(200):
            if emu.feed_ov == 10:
                break
            time.sleep(0.002)
        report = c.status()
        assert "|Ov:10,100,100" in report  # reported at once after a change
        assert c.ask("G1 X10 F600") == ["ok"]  # 10 mm/s programmed: 1 mm/s at 10 %
        clock.advance(2.0)
        assert float(c.status().split("MPos:")[1].split(",")[0]) == pytest.approx(2.0, abs=0.01)
        c.send(b"\x90")  # back to 100 % mid-move: the rest at 10 mm/s
        for _ in range(200):
            if emu.feed_ov == 100:
                break
            time.sleep(0.002)
        clock.advance(0.5)
        x = float(c.status().split("MPos:")[1].split(",")[0])
        assert x == pytest.approx(7.0, abs=0.02)
        clock.advance(1.0)
        assert state_of(c.status()) == "Idle" and float(model.commanded[0]) == 10.0
        c.send(b"\x96")  # rapids 50 %
        for _ in range(200):
            if emu.rapid_ov == 50:
                break
            time.sleep(0.002)
        assert "|Ov:100,50,100" in c.status()
        c.close()


# -- the driver, byte for byte ----------------------------------------------------------
def stage_on(steps, **kw):
    fake = FakeTransport(steps)
    bus = Bus("motion", "socket://fake", baudrate=115200, transport=fake, timeout_s=1.0, retries=0)
    clock = TickingClock()
    kw.setdefault("poll_interval_s", 0.1)
    stage = GrblStage(bus, travel_mm=TRAVEL, feed_mm_min=600, clock=clock, **kw)
    return stage, fake, clock


def connected_steps(settings: bytes) -> list[tuple[bytes, bytes]]:
    return [
        (b"?", status("Idle", 0, 0, 0)),
        (b"$$\n", settings),
        (b"?", status("Idle", 0, 0, 0)),
        (b"G90 G21\n", b"ok\r\n"),
    ]


def test_the_reset_waits_for_reset_to_continue_and_at_least_500_ms() -> None:
    stage, fake, clock = stage_on(
        [
            *connected_steps(dollars()),
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", b"ALARM:1\r\n"),  # the message is 500 ms away
        ]
    )
    stage.connect()
    with pytest.raises(StageAlarm):
        stage.move_to((40.0, 0.0, 0.0))
    t_alarm = clock.t
    reset_at: list[float] = []
    write = fake.write

    def timed(data: bytes) -> int:
        if data == b"\x18":
            reset_at.append(clock.t)
        return write(data)

    fake.write = timed  # type: ignore[method-assign]
    fake.steps += [
        (b"", b""),
        (b"\x18", BANNER_BYTES + LOCKED),
        (b"?", status("Alarm", 10, 0, 0)),
        (b"$H\n", b"ok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
    ]
    stage.connect()
    fake.assert_done()
    assert reset_at and reset_at[0] - t_alarm >= 0.5  # never inside GRBL's 500 ms
    assert any("no [MSG:Reset to continue]" in m for m in stage.messages)


def test_a_reset_that_brings_no_banner_is_sent_once_more() -> None:
    stage, fake, _ = stage_on(
        [
            *connected_steps(dollars()),
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ALARM:2\r\n" + RESET_MSG),
        ]
    )
    stage.connect()
    with pytest.raises(StageAlarm):
        stage.move_to((40.0, 0.0, 0.0))
    fake.steps += [
        (b"\x18", b""),  # lost (or discarded): no banner
        (b"\x18", b"ok\r\n" + BANNER_BYTES + LOCKED),
        (b"?", status("Alarm", 0, 0, 0)),
        (b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
        (b"?", status("Idle", 0, 0, 0)),
        (b"G53 G1 X1.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
        (b"?", status("Idle", 1, 0, 0)),
    ]
    stage.connect()
    stage.move_to((1.0, 0.0, 0.0))  # the next move succeeds in the same process
    fake.assert_done()


def test_the_move_timeout_follows_the_feed_override() -> None:
    # 6 mm at 600 mm/min (10 mm/s) with 100 mm/s²: 0.7 s; at Ov:10 1 mm/s: 6.01 s
    # → ×1.5 + 5 = 14.0 s, where 100 % would give up after 6.05 s
    ov10 = "|FS:60,0|Ov:10,100,100"
    stage, fake, clock = stage_on(
        [
            *connected_steps(dollars()),
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X6.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Run", 0.1, 0, 0, ov10)),
        ]
    )
    stage.connect()
    write = fake.write
    polls: list[float] = []

    def board(data: bytes) -> int:
        if data == b"?" and not fake.steps:
            polls.append(clock.t)
            x = min(len(polls) * 0.1, 6.0)
            fake.push(status("Idle" if x >= 6.0 else "Run", x, 0, 0, "|FS:60,0"))
            return 1
        return write(data)

    fake.write = board  # type: ignore[method-assign]
    stage.move_to((6.0, 0.0, 0.0))  # 60 polls of 0.1 s: past the 100 % timeout
    assert clock.t > 6.1
    assert stage.feed_override == 10


def test_a_move_slowed_by_the_override_past_its_timeout_is_stopped() -> None:
    ov10 = "|FS:60,0|Ov:10,100,100"
    stage, fake, _ = stage_on(
        [
            *connected_steps(dollars()),
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", status("Run", 0.1, 0, 0, ov10)),
            (b"!", b""),
            (b"?", status("Hold:1", 5, 0, 0)),
            (b"?", status("Hold:0", 5.01, 0, 0)),
            (b"\x18", BANNER_BYTES),
        ]
    )
    stage.connect()
    write = fake.write

    def board(data: bytes) -> int:
        if data == b"?" and fake.steps and fake.steps[0][0] == b"!":
            fake.push(status("Run", 1, 0, 0, "|FS:6,0"))  # a board far slower still
            return 1
        return write(data)

    fake.write = board  # type: ignore[method-assign]
    with pytest.raises(DeviceTimeout, match=r"feed override 10 %.*the stage was stopped"):
        stage.move_to((40.0, 0.0, 0.0))
    fake.assert_done()  # feed hold, Hold:0, reset: not left in Run
    assert stage.events[-1]["event"] == "stage_stopped"


def test_a_pressed_switch_with_homing_off_is_named_and_not_unlocked_into_a_loop() -> None:
    settings = dollars(homing=0)
    stage, fake, _ = stage_on(
        [
            *connected_steps(settings),
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", b"ALARM:1\r\n" + RESET_MSG),
        ]
    )
    stage.connect()
    with pytest.raises(StageAlarm):
        stage.move_to((40.0, 0.0, 0.0))
    fake.steps += [
        (b"\x18", BANNER_BYTES + b"[MSG:Check Limits]\r\n" + LOCKED),
        (b"?", status("Alarm", 20, 0, 0, "|FS:0,0|Pn:X")),
    ]
    with pytest.raises(StageError, match=r"X limit switch is still pressed \(Pn:X\)") as exc:
        stage.connect()
    fake.assert_done()
    text = str(exc.value)
    assert "disable hard limits ($21=0), jog off the switch" in text and "home" in text
    assert b"$X" not in bytes(fake.written)  # nothing unlocked
    assert any(e["event"] == "limit_switch_pressed" for e in stage.events)


def test_a_pressed_switch_with_homing_on_is_homed_off() -> None:
    stage, fake, _ = stage_on(
        [
            *connected_steps(dollars()),
            (b"?", status("Idle", 0, 0, 0)),
            (b"G53 G1 X40.0000 Y0.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", b"ALARM:1\r\n" + RESET_MSG),
        ]
    )
    stage.connect()
    with pytest.raises(StageAlarm):
        stage.move_to((40.0, 0.0, 0.0))
    fake.steps += [
        (b"\x18", BANNER_BYTES + b"[MSG:Check Limits]\r\n" + LOCKED),
        (b"?", status("Alarm", 20, 0, 0, "|FS:0,0|Pn:X")),
        (b"$H\n", b"ok\r\n"),
        (b"G90 G21\n", b"ok\r\n"),
    ]
    stage.connect()
    fake.assert_done()


def test_unlocking_with_homing_enabled_but_no_homing_warns() -> None:
    stage, fake, _ = stage_on(
        [
            (b"?", status("Alarm", 0, 0, 0)),
            (b"$$\n", dollars(soft=1, travel=50)),
            (b"?", status("Alarm", 0, 0, 0)),
            (b"$X\n", b"[MSG:Caution: Unlocked]\r\nok\r\n"),
            (b"G90 G21\n", b"ok\r\n"),
        ]
    )
    stage.travel_mm = {a: (-50.0, 0.0) for a in "xyz"}
    stage.connect()
    fake.assert_done()
    warning = next(e for e in stage.events if e["event"] == "warning")
    assert "soft-limit box" in warning["message"] and "powered up" in warning["message"]
    assert warning["message"] in stage.messages


def test_a_target_outside_the_soft_limit_box_is_a_travel_error() -> None:
    stage, _, _ = stage_on(connected_steps(dollars(soft=1)))
    with pytest.raises(TravelLimitError, match=r"outside GRBL's soft-limit box x \[-50, 0\]"):
        stage.move_to((10.0, 0.0, 0.0))


# -- the driver on the real-behaving emulator --------------------------------------------
def test_after_alarm_1_and_alarm_2_the_next_move_succeeds_in_the_same_process() -> None:
    sim = SimConfig.model_validate(
        {**QUIET, "wire_faults": {"grbl": {"alarm_at_move": 2, "alarm_code": 1}}}
    )
    with WireBench(sim) as wire, open_hardware_bench(bench_on(wire)) as bench:
        stage = bench.stage
        assert isinstance(stage, GrblStage)
        stage.move_to((10.0, 20.0, 30.0))
        with pytest.raises(StageAlarm) as exc:
            stage.move_to((14.0, 20.0, 30.0))
        assert exc.value.code == 1
        stage.connect()  # waits out the 500 ms, resets, homes (switch pressed, $22=1)
        stage.move_to((5.0, 6.0, 7.0))
        assert stage.position() == (5.0, 6.0, 7.0)
        assert wire.grbl.discarded_resets == 0
        # ALARM:2: the board's box shrinks after the driver read $$ (another program)
        wire.grbl.values[20] = 1.0
        wire.grbl.values[22] = 1.0
        for i in range(3):
            wire.grbl.values[130 + i] = 0.001
        with pytest.raises(StageAlarm) as exc:
            stage.move_to((6.0, 6.0, 7.0))
        assert exc.value.code == 2
        wire.grbl.values[20] = 0.0  # put it back
        stage.connect()
        stage.move_to((6.0, 6.0, 7.0))
        assert stage.position() == (6.0, 6.0, 7.0)
        assert wire.grbl.discarded_resets == 0


def test_a_move_at_ov_10_completes_on_the_emulator() -> None:
    sim = SimConfig.model_validate({**QUIET, "time_scale": 0.01})
    with WireBench(sim) as wire, open_hardware_bench(bench_on(wire)) as bench:
        stage = bench.stage
        assert isinstance(stage, GrblStage)
        stage.move_to((1.0, 1.0, 1.0))
        for _ in range(9):
            wire.grbl.override(0x92)
        assert wire.grbl.feed_ov == 10
        stage.move_to((6.0, 1.0, 1.0))
        assert stage.position() == (6.0, 1.0, 1.0)
        assert wire.grbl.state_name() == "Idle"


def test_a_move_at_ov_10_that_times_out_leaves_the_stage_stopped(monkeypatch) -> None:
    sim = SimConfig.model_validate({**QUIET, "time_scale": 1.0})
    with WireBench(sim) as wire, open_hardware_bench(bench_on(wire)) as bench:
        stage = bench.stage
        assert isinstance(stage, GrblStage)
        stage.move_to((0.0, 0.0, 0.2))
        for _ in range(9):
            wire.grbl.override(0x92)
        # a bound far too short for 10 % (what a driver blind to Ov would compute)
        monkeypatch.setattr(GrblSettings, "move_timeout_s", lambda self, a, b, f: 0.3)
        with pytest.raises(DeviceTimeout, match="the stage was stopped"):
            stage.move_to((20.0, 0.0, 0.2))
        state = wire.grbl.state_name()
        assert state in ("Idle", "Alarm"), state  # never Run after the error
        x = float(wire.model.commanded[0])
        time.sleep(0.2)
        assert float(wire.model.commanded[0]) == x  # and it stays put
        assert wire.grbl.resets >= 1


# -- orthod devices ---------------------------------------------------------------------
def test_devices_move_succeeds_with_a_warning_when_sensors_are_out_of_range(
    tmp_path, capsys
) -> None:
    import yaml

    from orthod.cli.main import main

    with WireBench(SimConfig.model_validate(QUIET)) as wire:
        bench = tmp_path / "bench.yaml"
        bench.write_text(yaml.safe_dump(wire.bench_dict(), sort_keys=False))
        # the gauge block is at the home; 20 mm away every sensor is off its range
        code = main(["devices", "move", str(bench), "--to", "5,5,5"])
        _, err = capsys.readouterr()
        assert code == 0, err
        assert "at target (5.0000, 5.0000, 5.0000) mm" in err
        assert "warning: " in err and "sensor a" in err and "error:" not in err
        assert wire.model.commanded.tolist() == [5.0, 5.0, 5.0]
        code = main(["devices", "read", str(bench)])
        assert code == 1  # a reading out of range is still an error for 'read'


def test_devices_move_outside_the_soft_limit_box_is_exit_2(tmp_path, capsys) -> None:
    import yaml

    from orthod.cli.main import main

    sim = SimConfig.model_validate(
        {**QUIET, "stage": {**QUIET["stage"], "soft_limits": True, "home_mm": [-25, -25, -25]}}
    )
    with WireBench(sim) as wire:
        doc = wire.bench_dict()
        doc["stage"]["travel_mm"] = {a: [-60, 10] for a in "xyz"}  # wider than GRBL's box
        bench = tmp_path / "bench.yaml"
        bench.write_text(yaml.safe_dump(doc, sort_keys=False))
        code = main(["devices", "move", str(bench), "--to", "5,-1,-1"])
        _, err = capsys.readouterr()
        assert code == 2, err
        assert "outside GRBL's soft-limit box x [-50, 0]" in err and "nothing was sent" in err
        assert "Traceback" not in err


def test_homing_that_does_not_finish_in_time_is_stopped_by_a_reset() -> None:
    stage, fake, _ = stage_on(
        [
            *connected_steps(dollars())[:3],
            (b"$H\n", b""),  # never answers
            (b"\x18", b"ALARM:6\r\n" + BANNER_BYTES + LOCKED),  # GRBL: reset during homing
        ],
        home_on_start=True,
        home_timeout_s=3.0,
    )
    with pytest.raises(DeviceTimeout, match=r"homing was stopped \(soft reset\)"):
        stage.connect()
    fake.assert_done()


# -- a run ------------------------------------------------------------------------------
def test_an_alarm_mid_run_is_not_retried_and_the_stop_does_not_fail(tmp_path) -> None:
    from test_grbl_bench import _small_campaign, events_of, run_dir, sim_of, write_bench

    from orthod.campaign.bench_access import open_bench
    from orthod.campaign.runner import execute
    from orthod.config import load_bench
    from sim_backends.wire.faults import GrblFaults, WireFaults

    with WireBench(sim_of()) as wire:
        bench_file = write_bench(tmp_path, wire)
        wire.set_faults(WireFaults(grbl=GrblFaults(alarm_at_move=8, alarm_code=1)))
        with open_bench(load_bench(bench_file)) as bench:
            result = execute(_small_campaign(tmp_path, bench_file, "alarm"), bench=bench)
        assert result.status == "failed" and "ALARM:1" in result.reason
        moves = wire.grbl.moves
    events = events_of(run_dir(tmp_path, "alarm"))
    faults = [e for e in events if e["event"] == "fault"]
    assert len(faults) == 1 and faults[0]["retrying"] is False  # one try: no retry of an alarm
    assert moves == 8  # nothing was sent after the alarm's move
    assert not [e for e in events if e["event"] == "stop_failed"]
    assert wire.grbl.discarded_resets == 0  # any reset waited for [MSG:Reset to continue]


@pytest.mark.parametrize("homing", [0, 1])
def test_a_board_found_in_alarm_on_a_pressed_switch_is_homed_or_refused(homing) -> None:
    pressed = status("Alarm", 0, 0, 0, "|FS:0,0|Pn:Y")
    steps = [(b"?", pressed), (b"$$\n", dollars(homing=homing)), (b"?", pressed)]
    if homing:
        steps += [(b"$H\n", b"ok\r\n"), (b"G90 G21\n", b"ok\r\n")]
    stage, fake, _ = stage_on(steps)
    if homing:
        stage.connect()
        assert [e["event"] for e in stage.events] == ["stage_recovery", "homed"]
    else:
        with pytest.raises(StageError, match=r"after \[MSG:Check Limits\] the Y limit switch"):
            stage.connect()
        assert b"$X" not in bytes(fake.written)
    fake.assert_done()


def test_idle_reports_carry_wco_every_10th_and_ov_every_10th_never_together() -> None:
    """grbl's interface document: WCO and Ov ride on one status report in every
    few (10 of each while idle); an Ov due with a WCO comes one report later."""
    emu, _model, _clock = make_grbl(homing_enabled=False)
    with emu:
        c = Client(emu.url)
        reports = [c.status() for _ in range(31)]
        c.close()
    wco = [i for i, r in enumerate(reports) if "|WCO:" in r]
    ov = [i for i, r in enumerate(reports) if "|Ov:" in r]
    assert wco == [0, 10, 20, 30]
    assert ov == [1, 11, 21]
