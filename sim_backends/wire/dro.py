"""A DRO readout box on a socket: send ``R``, get ``X+123.4567 Y-0.1230 Z+5.0000`` + LF.

Each ``R`` byte is one request (a box answers every ``R`` it sees; CR, LF
and anything else are ignored, as such boxes do). Positions are the
encoder readings of the physical model at the moment of the request, with
``decimals`` digits after the point (the box's resolution setting: 4 for
0.1 µm, 3 for 1 µm).
"""

from __future__ import annotations

import math
import socket

from drivers.base import AXES
from sim_backends.bench import BenchModel
from sim_backends.wire.faults import STREAM_DRO, FaultDice, LinkFaults
from sim_backends.wire.lines import SocketLine
from sim_backends.wire.loopback import LOOPBACK


def decimals_for(resolution_mm: float) -> int:
    """Digits after the point that show a resolution (0.0001 mm → 4)."""
    return max(0, math.ceil(-math.log10(resolution_mm) - 1e-9))


def format_reading(position_mm: tuple[float, float, float], decimals: int) -> bytes:
    """The box's reply line for positions in mm, e.g. ``b"X+1.0000 Y-0.1230 Z+5.0000\\n"``."""
    fields = [
        f"{axis.upper()}{value:+.{decimals}f}"
        for axis, value in zip(AXES, position_mm, strict=True)
    ]
    return (" ".join(fields) + "\n").encode("ascii")


class DroEmulator(SocketLine):
    """The DRO ASCII box on ``socket://127.0.0.1:PORT``."""

    name = "dro"

    def __init__(
        self,
        model: BenchModel,
        *,
        decimals: int | None = None,
        faults: LinkFaults | None = None,
        seed: int = 0,
        host: str = LOOPBACK,
        port: int = 0,
    ) -> None:
        super().__init__(host=host, port=port)
        self.model = model
        self.decimals = (
            decimals_for(model.cfg.encoders.resolution_mm) if decimals is None else decimals
        )
        self.faults = faults or LinkFaults()
        self.dice = FaultDice(seed, STREAM_DRO)
        self.requests = 0
        self.dropped = 0
        self.corrupted = 0
        self.disconnects = 0

    def reply(self) -> bytes:
        mm = self.model.read_encoders_mm()
        return format_reading((float(mm[0]), float(mm[1]), float(mm[2])), self.decimals)

    def serve_client(self, conn: socket.socket) -> None:
        on_this_link = 0
        while True:
            data = self.recv(conn)
            if data is None:
                return
            for _ in range(data.count(b"R")):
                self.requests += 1
                on_this_link += 1
                faults = self.faults
                limit = faults.disconnect_after_requests
                if limit is not None and on_this_link > limit:
                    self.disconnects += 1
                    self.drop_client(conn)
                    return
                if self.dice.roll(faults.drop_probability):
                    self.dropped += 1
                    continue
                line = self.reply()
                if self.dice.roll(faults.corrupt_probability):
                    # Line noise: one character (never the LF) is garbled.
                    self.corrupted += 1
                    pos = self.dice.integer(0, len(line) - 1)
                    line = line[:pos] + b"?" + line[pos + 1 :]
                self.send(conn, line)
