"""Byte-exact tests of the HG-C analog-input driver and the Modbus counter driver."""

from __future__ import annotations

import pytest
from fake_transport import FakeTransport
from rtu_frames import rtu

from drivers.analog import ChannelScale, volts_to_raw
from drivers.bus import Bus
from drivers.counter import ModbusCounter, counts_from_registers
from drivers.counter_config import ModbusCounterConfig
from drivers.errors import SensorOutOfRange
from drivers.hgc import AiChannel, HgcModbusAi
from drivers.hgc_config import HgcModbusAiConfig


def regs_hex(*values: int) -> str:
    return " ".join(f"{v:04X}" for v in values)


def bus_with(steps) -> tuple[Bus, FakeTransport]:
    fake = FakeTransport(steps)
    return Bus("rs485", "socket://fake", transport=fake, timeout_s=0.05, retries=1), fake


HGC1050 = ChannelScale(mm_per_volt=6.0, offset_mm=-15.0)  # the preset of ±15 mm


def sensors(bus: Bus, *, encoding="offset-binary", function=3, chans=(0, 1, 2)) -> HgcModbusAi:
    channels = {k: AiChannel(c, HGC1050) for k, c in zip("abc", chans, strict=True)}
    return HgcModbusAi(bus, channels, device_id=1, function=function, encoding=encoding)


# -- HG-C ---------------------------------------------------------------------
def test_offset_binary_codes_to_mm() -> None:
    # offset-binary ±5 V: V = −5 + raw·10/65535. 0x8000 → 0.0000763 V; 0xC000 → 2.5001144 V
    reply = rtu("01 03 06 " + regs_hex(0x8000, 0xC000, 0xE666))
    bus, fake = bus_with([(bytes.fromhex("01 03 00 00 00 03 05 CB"), reply)])
    mm = sensors(bus).read()
    fake.assert_done()
    assert mm["a"] == pytest.approx(-15.0 + 6.0 * (-5 + 0x8000 * 10 / 65535), abs=1e-12)
    assert mm["a"] == pytest.approx(-14.99954, abs=1e-5)
    assert mm["b"] == pytest.approx(0.00068666, abs=1e-8)
    assert mm["c"] == pytest.approx(-15.0 + 6.0 * (-5 + 0xE666 * 10 / 65535), abs=1e-12)
    assert mm["c"] == pytest.approx(9.0, abs=1e-3)  # 0xE666 → 4.000 V


def test_twos_complement_codes_to_mm() -> None:
    # twos-complement: V = int16(raw)·5/32767: 16384 → 2.50008 V; 0xFFFF → −0.00015 V
    reply = rtu("01 03 06 " + regs_hex(16384, 0xFFFF, 32766))
    bus, fake = bus_with([(bytes.fromhex("01 03 00 00 00 03 05 CB"), reply)])
    mm = sensors(bus, encoding="twos-complement").read()
    fake.assert_done()
    assert mm["a"] == pytest.approx(-15 + 6 * 16384 * 5 / 32767, abs=1e-12)
    assert mm["b"] == pytest.approx(-15 + 6 * (-1) * 5 / 32767, abs=1e-12)
    assert mm["c"] == pytest.approx(-15 + 6 * 32766 * 5 / 32767, abs=1e-12)


def test_one_request_spans_lowest_to_highest_channel_fc04() -> None:
    # channels 2, 5, 3 → one FC04 read of registers 2..5 (4 registers)
    reply = rtu("03 04 08 " + regs_hex(0x8000, 0x9000, 0x1234, 0xA000))
    bus, fake = bus_with([(rtu("03 04 00 02 00 04"), reply)])
    channels = {"a": AiChannel(2, HGC1050), "b": AiChannel(5, HGC1050), "c": AiChannel(3, HGC1050)}
    dev = HgcModbusAi(bus, channels, device_id=3, function=4)
    raw = dev.read_raw()
    fake.assert_done()
    assert raw == {"a": 0x8000, "b": 0xA000, "c": 0x9000}


@pytest.mark.parametrize(
    ("encoding", "code", "why"),
    [
        ("offset-binary", 0xFFFF, "top code (5.2 V alarm saturates)"),
        ("offset-binary", 0x0000, "bottom code"),
        ("twos-complement", 0x7FFF, "top code"),
        ("twos-complement", 0x8000, "bottom code"),
    ],
)
def test_channel_at_code_limit_is_out_of_range(encoding: str, code: int, why: str) -> None:
    reply = rtu("01 03 06 " + regs_hex(volts_to_raw(2.5, encoding, (-5, 5)), code, 0x0100))
    bus, fake = bus_with([(bytes.fromhex("01 03 00 00 00 03 05 CB"), reply)])
    dev = sensors(bus, encoding=encoding)
    with pytest.raises(SensorOutOfRange) as exc:
        dev.read()
    fake.assert_done()
    assert exc.value.sensor == "b", why
    assert "sensor b (channel 1" in str(exc.value)
    readings = exc.value.readings
    assert readings["b"] is None
    assert readings["a"] == pytest.approx(0.0, abs=6 * 10 / 65535)


