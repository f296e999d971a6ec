"""Modbus RTU frames for protocol tests, built independently of the code under test."""

from __future__ import annotations


def crc(body: bytes) -> bytes:
    """Bitwise CRC-16/Modbus (poly 0xA001 reflected, init 0xFFFF), low byte first.

    Written from the spec, independent of the table-driven one in pymodbus.
    """
    reg = 0xFFFF
    for b in body:
        reg ^= b
        for _ in range(8):
            reg = (reg >> 1) ^ 0xA001 if reg & 1 else reg >> 1
    return bytes([reg & 0xFF, reg >> 8])


def rtu(hexstr: str) -> bytes:
    """A frame from its hex body, CRC appended."""
    body = bytes.fromhex(hexstr)
    return body + crc(body)
