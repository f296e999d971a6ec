"""`orthod devices` end to end: sim benches, and real drivers against scripted loopback devices."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import pytest
from fake_transport import FakeTransport
from rtu_frames import rtu

from orthod.cli.devices import devices_app  # noqa: F401 - the lead registers it in orthod.cli.main


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    from orthod.cli.main import main

    code = main(["devices", *args])
    out, err = capsys.readouterr()
    return code, out, err


class ScriptedDevice:
    """A loopback TCP device playing a FakeTransport script from the device side."""

    def __init__(self, steps) -> None:
        self.fake = FakeTransport(steps)
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.port = self.srv.getsockname()[1]
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def _serve(self) -> None:
        try:
            conn, _ = self.srv.accept()
        except OSError:
            return
        with conn:
            conn.settimeout(5)
            # pyserial discards input when it opens a port; a board that resets
            # on open speaks only after booting, so the banner comes a little later.
            time.sleep(0.05)
            out = self.fake.read(4096)
            if out:
                conn.sendall(out)
            while True:
                try:
                    data = conn.recv(4096)
                except OSError:
                    return
                if not data:
                    return
                try:
                    self.fake.write(data)
                except AssertionError as exc:
                    self.error = exc
                    return
                out = self.fake.read(4096)
                if out:
                    conn.sendall(out)

    def done(self) -> None:
        self.thread.join(5)
        self.srv.close()
        if self.error:
            raise self.error
        assert not self.fake.steps, f"steps left: {self.fake.steps}"


def hardware_bench(tmp_path: Path, rs485: str, motion: str, *, encoders: bool = True) -> Path:
    enc = (
        """
encoders:
  driver: modbus-counter
  bus: rs485
  device_id: 2
  function: 4
  word_order: little
  counts_per_mm: 10000
  channels: {x: {register: 0}, y: {register: 2}, z: {register: 4}}
"""
        if encoders
        else ""
    )
    text = f"""
name: scripted
buses:
  rs485: {{port: "{rs485}", timeout_s: 0.5, retries: 0}}
  motion: {{port: "{motion}", timeout_s: 0.5}}
sensors:
  driver: hgc-modbus-ai
  bus: rs485
  channels:
    a: {{channel: 0, model: HG-C1050}}
    b: {{channel: 1, model: HG-C1050}}
    c: {{channel: 2, model: HG-C1050}}
{enc}
stage:
  driver: grbl
  bus: motion
  feed_mm_min: 600
  travel_mm: {{x: [0, 50], y: [0, 50], z: [0, 50]}}
