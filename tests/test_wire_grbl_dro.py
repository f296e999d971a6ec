"""The GRBL 1.1 and DRO emulators: their bytes, their timing, and the real drivers on them."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from drivers.base import Clock
from drivers.errors import DeviceError, StageAlarm
from drivers.hardware_bench import open_hardware_bench
from orthod.config import BenchConfig
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.wire.bench import ScaledWallClock, WireBench, WireOptions
from sim_backends.wire.dro import DroEmulator, format_reading
from sim_backends.wire.faults import GrblFaults, LinkFaults
from sim_backends.wire.grbl import BANNER, BoardSettings, GrblEmulator

QUIET = {"seed": 3, "stage": {"positioning_sd_mm": 0.0, "backlash_mm": 0.0}}


class Client:
    """A raw socket client reading CR LF lines (what a terminal on the port would show)."""

    def __init__(self, url: str) -> None:
        host, port = url.removeprefix("socket://").split(":")
        self.sock = socket.create_connection((host, int(port)), timeout=1.0)
        self.buf = b""

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def line(self, timeout_s: float = 1.0) -> str | None:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                chunk = self.sock.recv(4096)
            except TimeoutError:
                return None
            if not chunk:
                return None
            self.buf += chunk
        raw, _, self.buf = self.buf.partition(b"\n")
        return raw.decode("ascii").rstrip("\r")

    def lines_until(self, last: str, timeout_s: float = 1.0) -> list[str]:
        out = []
        while True:
            line = self.line(timeout_s)
            assert line is not None, f"timed out waiting for {last!r}; got {out}"
            out.append(line)
            if line == last or line.startswith(last):
                return out

    def ask(self, command: str) -> list[str]:
        """Send one line; every line up to its ok/error."""
        self.send(command.encode() + b"\n")
        out = []
        while True:
            line = self.line()
            assert line is not None, f"no answer to {command!r}; got {out}"
            out.append(line)
            if line == "ok" or line.startswith(("error:", "ALARM:")):
                return out

    def status(self) -> str:
        self.send(b"?")
        while True:
            line = self.line()
            assert line is not None
            if line.startswith("<"):
                return line

    def close(self) -> None:
        self.sock.close()


class ManualClock(Clock):
    """Model time that moves only when the test says so (motion is a function of it)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)

    def advance(self, seconds: float) -> None:
        self.t += seconds


def make_grbl(
    *, soft_limits: bool = False, travel: float | None = None, **board: object
) -> tuple[GrblEmulator, BenchModel, ManualClock]:
    sim = dict(QUIET)
    if soft_limits:
        sim["stage"] = {**QUIET["stage"], "travel_mm": {a: [-50, 0] for a in "xyz"}}
    cfg = SimConfig.model_validate(sim)
    clock = ManualClock()
    model = BenchModel(cfg, clock)
    faults = board.pop("faults", {})
    emu = GrblEmulator(
        model,
        settings=BoardSettings(soft_limits=soft_limits, **board),  # type: ignore[arg-type]
        faults=GrblFaults.model_validate(faults),
        clock=clock,
    )
    return emu, model, clock


@pytest.fixture
def grbl() -> Iterator[tuple[GrblEmulator, BenchModel, Client, ManualClock]]:
    emu, model, clock = make_grbl(steps_per_mm=250.0, max_rate_mm_min=300.0, accel_mm_s2=10.0)
    with emu:
        client = Client(emu.url)
        yield emu, model, client, clock
        client.close()


def x_of(report: str) -> float:
    return float(report.split("Pos:")[1].split(",")[0])


def state_of(report: str) -> str:
    return report[1:].split("|")[0]


def wait_for_state(c: Client, state: str) -> None:
    """Poll until the emulator has acted on what was sent (no time passes meanwhile)."""
    for _ in range(500):
        if state_of(c.status()) == state:
            return
        time.sleep(0.002)
    raise AssertionError(f"never reached {state}")


def unlocked(c: Client) -> None:
    assert c.ask("$X") == ["[MSG:Caution: Unlocked]", "ok"]