def test_five_volts_on_a_wider_input_range_is_out_of_range() -> None:
    # ±10 V module: 5.2 V (HG-C alarm) reads as a number the module can express
    code = volts_to_raw(5.2, "offset-binary", (-10, 10))
    ok = volts_to_raw(4.99, "offset-binary", (-10, 10))
    reply = rtu("01 03 06 " + regs_hex(ok, ok, code))
    bus, fake = bus_with([(bytes.fromhex("01 03 00 00 00 03 05 CB"), reply)])
    channels = {k: AiChannel(c, HGC1050) for k, c in zip("abc", (0, 1, 2), strict=True)}
    dev = HgcModbusAi(bus, channels, input_range_v=(-10.0, 10.0))
    with pytest.raises(SensorOutOfRange, match=r"sensor c .*5\.200 V"):
        dev.read()
    fake.assert_done()


def test_from_config_uses_presets_and_explicit_overrides() -> None:
    cfg = HgcModbusAiConfig.model_validate(
        {
            "driver": "hgc-modbus-ai",
            "bus": "rs485",
            "device_id": 4,
            "channels": {
                "a": {"channel": 0, "model": "HG-C1100"},
                "b": {"channel": 1, "model": "HG-C1030", "mm_per_volt": 2.5, "sign": -1},
                "c": {"channel": 2, "mm_per_volt": 10.0, "offset_mm": 3.0},
            },
        }
    )
    v = 2.0
    code = volts_to_raw(v, "offset-binary", (-5, 5))
    v_exact = -5 + code * 10 / 65535
    reply = rtu("04 03 06 " + regs_hex(code, code, code))
    bus, fake = bus_with([(rtu("04 03 00 00 00 03"), reply)])
    mm = HgcModbusAi.from_config(cfg, bus).read()
    fake.assert_done()
    assert mm["a"] == pytest.approx(-35 + 14 * v_exact, abs=1e-12)  # ±35 mm → 14 mm/V
    assert mm["b"] == pytest.approx(-(-5 + 2.5 * v_exact), abs=1e-12)
    assert mm["c"] == pytest.approx(3 + 10 * v_exact, abs=1e-12)


# -- counter ------------------------------------------------------------------
def test_word_orders_and_signs() -> None:
    assert counts_from_registers([0x0001, 0x0002], "little") == 0x0002_0001
    assert counts_from_registers([0x0001, 0x0002], "big") == 0x0001_0002
    assert counts_from_registers([0xFFFF, 0xFFFF], "little") == -1
    assert counts_from_registers([0xFFFF, 0xFFFE], "big") == -2
    assert counts_from_registers([0xFFFE, 0xFFFF], "little") == -2
    assert counts_from_registers([0xFFFE, 0x7FFF], "big") == 0xFFFE7FFF - 2**32


def test_little_word_order_counts_to_mm_one_request() -> None:
    # x = 123456 (0x0001E240), y = −1 (wrapped), z = −250000 (0xFFFC2F70)
    x, y, z = 123456, -1, -250000
    lo = lambda v: v & 0xFFFF  # noqa: E731
    hi = lambda v: (v >> 16) & 0xFFFF  # noqa: E731
    reply = rtu("02 04 0C " + regs_hex(lo(x), hi(x), lo(y), hi(y), lo(z), hi(z)))
    bus, fake = bus_with([(rtu("02 04 00 00 00 06"), reply)])
    enc = ModbusCounter(
        bus,
        {"x": 0, "y": 2, "z": 4},
        counts_per_mm=10000,
        device_id=2,
        function=4,
        word_order="little",
    )
    mm = enc.read()
    fake.assert_done()
    assert mm == {
        "x": pytest.approx(12.3456),
        "y": pytest.approx(-0.0001),
        "z": pytest.approx(-25.0),
    }


def test_big_word_order_leadshine_with_gap_between_pairs() -> None:
    # pairs at 10, 14, 12 → one FC03 read of 10..15; big: high word first
    x, y, z = 5_000_000, -7, 2**31 - 1
    words = lambda v: ((v >> 16) & 0xFFFF, v & 0xFFFF)  # noqa: E731
    regs = [*words(x), *words(z), *words(y)]  # registers 10-11 x, 12-13 z, 14-15 y
    reply = rtu("09 03 0C " + regs_hex(*regs))
    bus, fake = bus_with([(rtu("09 03 00 0A 00 06"), reply)])
    cfg = ModbusCounterConfig.model_validate(
        {
            "driver": "modbus-counter",
            "bus": "rs485",
            "device_id": 9,
            "word_order": "big",
            "counts_per_mm": 2000,
            "channels": {"x": {"register": 10}, "y": {"register": 14}, "z": {"register": 12}},
        }
    )
    enc = ModbusCounter.from_config(cfg, bus)
    counts = enc.read_counts()
    fake.assert_done()
    assert counts == {"x": 5_000_000, "y": -7, "z": 2**31 - 1}


def test_counter_wrap_through_zero_reads_negative_mm() -> None:
    reply = rtu("01 03 0C " + regs_hex(0xFFF6, 0xFFFF, 0, 0, 10, 0))  # −10, 0, +10 counts
    bus, fake = bus_with([(rtu("01 03 00 00 00 06"), reply)])
    mm = ModbusCounter(bus, {"x": 0, "y": 2, "z": 4}, counts_per_mm=10000).read()
    fake.assert_done()
    assert mm["x"] == pytest.approx(-0.001) and mm["y"] == 0.0 and mm["z"] == pytest.approx(0.001)


def test_overlapping_counter_registers_are_refused() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=r"x \(registers 0-1\) and y \(from 1\) overlap"):
        ModbusCounterConfig.model_validate(
            {
                "driver": "modbus-counter",
                "bus": "rs485",
                "counts_per_mm": 1000,
                "channels": {"x": {"register": 0}, "y": {"register": 1}, "z": {"register": 4}},
            }
        )