"""
    path = tmp_path / "bench.yaml"
    path.write_text(text)
    return path


AI_REQ = bytes.fromhex("01 03 00 00 00 03 05 CB")
ENC_REQ = rtu("02 04 00 00 00 06")
BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
#: a GRBL 1.1 '$$' dump at 1000 steps/mm, and its ok
DOLLARS = (
    b"$$\n",
    b"".join(
        f"${n}={v}\r\n".encode()
        for n, v in [(10, 1), (20, 0), (22, 1), (27, "1.000")]
        + [(100 + i, "1000.000") for i in range(3)]
        + [(110 + i, "1000.000") for i in range(3)]
        + [(120 + i, "50.000") for i in range(3)]
        + [(130 + i, "50.000") for i in range(3)]
    )
    + b"ok\r\n",
)


def test_read_json_through_real_drivers(tmp_path, capsys) -> None:
    # a: 0xC000 → 2.5001144 V → +0.0006866 mm; b: 0x8000; c: 0xE666 → 4.0000 V → +9.0 mm
    rs485 = ScriptedDevice(
        [
            (AI_REQ, rtu("01 03 06 C0 00 80 00 E6 66")),
            (ENC_REQ, rtu("02 04 0C E2 40 00 01 FF FF FF FF 00 00 00 00")),
        ]
    )
    motion = ScriptedDevice(
        [
            (b"", BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"),
            (b"?", b"<Alarm|MPos:1.000,2.000,3.500|FS:0,0>\r\n"),
            DOLLARS,
        ]
    )
    bench = hardware_bench(tmp_path, rs485.url, motion.url)
    code, out, err = run_cli(["read", str(bench), "--json"], capsys)
    rs485.done()
    motion.done()
    assert code == 0, err
    doc = json.loads(out)
    assert set(doc) == {"sensors", "encoders", "stage"}
    assert doc["sensors"]["a"] == pytest.approx(-15 + 6 * (-5 + 0xC000 * 10 / 65535), abs=1e-12)
    assert doc["sensors"]["c"] == pytest.approx(9.0, abs=1e-3)
    assert doc["encoders"] == {"x": pytest.approx(12.3456), "y": pytest.approx(-0.0001), "z": 0.0}
    assert doc["stage"] == {"x": 1.0, "y": 2.0, "z": 3.5}
    assert b"$X" not in motion.fake.written  # reading never unlocks


def test_read_sensor_out_of_range_prints_null_and_exits_1(tmp_path, capsys) -> None:
    rs485 = ScriptedDevice([(AI_REQ, rtu("01 03 06 C0 00 FF FF 80 00"))])
    motion = ScriptedDevice(
        [(b"", BANNER), (b"?", b"<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n"), DOLLARS]
    )
    bench = hardware_bench(tmp_path, rs485.url, motion.url, encoders=False)
    code, out, err = run_cli(["read", str(bench), "--json"], capsys)
    rs485.done()
    motion.done()
    assert code == 1
    doc = json.loads(out)
    assert "encoders" not in doc  # a section the bench lacks is left out
    assert doc["sensors"]["b"] is None
    assert doc["sensors"]["c"] == pytest.approx(-15 + 6 * (-5 + 0x8000 * 10 / 65535), abs=1e-12)
    assert "sensor b" in err


def test_read_no_reply_exits_1_naming_the_device(tmp_path, capsys) -> None:
    rs485 = ScriptedDevice([(AI_REQ, b"")])
    bench = hardware_bench(tmp_path, rs485.url, "socket://127.0.0.1:1", encoders=False)
    code, out, err = run_cli(["read", str(bench), "--wire-log", str(tmp_path / "w.log")], capsys)
    # the motion port cannot even be opened: that is named first
    assert code == 1
    assert "bus 'motion'" in err and out == ""
    rs485.srv.close()


def test_move_refuses_outside_travel_sending_nothing(tmp_path, capsys) -> None:
    rs485 = ScriptedDevice([])
    motion = ScriptedDevice([])
    bench = hardware_bench(tmp_path, rs485.url, motion.url)
    code, _, err = run_cli(["move", str(bench), "--to", "10,60,0"], capsys)
    assert code == 2
    assert "y=60.0000" in err and "travel_mm.y [0, 50]" in err
    motion.thread.join(5)
    assert motion.fake.written == b""


def test_move_then_reads_with_wire_log(tmp_path, capsys) -> None:
    rs485 = ScriptedDevice(
        [
            (AI_REQ, rtu("01 03 06 C0 00 C0 00 C0 00")),
            (ENC_REQ, rtu("02 04 0C 86 A0 00 01 4E 20 00 00 00 00 00 00")),
        ]
    )
    idle0 = b"<Idle|MPos:0.000,0.000,0.000|FS:0,0>\r\n"
    idle1 = b"<Idle|MPos:10.000,2.000,0.000|FS:0,0>\r\n"
    motion = ScriptedDevice(
        [
            (b"?", idle0),
            DOLLARS,
            (b"?", idle0),
            (b"G90 G21\n", b"ok\r\n"),
            (b"?", idle0),
            (b"G53 G1 X10.0000 Y2.0000 Z0.0000 F600\n", b"ok\r\n"),
            (b"?", idle1),
            (b"?", idle1),
        ]
    )
    bench = hardware_bench(tmp_path, rs485.url, motion.url)
    log = tmp_path / "wire.log"
    code, out, err = run_cli(
        ["move", str(bench), "--to", "10,2,0", "--json", "--wire-log", str(log)], capsys
    )
    rs485.done()
    motion.done()
    assert code == 0, err
    doc = json.loads(out)
    assert doc["encoders"] == {"x": pytest.approx(10.0), "y": pytest.approx(2.0), "z": 0.0}
    assert doc["stage"] == {"x": 10.0, "y": 2.0, "z": 0.0}
    text = log.read_text()
    assert "rs485 sensors TX 01 03 00 00 00 03 05 cb" in text
    assert "motion stage TX 47 35 33" in text  # "G53…"


def test_bad_target_argument_exits_2(tmp_path, capsys) -> None:
    code, _, err = run_cli(["move", str(tmp_path / "none.yaml"), "--to", "1,2"], capsys)
    assert code == 2 and "--to" in err


def test_missing_bench_file_exits_2_naming_it(tmp_path, capsys) -> None:
    code, _, err = run_cli(["read", str(tmp_path / "nope.yaml")], capsys)
    assert code == 2 and "nope.yaml" in err and "not found" in err


SIM_BENCH = """
name: sim
sim:
  seed: 3
  stage: {travel_mm: {x: [0, 50], y: [0, 50], z: [0, 50]}, home_mm: [25, 25, 25]}
"""


def test_sim_bench_read_and_move(tmp_path, capsys) -> None:
    bench = tmp_path / "sim.yaml"
    bench.write_text(SIM_BENCH)
    code, out, err = run_cli(["read", str(bench), "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert set(doc) == {"sensors", "encoders", "stage"}
    assert doc["stage"] == {"x": 25.0, "y": 25.0, "z": 25.0}
    assert abs(doc["sensors"]["a"]) < 15
    code, out, err = run_cli(["move", str(bench), "--to", "26,25,25", "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["stage"]["x"] == 26.0
    assert doc["encoders"]["x"] == pytest.approx(26.0, abs=0.01)
    code, _, err = run_cli(["move", str(bench), "--to", "26,25,51"], capsys)
    assert code == 2 and "z=51.0000" in err


def test_read_titles_the_stage_position_in_its_controllers_words(tmp_path, capsys) -> None:
    bench = tmp_path / "sim.yaml"
    bench.write_text(SIM_BENCH)
    code, out, err = run_cli(["read", str(bench)], capsys)
    assert code == 0, err
    assert "stage (commanded position):" in out  # SimStage.position_name


def test_home_on_a_stage_that_cannot_home_is_refused_naming_it(
    tmp_path, capsys, monkeypatch
) -> None:
    from sim_backends.devices import SimStage

    monkeypatch.setattr(SimStage, "can_home", False)
    bench = tmp_path / "sim.yaml"
    bench.write_text(SIM_BENCH)
    code, _, err = run_cli(["home", str(bench)], capsys)
    assert code == 2
    assert "stage: its controller (simulated controller) has no homing cycle" in err


def test_hardware_example_bench_file_is_valid() -> None:
    from orthod.config import load_bench

    cfg = load_bench(Path(__file__).parent.parent / "configs" / "bench-hardware-example.yaml")
    assert cfg.sensors is not None and cfg.encoders is not None and cfg.stage is not None
    assert cfg.sensors.channels["b"].scale().mm_per_volt == 6.0
    assert cfg.encoders.counts_per_mm == 10000
    assert cfg.buses["motion"].baudrate == 115200
