"""Byte-exact tests of the bus owner and the Modbus RTU master (FC03/FC04)."""

from __future__ import annotations

import pytest
from fake_transport import FakeTransport, fake_bus
from rtu_frames import rtu

from drivers.bus import Bus, WireLog
from drivers.errors import (
    DeviceTimeout,
    FrameError,
    ModbusExceptionError,
    ProtocolError,
    TransportError,
)
from drivers.modbus import ModbusRtuMaster, crc16, read_request_frame


def make_bus(
    steps, *, retries: int = 2, events: list | None = None, **kw
) -> tuple[Bus, FakeTransport]:
    return fake_bus("rs485", steps, retries=retries, events=events, **kw)


# Frames of the Modbus spec / ADAM manuals, written out in full.
REQ_FC03_ID1_0_3 = bytes.fromhex("01 03 00 00 00 03 05 CB")


def test_crc_matches_the_reference_frame() -> None:
    assert crc16(bytes.fromhex("01 03 00 00 00 03")) == bytes.fromhex("05 CB")
    assert read_request_frame(1, 3, 0, 3) == REQ_FC03_ID1_0_3
    assert read_request_frame(2, 4, 4, 6) == rtu("02 04 00 04 00 06")


def test_fc03_reads_three_registers_in_one_request() -> None:
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, rtu("01 03 06 80 00 FF FF 00 01"))])
    regs = ModbusRtuMaster(bus, 1, name="sensors").read_registers(3, 0, 3)
    assert regs == [0x8000, 0xFFFF, 0x0001]
    fake.assert_done()
    assert bus.dropped_bytes == 0


def test_fc04_input_registers_other_device_id() -> None:
    bus, fake = make_bus([(rtu("07 04 00 02 00 02"), rtu("07 04 04 12 34 AB CD"))])
    assert ModbusRtuMaster(bus, 7, name="enc").read_registers(4, 2, 2) == [0x1234, 0xABCD]
    fake.assert_done()


def test_bad_crc_is_retried_then_succeeds_and_reports_the_retry() -> None:
    good = rtu("01 03 06 00 01 00 02 00 03")
    bad = good[:-1] + bytes([good[-1] ^ 0xFF])
    events: list = []
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, bad), (REQ_FC03_ID1_0_3, good)], events=events)
    assert ModbusRtuMaster(bus, 1, name="sensors").read_registers(3, 0, 3) == [1, 2, 3]
    fake.assert_done()
    assert len(events) == 1
    ev = events[0]
    assert ev["event"] == "retry" and ev["bus"] == "rs485" and ev["device"] == "sensors"
    assert ev["request"] == "FC03 id=1 addr=0 count=3"
    assert ev["attempt"] == 1 and ev["retries"] == 2 and ev["error"] == "FrameError"


def test_bad_crc_every_time_fails_with_one_error_naming_bus_device_request() -> None:
    good = rtu("01 03 06 00 01 00 02 00 03")
    bad = good[:3] + b"\x55" + good[4:]
    events: list = []
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, bad)] * 3, events=events)
    with pytest.raises(FrameError) as exc:
        ModbusRtuMaster(bus, 1, name="sensors").read_registers(3, 0, 3)
    fake.assert_done()
    msg = str(exc.value)
    assert "'sensors'" in msg and "'rs485'" in msg and "FC03 id=1 addr=0 count=3" in msg
    assert "after 3 attempts" in msg
    assert [e["attempt"] for e in events] == [1, 2]


def test_no_reply_times_out_and_is_retried() -> None:
    events: list = []
    bus, fake = make_bus(
        [(REQ_FC03_ID1_0_3, b""), (REQ_FC03_ID1_0_3, rtu("01 03 06 00 00 00 00 00 07"))],
        events=events,
    )
    assert ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3) == [0, 0, 7]
    fake.assert_done()
    assert events[0]["error"] == "DeviceTimeout"


def test_truncated_reply_is_a_timeout_not_a_value() -> None:
    full = rtu("01 03 06 00 01 00 02 00 03")
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, full[:6])], retries=0)
    with pytest.raises(DeviceTimeout, match="6 of 11 bytes"):
        ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3)
    fake.assert_done()


def test_exception_6_busy_is_retried() -> None:
    events: list = []
    bus, fake = make_bus(
        [
            (REQ_FC03_ID1_0_3, rtu("01 83 06")),
            (REQ_FC03_ID1_0_3, rtu("01 03 06 00 0A 00 0B 00 0C")),
        ],
        events=events,
    )
    assert ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3) == [10, 11, 12]
    fake.assert_done()
    assert events[0]["error"] == "ModbusExceptionError"


def test_exception_2_fails_at_once_with_its_code() -> None:
    events: list = []
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, rtu("01 83 02"))], events=events)
    with pytest.raises(ModbusExceptionError) as exc:
        ModbusRtuMaster(bus, 1, name="sensors").read_registers(3, 0, 3)
    fake.assert_done()
    assert exc.value.code == 2 and not exc.value.transient
    assert "illegal data address" in str(exc.value)
    assert events == []