def test_no_banner_on_connect_locked_at_power_up_then_unlock(grbl) -> None:
    emu, _, c, _ = grbl
    assert c.line(0.2) is None  # opening the port resets nothing: no banner
    assert c.status() == "<Alarm|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>"
    assert c.status() == "<Alarm|MPos:0.000,0.000,0.000|FS:0,0|Ov:100,100,100>"
    assert c.ask("G1 X1 F100") == ["error:9"]
    unlocked(c)
    assert c.status().startswith("<Idle|MPos:0.000,0.000,0.000|FS:0,0")
    assert emu.resets == 0


def test_a_board_that_resets_on_open_sends_its_banner() -> None:
    emu, _, _ = make_grbl(reset_on_open=True)
    with emu:
        c = Client(emu.url)
        assert c.lines_until(BANNER) == ["", BANNER]
        assert c.line() == "[MSG:'$H'|'$X' to unlock]"
        c.close()


def test_dollar_dollar_reports_steps_rates_accel_travel(grbl) -> None:
    _, _, c, _ = grbl
    rows = dict(r.split("=") for r in c.ask("$$")[:-1])
    assert (rows["$100"], rows["$110"], rows["$120"], rows["$130"]) == (
        "250.000",
        "300.000",
        "10.000",
        "50.000",
    )
    assert (rows["$10"], rows["$20"], rows["$22"], rows["$27"]) == ("1", "0", "1", "1.000")


def test_targets_land_on_whole_steps(grbl) -> None:
    _, model, c, clock = grbl
    unlocked(c)
    assert c.ask("G53 G1 X21.35 Y12.25 Z7.125 F300") == ["ok"]
    clock.advance(60)
    assert c.status().startswith("<Idle|MPos:21.352,12.252,7.124|")
    assert model.commanded.tolist() == [21.352, 12.252, 7.124]


def test_feed_is_clamped_and_the_move_follows_a_trapezoid(grbl) -> None:
    emu, model, c, clock = grbl
    unlocked(c)
    # F600 is clamped to $110=300 mm/min (5 mm/s); 10 mm/s²: 0.5 s ramps, 30 mm in 6.5 s
    assert c.ask("G1 X30 F600") == ["ok"]
    clock.advance(0.25)
    s = c.status()
    assert state_of(s) == "Run" and x_of(s) == pytest.approx(0.5 * 10 * 0.25**2, abs=0.004)
    clock.advance(2.75)  # t = 3 s: cruising
    s = c.status()
    assert "|FS:300,0" in s and x_of(s) == pytest.approx(1.25 + 5 * 2.5, abs=0.004)
    assert model.commanded.tolist() == [0.0, 0.0, 0.0]  # the model moves when the block ends
    clock.advance(3.49)
    assert state_of(c.status()) == "Run"
    clock.advance(0.02)
    assert c.status().startswith("<Idle|MPos:30.000,0.000,0.000|FS:0,0")
    assert model.commanded.tolist() == [30.0, 0.0, 0.0]
    assert emu.moves == 1


def test_feed_hold_decelerates_to_hold_0_keeps_position_and_resumes(grbl) -> None:
    _, model, c, clock = grbl
    unlocked(c)
    c.ask("G1 X30 F300")
    clock.advance(3.0)  # cruising at 5 mm/s at x = 13.75
    c.send(b"!")
    assert state_of(c.status()) == "Hold:1"
    clock.advance(0.49)  # 5 mm/s at 10 mm/s²: 0.5 s to stop
    assert state_of(c.status()) == "Hold:1"
    clock.advance(0.02)
    held = c.status()
    assert state_of(held) == "Hold:0"
    assert x_of(held) == pytest.approx(13.75 + 1.25, abs=0.004)  # + v²/2a
    clock.advance(5.0)
    assert x_of(c.status()) == x_of(held)  # standing
    c.send(b"~")
    assert state_of(c.status()) == "Run"  # (the resume is acted on before time moves on)
    clock.advance(60)
    assert c.status().startswith("<Idle|MPos:30.000,")
    assert model.commanded[0] == 30.0


