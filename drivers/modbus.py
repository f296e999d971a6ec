"""Modbus RTU master: read holding (FC03) and input (FC04) registers.

pymodbus (pinned 3.16) is the Modbus stack: its PDU classes encode the
request and decode the register payload, its RTU framer adds the device id
and the CRC-16. How the bytes move is :class:`drivers.bus.Bus`'s job: the
reply length of a register read is known in advance (5 + 2·count bytes, or
5 for an exception), so it is read with ``read(n)`` under a deadline rather
than through pymodbus's byte-polling serial client.

Reply validation, in wire order: device id echo, function echo (or
function | 0x80 + exception code), byte count, CRC. A bad CRC or a garbled
header is a :class:`FrameError` (transient: retried); a well-framed reply
that answers something else is a :class:`ProtocolError`; an exception reply
is a :class:`ModbusExceptionError` (code 6, busy, is transient).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymodbus.framer import FramerRTU
from pymodbus.pdu import DecodePDU
from pymodbus.pdu.register_message import (
    ReadHoldingRegistersRequest,
    ReadHoldingRegistersResponse,
    ReadInputRegistersRequest,
    ReadInputRegistersResponse,
)

from drivers.bus import Bus, expect_bytes
from drivers.errors import DeviceTimeout, FrameError, ModbusExceptionError, ProtocolError

READ_HOLDING_REGISTERS = 3
READ_INPUT_REGISTERS = 4
MAX_READ_COUNT = 125  # Modbus application protocol limit for FC03/FC04

_REQUESTS = {3: ReadHoldingRegistersRequest, 4: ReadInputRegistersRequest}
_RESPONSES = {3: ReadHoldingRegistersResponse, 4: ReadInputRegistersResponse}
# The framer needs a decoder only to parse incoming frames; we use it to build.
_FRAMER = FramerRTU(DecodePDU(is_server=False))


def crc16(data: bytes) -> bytes:
    """CRC-16/Modbus of ``data`` as the two bytes sent on the wire (low byte first)."""
    return FramerRTU.compute_CRC(data).to_bytes(2, "big")


def read_request_frame(device_id: int, function: int, address: int, count: int) -> bytes:
    """The complete RTU frame (id, function, address, count, CRC) of a register read."""
    if function not in _REQUESTS:
        raise ValueError(f"function {function}: only 3 and 4 read registers")
    if not 1 <= count <= MAX_READ_COUNT:
        raise ValueError(f"count {count}: 1..{MAX_READ_COUNT} registers per request")
    pdu = _REQUESTS[function](dev_id=device_id, address=address, count=count)
    return _FRAMER.buildFrame(pdu)


@dataclass(frozen=True)
class RegisterRead:
    """One register read request, prebuilt: the frame never changes between samples."""

    device_id: int
    function: int
    address: int
    count: int

    @property
    def frame(self) -> bytes:
        return read_request_frame(self.device_id, self.function, self.address, self.count)

    @property
    def reply_length(self) -> int:
        return 5 + 2 * self.count

    def describe(self) -> str:
        return f"FC{self.function:02d} id={self.device_id} addr={self.address} count={self.count}"


def parse_read_reply(frame: bytes, req: RegisterRead) -> list[int]:
    """Validate a complete reply frame to ``req`` and return its registers (uint16).

    Raises FrameError (bad CRC), ModbusExceptionError, ProtocolError (wrong
    echo or byte count under a good CRC).
    """
    body, crc = frame[:-2], frame[-2:]
    if len(frame) < 5 or crc16(body) != crc:
        raise FrameError(f"bad CRC in reply {frame.hex(' ')}")
    dev, func = frame[0], frame[1]
    if dev != req.device_id:
        raise ProtocolError(f"reply from device id {dev}, expected {req.device_id}")
    if func == req.function | 0x80:
        raise ModbusExceptionError(frame[2])
    if func != req.function:
        raise ProtocolError(f"reply has function {func}, expected {req.function}")
    if frame[2] != 2 * req.count or len(frame) != req.reply_length:
        raise ProtocolError(f"reply carries {frame[2]} data bytes, expected {2 * req.count}")
    pdu = _RESPONSES[req.function]()
    pdu.decode(frame[2:-2])
    return list(pdu.registers)


def _read_reply(bus: Bus, req: RegisterRead, device: str) -> list[int]:
    """Read exactly one reply frame off the bus and validate it."""
    started = time.monotonic()
    # The first 3 bytes (id, function, byte count or exception code) say how
    # long the frame is: 5 bytes for an exception, 5 + byte count otherwise.
    head = bus.read_exact(3, bus.timeout_s, device=device)
    if not head:
        bus.log_rx(b"", device=device, note="no reply")
        raise DeviceTimeout(f"no reply within {bus.timeout_s:g} s")
    head = expect_bytes(bus, 3, started, head, device=device)
    func = head[1]
    if func == req.function | 0x80:
        length = 5
    elif func == req.function:
        length = 5 + head[2]
    else:
        # Unknown function: the length is unknowable. Drop what follows so the
        # next attempt starts clean; a garbled header is line noise (transient).
        rest = bus.read_exact(256, bus.rest_timeout_s(32, started), device=device)
        bus.log_rx(head + rest, device=device, note="garbled header")
        raise FrameError(f"garbled reply header {head.hex(' ')}")
    frame = expect_bytes(bus, length, started, head, device=device)
    try:
        registers = parse_read_reply(frame, req)
    except FrameError:
        bus.log_rx(frame, device=device, note="bad CRC")
        raise
    bus.log_rx(frame, device=device)
    return registers


class ModbusRtuMaster:
    """Register reads from one slave (``device_id``) on a shared RS-485 bus."""

    def __init__(self, bus: Bus, device_id: int, *, name: str) -> None:
        self.bus = bus
        self.device_id = device_id
        self.name = name
        self._frames: dict[RegisterRead, bytes] = {}

    def read_registers(self, function: int, address: int, count: int) -> list[int]:
        """``count`` 16-bit registers from ``address`` (FC03 or FC04), unsigned."""
        req = RegisterRead(self.device_id, function, address, count)
        frame = self._frames.get(req)
        if frame is None:
            frame = self._frames[req] = req.frame
        return self.bus.request(
            frame,
            lambda bus: _read_reply(bus, req, self.name),
            device=self.name,
            describe=req.describe(),
        )