def test_exception_reply_with_bad_crc_is_a_frame_error() -> None:
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, bytes.fromhex("01 83 02 00 00"))], retries=0)
    with pytest.raises(FrameError):
        ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3)
    fake.assert_done()


def test_wrong_device_id_echo_is_a_protocol_error() -> None:
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, rtu("02 03 06 00 01 00 02 00 03"))])
    with pytest.raises(ProtocolError, match="device id 2, expected 1"):
        ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3)
    fake.assert_done()


def test_wrong_byte_count_is_a_protocol_error() -> None:
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, rtu("01 03 04 00 01 00 02"))])
    with pytest.raises(ProtocolError, match="4 data bytes, expected 6"):
        ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3)
    fake.assert_done()


def test_wrong_function_echo_is_garbage_and_retried() -> None:
    bus, fake = make_bus(
        [
            (REQ_FC03_ID1_0_3, rtu("01 04 06 00 01 00 02 00 03")),
            (REQ_FC03_ID1_0_3, rtu("01 03 06 00 01 00 02 00 03")),
        ]
    )
    assert ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3) == [1, 2, 3]
    fake.assert_done()


def test_stale_bytes_before_a_request_are_dropped_and_counted() -> None:
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, rtu("01 03 06 00 01 00 02 00 03"))])
    bus.open()
    fake.push(b"\x00\x11")  # a late reply to an earlier, timed-out request
    assert ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3) == [1, 2, 3]
    assert bus.dropped_bytes == 2


def test_wire_log_records_every_frame_with_direction(tmp_path) -> None:
    log = WireLog(tmp_path / "wire.log")
    good = rtu("01 03 06 00 01 00 02 00 03")
    bus, fake = make_bus([(REQ_FC03_ID1_0_3, b""), (REQ_FC03_ID1_0_3, good)], wire_log=log)
    ModbusRtuMaster(bus, 1, name="sensors").read_registers(3, 0, 3)
    fake.assert_done()
    log.close()
    lines = (tmp_path / "wire.log").read_text().splitlines()
    kinds = [line.split()[3] for line in lines]
    assert kinds == ["TX", "RX", "RETRY", "TX", "RX"]
    assert lines[0].endswith("rs485 sensors TX 01 03 00 00 00 03 05 cb")
    assert lines[4].split(" ", 4)[4] == good.hex(" ")
    assert lines[0][:4].isdigit() and "T" in lines[0].split()[0]


def test_unopenable_port_names_bus_and_port() -> None:
    bus = Bus("rs485", "/dev/does-not-exist-orthod", timeout_s=0.05)
    with pytest.raises(TransportError, match=r"bus 'rs485'.*does-not-exist-orthod"):
        bus.open()


def test_request_over_a_real_socket_reads_whole_frames() -> None:
    """socket:// through pyserial: one read per frame part, not one per byte."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    reply = rtu("01 03 06 00 01 00 02 00 03")

    def serve() -> None:
        conn, _ = srv.accept()
        for _ in range(20):
            got = b""
            while len(got) < 8:
                chunk = conn.recv(64)
                if not chunk:
                    return
                got += chunk
            assert got == REQ_FC03_ID1_0_3
            conn.sendall(reply)
        conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    bus = Bus("rs485", f"socket://127.0.0.1:{port}", timeout_s=1.0)
    master = ModbusRtuMaster(bus, 1, name="s")
    # Count the reads the driver asks of the port: the header (to learn the
    # length), then the rest of the frame. One read per byte would cost a
    # pyserial socket round of its own each (pymodbus's serial client reads so).
    assert master.read_registers(3, 0, 3) == [1, 2, 3]  # opens the port
    port_obj = bus._port()
    reads: list[int] = []
    real_read = port_obj.read

    def counting_read(size: int = 1) -> bytes:
        reads.append(size)
        return real_read(size)

    port_obj.read = counting_read
    for _ in range(19):
        assert master.read_registers(3, 0, 3) == [1, 2, 3]
    bus.close()
    srv.close()
    t.join(5)
    assert reads == [3, 8] * 19  # 3 header bytes, then 6 data bytes + CRC


def test_dropped_link_is_reopened_on_retry() -> None:
    """A simulator (or gateway) that drops the connection: the retry reconnects."""
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(2)
    port = srv.getsockname()[1]
    reply = rtu("01 03 06 00 01 00 02 00 03")

    def serve() -> None:
        conn, _ = srv.accept()
        conn.recv(64)
        conn.close()  # drop the link instead of answering
        conn, _ = srv.accept()
        got = conn.recv(64)
        assert got == REQ_FC03_ID1_0_3
        conn.sendall(reply)
        conn.recv(64)  # until the client closes
        conn.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    events: list = []
    bus = Bus(
        "rs485", f"socket://127.0.0.1:{port}", timeout_s=1.0, retries=2, on_retry=events.append
    )
    assert ModbusRtuMaster(bus, 1, name="s").read_registers(3, 0, 3) == [1, 2, 3]
    bus.close()
    t.join(5)
    srv.close()
    assert bus.opens == 2
    assert [e["error"] for e in events] == ["TransportError"]