def test_reset_at_hold_0_keeps_position_reset_in_motion_is_alarm_3(grbl) -> None:
    emu, model, c, clock = grbl
    unlocked(c)
    c.ask("G1 X30 F300")
    clock.advance(3.0)
    c.send(b"!")
    assert state_of(c.status()) == "Hold:1"  # acted on before time moves on
    clock.advance(1.0)
    x_held = x_of(c.status())
    c.send(b"\x18")  # from a complete hold: position kept, no alarm
    assert c.lines_until(BANNER) == ["", BANNER]
    s = c.status()
    assert state_of(s) == "Idle" and x_of(s) == x_held
    assert model.commanded[0] == pytest.approx(x_held)
    c.ask("G1 X0 F300")
    clock.advance(1.0)
    c.send(b"!")  # still decelerating (Hold:1) when the reset comes: ALARM:3
    c.send(b"\x18")
    assert c.lines_until(BANNER) == ["ALARM:3", "", BANNER]
    assert c.line() == "[MSG:'$H'|'$X' to unlock]"
    assert state_of(c.status()) == "Alarm"
    c.send(b"\x18")  # a reset in Alarm, standing: still locked, no new ALARM
    assert c.lines_until(BANNER) == ["", BANNER]
    assert c.line() == "[MSG:'$H'|'$X' to unlock]"
    assert emu.resets == 3


def test_idle_feed_hold_is_hold_0_and_dollar_dollar_refused_in_motion(grbl) -> None:
    _, _, c, clock = grbl
    unlocked(c)
    c.send(b"!")
    assert state_of(c.status()) == "Hold:0"
    c.send(b"~")
    assert state_of(c.status()) == "Idle"
    c.ask("G1 X5 F300")
    assert c.ask("$$") == ["error:8"]
    clock.advance(60)
    assert c.ask("$$")[-1] == "ok"


def test_soft_limits_negative_machine_space_and_critical_alarm_2() -> None:
    emu, model, clock = make_grbl(soft_limits=True)
    with emu:
        c = Client(emu.url)
        rows = dict(r.split("=") for r in c.ask("$$")[:-1])
        assert (rows["$20"], rows["$130"], rows["$131"], rows["$132"]) == ("1", *["50.000"] * 3)
        c.send(b"$H\n")
        wait_for_state(c, "Home")
        clock.advance(60)
        assert c.line() == "ok"  # switches at 0, then the pull-off: MPos −$27
        assert c.status().startswith("<Idle|MPos:-1.000,-1.000,-1.000|")
        assert c.ask("$J=G53 X5 F100") == ["error:15"]  # a jog beyond: refused, no alarm
        assert c.ask("G53 G1 X-10 F300") == ["ok"]
        clock.advance(60)
        c.send(b"G53 G1 X1 F300\n")
        assert c.line() == "ALARM:2"
        assert c.line() == "[MSG:Reset to continue]"
        c.send(b"?")
        c.send(b"G53 G1 X-2 F300\n")
        assert c.line(0.2) is None  # no status, no line executed: GRBL waits for a reset
        c.send(b"\x18")
        # the line that caused the alarm is answered late, before the banner
        assert c.lines_until(BANNER) == ["ok", "", BANNER]
        assert c.line() == "[MSG:'$H'|'$X' to unlock]"
        s = c.status()
        assert state_of(s) == "Alarm" and x_of(s) == -10.0  # position retained
        assert model.commanded.tolist() == [-10.0, -1.0, -1.0]
        c.close()


def test_homing_failure_sequence_and_home_state_while_homing() -> None:
    emu, _, clock = make_grbl(faults={"homing_fails": True})
    with emu:
        c = Client(emu.url)
        c.send(b"$H\n")
        wait_for_state(c, "Home")  # GRBL 1.1 answers '?' while homing
        clock.advance(1000)
        assert c.lines_until(BANNER) == ["ALARM:9", "ok", "", BANNER]
        assert c.line() == "[MSG:'$H'|'$X' to unlock]"
        c.close()


