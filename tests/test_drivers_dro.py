"""Byte-exact tests of the DRO ASCII readout driver."""

from __future__ import annotations

import pytest
from fake_transport import FakeTransport, fake_bus

from drivers.dro import DroAscii, parse_dro_line
from drivers.errors import DeviceTimeout, ProtocolError


def dro_with(steps, retries: int = 0, events: list | None = None) -> tuple[DroAscii, FakeTransport]:
    bus, fake = fake_bus("dro", steps, retries=retries, events=events)
    return DroAscii(bus), fake


def test_four_decimals() -> None:
    dro, fake = dro_with([(b"R", b"X+123.4567 Y-0.1230 Z+5.0000\n")])
    assert dro.read() == {"x": 123.4567, "y": -0.123, "z": 5.0}
    fake.assert_done()


def test_three_decimals_with_crlf() -> None:
    dro, fake = dro_with([(b"R", b"X-12.345 Y+0.007 Z+250.000\r\n")])
    assert dro.read() == {"x": -12.345, "y": 0.007, "z": 250.0}
    fake.assert_done()


def test_integers_and_any_decimals_parse() -> None:
    assert parse_dro_line(b"X+1 Y-2.5 Z+0.123456\n") == {"x": 1.0, "y": -2.5, "z": 0.123456}


@pytest.mark.parametrize(
    "line",
    [
        b"X+1.0000 Y-2.0000\n",  # an axis missing
        b"X+1.0000 Y- Z+3.0000\n",  # a value without digits
        b"X+1.0000 Y-2.0000 Z+3.0000 W+1.0\n",  # extra field
        b"X+1.0.00 Y-2.0000 Z+3.0000\n",
        b"\n",
        b"X+1\xff000 Y-2.0000 Z+3.0000\n",
    ],
)
def test_malformed_lines_are_errors_never_zeros(line: bytes) -> None:
    dro, fake = dro_with([(b"R", line)])
    with pytest.raises(ProtocolError) as exc:
        dro.read()
    fake.assert_done()
    assert "'encoders'" in str(exc.value) and "'dro'" in str(exc.value)


def test_partial_line_is_an_error_and_retried() -> None:
    events: list = []
    dro, fake = dro_with(
        [(b"R", b"X+1.0000 Y-2.00"), (b"R", b"X+1.0000 Y-2.0000 Z+3.0000\n")],
        retries=1,
        events=events,
    )
    assert dro.read() == {"x": 1.0, "y": -2.0, "z": 3.0}
    fake.assert_done()
    assert events[0]["error"] == "ProtocolError" and "partial line" in events[0]["message"]


def test_partial_line_every_time_fails() -> None:
    dro, fake = dro_with([(b"R", b"X+1.0000 Y-2.00")] * 2, retries=1)
    with pytest.raises(ProtocolError, match=r"partial line .*after 2 attempts"):
        dro.read()
    fake.assert_done()


def test_silence_is_a_timeout() -> None:
    dro, fake = dro_with([(b"R", b"")])
    with pytest.raises(DeviceTimeout, match=r"no reply within 0.05 s"):
        dro.read()
    fake.assert_done()
