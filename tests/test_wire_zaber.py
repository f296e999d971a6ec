"""The Zaber ASCII emulator on loopback: its protocol as the manual gives it, and the real
driver against it (microstep grid, limits, stop vs estop, a stall, no reference position).

Motion takes model time on a :class:`ScaledWallClock`; the moves here are a
few tens of ms of wall time at most.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest

from drivers.bus import Bus
from drivers.errors import StageError, StallAlarm, TravelLimitError
from drivers.zaber import lrc
from drivers.zaber.stage import ZaberAxis, ZaberLimitError, ZaberStage
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.wire.bench import ScaledWallClock
from sim_backends.wire.zaber import ZaberEmulator, ZaberFaults

STAGE = {
    "travel_mm": {"x": [0, 50], "y": [0, 50], "z": [0, 50]},
    "steps_per_mm": 1000,
    "max_rate_mm_min": 600,
    "accel_mm_s2": 100,
    "positioning_sd_mm": 0.0,
    "backlash_mm": 0.0,
}


def emulator(
    *, layout: str = "chain", time_scale: float = 0.0, faults: ZaberFaults | None = None
) -> ZaberEmulator:
    sim = SimConfig.model_validate({"seed": 3, "time_scale": time_scale, "stage": STAGE})
    clock = ScaledWallClock(time_scale)
    model = BenchModel(sim, clock)
    return ZaberEmulator(model, layout=layout, clock=clock, faults=faults)  # type: ignore[arg-type]


@pytest.fixture
def emu() -> Iterator[ZaberEmulator]:
    with emulator() as e:
        yield e


def axes_for(layout: str) -> dict[str, ZaberAxis]:
    if layout == "chain":
        return {a: ZaberAxis(i + 1, 1, 0.001) for i, a in enumerate("xyz")}
    return {a: ZaberAxis(1, i + 1, 0.001) for i, a in enumerate("xyz")}


def stage_on(e: ZaberEmulator, **kw) -> ZaberStage:
    bus = Bus("zaber", e.url, baudrate=115200, timeout_s=0.5, retries=1)
    bus.open()
    kw.setdefault("poll_interval_s", 0.005)
    return ZaberStage(bus, axes=axes_for(e.layout), **kw)


def talk(e: ZaberEmulator, data: bytes, lines: int) -> list[str]:
    with socket.create_connection((e.host, e.port), timeout=2.0) as s:
        s.sendall(data)
        buf = b""
        deadline = time.monotonic() + 2.0
        while buf.count(b"\r\n") < lines and time.monotonic() < deadline:
            buf += s.recv(4096)
    return buf.decode().split("\r\n")[:lines]


# -- the protocol ----------------------------------------------------------------------
def test_replies_echo_address_axis_and_id_with_flag_status_warning_and_data(emu) -> None:
    out = talk(emu, b"/1 1 5 get pos\n/2 1 get limit.max\r\n/3 1 7 get maxspeed\n", 3)
    assert out[0] == "@01 1 5 OK IDLE -- 0"
    assert out[1] == "@02 1 OK IDLE -- 50000"
    # 10 mm/s at 1 µm microsteps: 10000 µsteps/s × 1.6384
    assert out[2] == "@03 1 7 OK IDLE -- 16384"


def test_rejections_say_why(emu) -> None:
    out = talk(
        emu, b"/1 1 1 fly away\n/1 2 2 get pos\n/1 1 3 move abs 50001\n/1 1 4 move abs x\n", 4
    )
    assert out == [
        "@01 1 1 RJ IDLE -- BADCOMMAND",
        "@01 2 2 RJ IDLE -- BADAXIS",
        "@01 1 3 RJ IDLE -- BADDATA",
        "@01 1 4 RJ IDLE -- BADDATA",
    ]


def test_device_zero_is_every_device_and_axis_zero_the_whole_controller() -> None:
    with emulator() as chain:
        assert talk(chain, b"/get pos\n", 3) == [
            "@01 0 OK IDLE -- 0",
            "@02 0 OK IDLE -- 0",
            "@03 0 OK IDLE -- 0",
        ]
    with emulator(layout="controller") as ctrl:
        assert talk(ctrl, b"/1 0 9 get limit.max\n", 1) == ["@01 0 9 OK IDLE -- 50000 50000 50000"]


def test_a_command_whose_checksum_fails_is_dropped_and_a_good_one_answered(emu) -> None:
    body = b"1 1 8 get pos"
    good = b"/" + body + b":" + f"{lrc(body):02X}".encode() + b"\n"
    bad = b"/" + body + b":" + f"{(lrc(body) + 7) % 256:02X}".encode() + b"\n"
    assert talk(emu, bad + good, 1) == ["@01 1 8 OK IDLE -- 0"]
    assert len(emu.received) == 2 and len(emu.sent) == 1


def test_warnings_lists_the_flags_and_clear_keeps_only_what_homing_clears() -> None:
    with emulator(faults=ZaberFaults(unreferenced=True)) as e:
        e.axes[0].warnings.add("NI")
        out = talk(e, b"/1 1 1 warnings\n/1 1 2 warnings clear\n/1 1 3 warnings\n", 3)
        assert out == [
            "@01 1 1 OK IDLE WR 02 WR NI",
            "@01 1 2 OK IDLE WR 02 WR NI",
            "@01 1 3 OK IDLE WR 01 WR",
        ]
        assert talk(e, b"/1 1 4 home\n", 1) == ["@01 1 4 OK IDLE -- 0"]


# -- the driver against it ----------------------------------------------------------------
@pytest.mark.parametrize("layout", ["chain", "controller"])
def test_an_off_grid_move_lands_on_the_nearest_microsteps_and_the_rulers_follow(layout) -> None:
    with emulator(layout=layout) as e:
        stage = stage_on(e)
        stage.move_to((10.0004, 20.0006, 0.5))
        assert e.positions_usteps() == [10000, 20001, 500]
        assert stage.position() == pytest.approx((10.0, 20.001, 0.5))
        assert e.model.actual == pytest.approx([10.0, 20.001, 0.5])
        assert not any("estop" in r for r in e.received)


def test_a_move_past_limit_max_is_refused_before_it_is_sent(emu) -> None:
    stage = stage_on(emu)
    with pytest.raises(ZaberLimitError, match=r"z=50.002 mm is beyond limit.max of axis z") as exc:
        stage.move_to((1.0, 1.0, 50.002))
    assert isinstance(exc.value, TravelLimitError) and exc.value.exit_code == 1
    assert not any("move" in r for r in emu.received)


def test_stop_decelerates_keeps_the_position_and_never_estops() -> None:
    with emulator(time_scale=1.0) as e:  # real time: 40 mm at 10 mm/s takes 4 s
        stage = stage_on(e)
        stage.connect()
        timer = threading.Timer(0.15, stage.stop)
        timer.start()
        t0 = time.monotonic()
        with pytest.raises(StageError, match="stopped"):
            stage.move_to((40.0, 0.0, 0.0))
        assert time.monotonic() - t0 < 1.5
        timer.join()
        assert not e.busy()
        pos = e.positions_usteps()[0]
        assert 500 < pos < 5000  # stopped part-way, position kept
        assert stage.position()[0] == pytest.approx(pos / 1000)
        assert any(r.endswith("stop") for r in e.received)
        assert not any("estop" in r for r in e.received)
        assert e.axes[0].warnings == {"NI"}


def test_a_stall_mid_move_is_a_fault_naming_the_axis_and_the_next_connect_clears_it() -> None:
    with emulator(time_scale=0.05, faults=ZaberFaults(stall_at_move=2)) as e:
        stage = stage_on(e)
        events: list[dict] = []
        stage.on_event = events.append
        with pytest.raises(
            StallAlarm, match=r"axis y \(device 2 axis 1\): FS \(stalled and stopped\)"
        ) as exc:
            stage.move_to((20.0, 20.0, 20.0))
        assert exc.value.axis == "y" and exc.value.code == "FS"
        assert not e.busy()
        assert 5000 < e.positions_usteps()[1] < 15000  # halfway, where it stalled
        assert [ev["event"] for ev in events] == ["position_lost", "stage_stopped"]
        stage.move_to((20.0, 20.0, 20.0))  # recovers: warnings clear, home, then the move
        assert e.positions_usteps() == [20000, 20000, 20000]
        assert [ev["event"] for ev in events[2:]] == ["stage_recovered", "stage_recovery", "homed"]
        assert events[2]["cleared"]["y"] == ["FS"]
        assert sum(r.endswith(" home") for r in e.received) == 3


def test_no_reference_position_is_refused_until_homed() -> None:
    with emulator(faults=ZaberFaults(unreferenced=True)) as e:
        stage = stage_on(e)
        with pytest.raises(
            StageError, match=r"axis x \(device 1 axis 1\) has no reference position"
        ):
            stage.move_to((1.0, 1.0, 1.0))
        assert not any("move" in r for r in e.received)
        stage.home()
        stage.move_to((1.0, 1.0, 1.0))
        assert e.positions_usteps() == [1000, 1000, 1000]


def test_stop_decelerates_at_accel_and_estop_stands_at_once() -> None:
    # 10 mm/s, ~98 mm/s²: a stop takes ~0.1 s, ~0.5 mm
    with emulator(time_scale=1.0) as e, socket.create_connection((e.host, e.port), 2.0) as s:

        def ask(line: bytes) -> str:
            s.sendall(line)
            buf = b""
            while not buf.endswith(b"\r\n"):
                buf += s.recv(4096)
            return buf.decode().strip()

        assert ask(b"/1 1 1 move abs 40000\n") == "@01 1 1 OK BUSY -- 0"
        assert ask(b"/2 1 2 move rel 40000\n") == "@02 1 2 OK BUSY -- 0"
        time.sleep(0.3)  # both at full speed
        stopped = ask(b"/1 1 3 stop\n")
        estopped = ask(b"/2 1 4 estop\n")
        assert stopped.startswith("@01 1 3 OK BUSY NI")  # still decelerating
        assert estopped.startswith("@02 1 4 OK IDLE NI")  # standing at once
        x_at_stop = int(ask(b"/1 1 5 get pos\n").split()[-1])
        y_at_estop = int(ask(b"/2 1 6 get pos\n").split()[-1])
        time.sleep(0.3)
        x_final = int(ask(b"/1 1 7 get pos\n").split()[-1])
        assert ask(b"/2 1 8 get pos\n").split()[-1] == str(y_at_estop)
        assert x_final - x_at_stop > 100  # it went on, decelerating
        assert ask(b"/1 1 9 get pos\n").split()[4] == "IDLE"


def test_dropped_and_garbled_replies_are_retried_and_never_taken_for_an_answer() -> None:
    faults = ZaberFaults(drop_probability=0.2, corrupt_probability=0.1)
    with emulator(faults=faults) as e:
        # 0.2 s: a drop costs one timeout, and on a loaded CI worker a reply can take
        # longer than 50 ms (all 7 attempts of one request once timed out at 0.05 s)
        bus = Bus("zaber", e.url, baudrate=115200, timeout_s=0.2, retries=6)
        retries: list[dict] = []
        bus.on_retry = retries.append
        stage = ZaberStage(bus, axes=axes_for("chain"), poll_interval_s=0.001)
        for i in range(5):
            target = (1.0 + i, 2.0 + i, 3.0 + i)
            stage.move_to(target)
            assert stage.position() == pytest.approx(target)
        assert e.positions_usteps() == [5000, 6000, 7000]
        kinds = {r["error"] for r in retries}
        assert retries and kinds <= {"DeviceTimeout", "ProtocolError", "FrameError"}
        bus.close()


def test_a_travel_box_set_later_is_held_to_the_devices_limits() -> None:
    with emulator() as e:
        bus = Bus("zaber", e.url, baudrate=115200, timeout_s=0.5)
        stage = ZaberStage(bus, axes=axes_for("chain"))
        limits = {a: s.limits_mm for a, s in stage.axis_settings().items()}
        assert stage.travel_mm == limits  # no box of the bench's own: the devices' limits
        inside = {a: (lo + 1.0, hi - 1.0) for a, (lo, hi) in limits.items()}
        stage.travel_mm = inside
        assert stage.travel_mm == inside
        with pytest.raises(StageError, match=r"travel_mm\.x .* leaves"):
            stage.travel_mm = {a: (lo - 5.0, hi) for a, (lo, hi) in limits.items()}
        assert stage.travel_mm == inside  # a refused box changes nothing
        bus.close()