def test_hard_limit_alarm_mid_move_is_silent_until_reset_then_pn() -> None:
    emu, model, clock = make_grbl(faults={"alarm_at_move": 1, "alarm_code": 1})
    with emu:
        c = Client(emu.url)
        unlocked(c)
        assert c.ask("G1 X20 F600") == ["ok"]
        clock.advance(60)
        assert c.line() == "ALARM:1"
        assert c.line() == "[MSG:Reset to continue]"
        c.send(b"?")
        assert c.line(0.2) is None  # critical: no status report until a reset
        assert model.commanded[0] == pytest.approx(10.0, abs=0.001)  # stopped halfway
        c.send(b"\x18")
        assert c.lines_until(BANNER) == ["", BANNER]
        assert c.line() == "[MSG:Check Limits]"  # CHECK_LIMITS_AT_INIT: a switch pressed
        assert c.line() == "[MSG:'$H'|'$X' to unlock]"
        assert "|Pn:X" in c.status()  # the switch is still pressed
        c.close()


def test_wpos_and_wco_when_dollar_10_is_0(grbl) -> None:
    _, _, c, clock = grbl
    unlocked(c)
    assert c.ask("$10=0") == ["ok"]
    c.ask("G53 G1 X10 F300")
    clock.advance(60)
    assert c.ask("G92 X0") == ["ok"]  # work zero here: WCO x = 10
    s = c.status()
    assert s.startswith("<Idle|WPos:0.000,0.000,0.000|") and "|WCO:10.000,0.000,0.000" in s
    assert c.status().endswith("|Ov:100,100,100>")


def test_a_second_client_finds_the_motion_running_and_no_banner(grbl) -> None:
    emu, _, c, clock = grbl
    unlocked(c)
    c.ask("G1 X30 F300")
    clock.advance(1.0)
    c.close()
    other = Client(emu.url)
    assert other.line(0.2) is None
    assert state_of(other.status()) == "Run"
    assert emu.resets == 0
    other.close()


def test_errors_for_bad_lines(grbl) -> None:
    _, _, c, _ = grbl
    unlocked(c)
    assert c.ask("G1 X1") == ["error:22"]  # no feed rate yet
    assert c.ask("G28") == ["error:20"]
    assert c.ask("X") == ["error:2"]
    assert c.ask("1X") == ["error:1"]
    assert c.ask("$Q") == ["error:3"]
    assert c.ask("G0 G1 X1") == ["error:21"]
    assert c.ask("X1 X2") == ["error:25"]
    assert c.ask("$20=1") == ["ok"]  # homing is enabled: allowed
    assert c.ask("$22=0") == ["ok"]
    assert c.ask("$H") == ["error:5"]
    assert c.ask("") == ["ok"]


def test_gcode_parser_alone() -> None:
    from sim_backends.wire.gcode import GcodeError, Modal, clean_line, parse_block

    assert clean_line("g53 g1 (to) x1.5 ; comment") == "G53G1X1.5"
    blk = parse_block("G20G91G1X1F10", Modal())
    assert (blk.axes, blk.absolute, blk.inches, blk.feed_mm_min) == ({0: 25.4}, False, True, 254.0)
    with pytest.raises(GcodeError) as exc:
        parse_block("G1X1", Modal())
    assert exc.value.code == 22


def bench_on(wire: WireBench) -> BenchConfig:
    return BenchConfig.model_validate(wire.bench_dict())


def test_real_grbl_driver_moves_the_model_and_alarm_at_move_raises() -> None:
    sim = SimConfig.model_validate(
        {**QUIET, "wire_faults": {"grbl": {"alarm_at_move": 3, "alarm_code": 1}}}
    )
    with WireBench(sim) as wire, open_hardware_bench(bench_on(wire)) as bench:
        bench.stage.move_to((10.0, 20.0, 30.0))
        assert bench.stage.position() == (10.0, 20.0, 30.0)
        assert wire.model.read_encoders_mm().tolist() == pytest.approx([10, 20, 30], abs=1e-4)
        bench.stage.move_to((11.0, 20.0, 30.0))
        with pytest.raises(StageAlarm) as exc:
            bench.stage.move_to((13.0, 20.0, 30.0))
        assert exc.value.code == 1
        # the carriage stopped halfway, where the "limit switch" tripped
        assert wire.model.commanded[0] == pytest.approx(12.0)
        assert wire.grbl.state_name() == "Alarm"


