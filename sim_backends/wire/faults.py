"""Fault injection for the wire-level simulators: what can go wrong on a line.

The settings are plain pydantic models so that a simulated bench file can
carry them (``sim.wire_faults``) and a test can build or change them at run
time (the simulators read them on every request, so assigning a new value
takes effect on the next frame). The decisions are drawn from one seeded
generator per device, so a run with the same seed sees the same faults at
the same requests.

This module must not import :mod:`sim_backends.config` (that module imports
this one to type its ``wire_faults`` field).
"""

from __future__ import annotations

import threading
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class LinkFaults(_Strict):
    """Faults any device behind a serial line can show."""

    drop_probability: float = Field(
        0.0, ge=0.0, le=1.0, description="chance that a reply is never sent (master times out)"
    )
    corrupt_probability: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="chance that a reply is damaged: Modbus CRC flipped, ASCII line garbled",
    )
    disconnect_after_requests: int | None = Field(
        None,
        ge=0,
        description="the link drops (socket closed, no reply) on the request after this "
        "many on one connection; the next connection gets as many again",
    )


class ModbusFaults(LinkFaults):
    """Faults of one Modbus slave (analog-input or counter module)."""

    busy_probability: float = Field(
        0.0, ge=0.0, le=1.0, description="chance of exception 6 (slave device busy)"
    )


class AnalogInputFaults(ModbusFaults):
    """The analog-input module: link faults plus sensors in alarm."""

    out_of_range: dict[Literal["a", "b", "c"], int] = Field(
        default_factory=dict,
        description="sensor → number of module reads after which its channel sits at the "
        "HG-C alarm level (5.2 V, saturating the ±5 V input); 0: from the start",
    )


class GrblFaults(LinkFaults):
    """The GRBL controller: link faults plus an alarm in the middle of a move."""

    alarm_at_move: int | None = Field(
        None, ge=1, description="the n-th motion command (1-based, per emulator) trips an alarm"
    )
    alarm_code: int = Field(1, ge=1, le=10, description="ALARM:N sent (1: hard limit)")
    homing_fails: bool = Field(
        False, description="$H never finds a switch: ALARM:9, ok, banner, unlock message"
    )


class ZaberFaults(LinkFaults):
    """Zaber devices (ASCII): link faults, a stall mid-move, a power-up without reference."""

    stall_at_move: int | None = Field(
        None, ge=1, description="the n-th move command (1-based, per emulator) stalls halfway (FS)"
    )
    unreferenced: bool = Field(
        False, description="power up without a reference position (WR until homed)"
    )


class KlipperFaults(_Strict):
    """The Klipper host behind Moonraker: a shutdown in the middle of a move."""

    shutdown_at_move: int | None = Field(
        None, ge=1, description="the n-th queued move (1-based) ends half-way in a shutdown"
    )
    shutdown_message: str = Field(
        "MCU 'mcu' shutdown: Timer too close",
        description="the shutdown's reason, as Klipper reports an MCU fault",
    )


class WireFaults(_Strict):
    """Fault injection of every wire-level simulator of one bench."""

    seed: int | None = Field(None, description="default: the bench's sim.seed")
    sensors: AnalogInputFaults = Field(default_factory=AnalogInputFaults)
    encoders: ModbusFaults = Field(default_factory=ModbusFaults)
    dro: LinkFaults = Field(default_factory=LinkFaults)
    grbl: GrblFaults = Field(default_factory=GrblFaults)
    zaber: ZaberFaults = Field(default_factory=ZaberFaults)
    klipper: KlipperFaults = Field(default_factory=KlipperFaults)


class FaultDice:
    """Seeded, thread-safe decisions for one device (one generator per device).

    ``roll(p)`` is True with probability ``p``; with ``p == 0`` nothing is
    drawn, so a fault-free run consumes no randomness.
    """

    def __init__(self, seed: int, stream: int) -> None:
        # One independent stream per device: adding faults to one device must
        # not shift the decisions drawn for another.
        self._rng = np.random.default_rng([seed, stream])
        self._lock = threading.Lock()

    def roll(self, probability: float) -> bool:
        if probability <= 0.0:
            return False
        with self._lock:
            return bool(self._rng.random() < probability)

    def integer(self, low: int, high: int) -> int:
        """A uniform integer in [low, high)."""
        with self._lock:
            return int(self._rng.integers(low, high))


#: stream numbers of :class:`FaultDice`, fixed so that seeds stay reproducible
STREAM_SENSORS = 1
STREAM_ENCODERS = 2
STREAM_DRO = 3
STREAM_GRBL = 4
STREAM_ZABER = 5