def test_dro_reply_is_the_model_position_with_the_set_decimals() -> None:
    cfg = SimConfig.model_validate(QUIET)
    model = BenchModel(cfg, ScaledWallClock(0.0))
    model.move((12.34567, 0.0, 49.99994))
    assert format_reading((1.0, -0.123, 5.0), 4) == b"X+1.0000 Y-0.1230 Z+5.0000\n"
    for decimals, want in (
        (4, b"X+12.3457 Y+0.0000 Z+49.9999\n"),
        (3, b"X+12.346 Y+0.000 Z+50.000\n"),
    ):
        with DroEmulator(model, decimals=decimals) as dro:
            c = Client(dro.url)
            c.send(b"R")
            assert c.line() == want.decode().rstrip("\n")
            c.send(b"R\r\nR")  # CR LF ignored; every R answered
            assert c.line() == c.line() == want.decode().rstrip("\n")
            assert c.line(0.1) is None
            c.close()


def test_dro_driver_reads_through_garbled_and_dropped_lines_with_retries() -> None:
    sim = SimConfig.model_validate(QUIET)
    opts = WireOptions(encoders="dro-ascii")
    with WireBench(sim, options=opts) as wire:
        wire.model.move((5.0, 6.0, 7.0))
        cfg = bench_on(wire)
        cfg.buses["dro"].timeout_s = 0.05
        cfg.buses["dro"].retries = 4
        wire.dro.faults = LinkFaults(drop_probability=0.1, corrupt_probability=0.1)
        retries: list[dict] = []
        with open_hardware_bench(cfg, on_retry=retries.append) as bench:
            readings = [bench.encoders.read() for _ in range(60)]
        assert all(r == {"x": 5.0, "y": 6.0, "z": 7.0} for r in readings)
        assert len(retries) == wire.dro.dropped + wire.dro.corrupted >= 4
        wire.dro.faults = LinkFaults(corrupt_probability=1.0)
        cfg.buses["dro"].retries = 1
        with open_hardware_bench(cfg) as bench, pytest.raises(DeviceError):
            bench.encoders.read()  # garbled every time: an error, never a number


def test_real_driver_stop_mid_move_halts_the_carriage_and_the_next_move_recovers() -> None:
    import threading

    sim = SimConfig.model_validate({**QUIET, "time_scale": 1.0})
    with WireBench(sim) as wire, open_hardware_bench(bench_on(wire)) as bench:
        stage = bench.stage
        stage.move_to((0.0, 0.0, 0.5))  # connect ($X) and a short move: 0.1 s
        outcome: list[object] = []

        def long_move() -> None:
            try:
                stage.move_to((10.0, 0.0, 0.5))  # 2 s at 300 mm/min
                outcome.append("returned")
            except DeviceError as exc:
                outcome.append(exc)

        mover = threading.Thread(target=long_move)
        mover.start()
        for _ in range(2000):  # until the carriage is under way (no time is asserted)
            if wire.grbl.position_mm()[0] > 1.0:
                break
            time.sleep(0.002)
        stage.stop()
        mover.join(10.0)
        assert not mover.is_alive()
        assert isinstance(outcome[0], DeviceError)  # the interrupted move says so
        # Feed hold, Hold:0, then the reset: no ALARM:3, the position is kept.
        assert wire.grbl.state_name() == "Idle"
        x = float(wire.model.commanded[0])
        assert 1.0 < x < 10.0, x  # stopped part-way, where the hold brought it
        assert [e["event"] for e in stage.events][-1] == "stage_stopped"
        assert stage.events[-1]["held"] is True
        assert wire.grbl.resets >= 1
        stage.move_to((1.0, 1.0, 1.0))
        assert stage.position() == (1.0, 1.0, 1.0)
        assert wire.model.read_encoders_mm().tolist() == pytest.approx([1.0, 1.0, 1.0], abs=1e-4)


def test_every_simulator_thread_ends_with_the_bench() -> None:
    import threading

    sim = SimConfig.model_validate(QUIET)
    for encoders in ("modbus-counter", "dro-ascii"):
        with WireBench(sim, options=WireOptions(encoders=encoders)) as wire:
            with open_hardware_bench(bench_on(wire)) as bench:
                bench.encoders.read()
                bench.stage.move_to((1.0, 2.0, 3.0))
            assert any(t.name.startswith("wire-") for t in threading.enumerate())
        assert not [t.name for t in threading.enumerate() if t.name.startswith("wire-")]
