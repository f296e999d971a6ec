"""Zaber devices on a socket, speaking Zaber's ASCII protocol and moving the physical model.

Written from Zaber's ASCII protocol manual (firmware 7,
https://www.zaber.com/protocol-manual?protocol=ASCII; firmware 6,
https://www.zaber.com/wiki/Manuals/ASCII_Protocol_Manual), not from orthod's
driver. What a client sees, and where it comes from:

- **Line** ("Message Format"): a command starts with ``/`` and ends with CR,
  LF or both; bytes outside a command are ignored. ``/[device] [axis] [id]
  command [data][:CC]``: a missing device is 0 (every device answers, in
  address order), a missing axis is 0 (the whole device). Replies end with
  CR LF.
- **Replies** ("Reply Messages"): ``@DD A [id] FLAG STATUS WARN DATA``;
  ``DD`` the two-digit address, the id echoed when sent, ``OK`` or ``RJ``
  with the reason as data, ``BUSY`` while the addressed axis (any axis, at
  axis 0) moves, the highest-priority warning flag ("Warning Flags":
  faults F before warnings W before notices N; ``--`` none).
- **Checksums** ("Command Checksums"): a command ending ``:CC`` is accepted
  only when its bytes after ``/`` and ``CC`` sum to 0 modulo 256; a message
  whose checksum does not verify is dropped unanswered (the master times
  out and resends). Replies carry one when ``comm.checksum`` is 1.
- **Rejections** ("Reply Data", rejection reasons): an unknown command or
  setting is ``BADCOMMAND``; a target beyond ``limit.min``/``limit.max`` or
  a malformed number ``BADDATA``; an axis the device lacks ``BADAXIS``; a
  message id above 99 ``BADMESSAGEID``; a write of ``pos`` while moving
  ``BUSY``. Settings are per axis here (axis 0 reads or writes every axis).
- **Commands** ("Command Reference"): ``get``/``set`` of ``pos``,
  ``limit.min``, ``limit.max``, ``maxspeed``, ``accel``, ``resolution``,
  ``comm.checksum``; ``move abs N``, ``move rel N`` (to the nearest whole
  microstep within the limits), ``home`` (the axis runs to its home
  sensor and the reference position is established: ``WR``/``WH`` cleared;
  here the sensor is at the model's ``sim.stage.home_mm``, reached at
  ``maxspeed``), ``stop`` (decelerate at ``accel``, keep the position; ``NI`` on
  the interrupted axis), ``estop`` (stop at once, no deceleration; ``NI``),
  ``warnings`` (``NN FL FL…``) and ``warnings clear`` (the same, then the
  clearable flags cleared: every one but ``WR``/``WH``, which only homing
  clears), and the empty command (each device's status).
- **Motion** ("Physical Units", and the ``maxspeed``/``accel`` settings):
  speed [microsteps/s] = maxspeed / 1.6384, acceleration [microsteps/s²] =
  accel × 10000 / 1.6384 (0: infinite); every move is a trapezoid from
  rest to rest on the model's clock (a move sent while moving starts from
  where the axis stands: the blend of a real device is not modelled).
- **Faults**: a stall mid-move (``FS``, stalled and stopped: the axis stands
  where it stalled, ``IDLE``), and a power-up without a reference position
  (``WR``).

The axes are the bench model's x, y, z: three devices on one daisy chain
(``layout="chain"``: devices 1, 2, 3, axis 1) or three axes of one
controller (``layout="controller"``: device 1, axes 1, 2, 3). The microstep
is the physical stage's step (``sim.stage.steps_per_mm``), the limits its
travel, maxspeed and accel its rate and acceleration, in device units. When
every axis is at rest after motion, the carriage's new place is handed to
:meth:`BenchModel.move`, so the rulers show where it went.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from drivers.base import Clock
from sim_backends.bench import BenchModel
from sim_backends.steps import lround
from sim_backends.wire.faults import STREAM_ZABER, FaultDice, WireFaults, ZaberFaults
from sim_backends.wire.grbl.motion import Move
from sim_backends.wire.lines import SocketLine
from sim_backends.wire.loopback import LOOPBACK
from sim_backends.wire.serving import StageServer, WireContext
from sim_backends.wire.ticker import MotionTicker

#: device units (manual, "Physical Units")
VELOCITY_UNITS = 1.6384
ACCEL_MICROSTEPS_S2 = 10000.0 / 1.6384
#: flags in priority order ("Warning Flags": faults, then warnings, then notices)
PRIORITY = ("FF", "FD", "FQ", "FS", "FE", "WL", "WV", "WT", "WR", "WH", "NC", "NI", "NR")
#: flags only homing clears
HOMING_FLAGS = frozenset({"WR", "WH"})
SETTINGS = ("pos", "limit.min", "limit.max", "maxspeed", "accel", "resolution")

Layout = Literal["chain", "controller"]


@dataclass
class EmulatedAxis:
    """One axis's settings (device units) and state."""

    device: int
    number: int
    index: int  # 0, 1, 2: the model's x, y, z
    microstep_mm: float
    limit_min: int
    limit_max: int
    maxspeed: int
    accel: int
    resolution: int
    pos: int
    warnings: set[str] = field(default_factory=set)
    motion: Move | None = None
    target: int = 0
    stall_at: float | None = None  # model time at which the current move stalls

    @property
    def speed_usteps_s(self) -> float:
        return self.maxspeed / VELOCITY_UNITS

    @property
    def accel_usteps_s2(self) -> float:
        return self.accel * ACCEL_MICROSTEPS_S2 if self.accel > 0 else 1e15


class ZaberEmulator(SocketLine):
    """Zaber devices (ASCII) on ``socket://127.0.0.1:PORT`` driving a :class:`BenchModel`.

    ``moves`` counts move commands started (the stall fault's ``stall_at_move``
    is 1-based on it); ``received`` every command line, ``sent`` every reply
    line, in order (for tests). ``faults`` may be reassigned while serving.
    """

    name = "zaber"

    def __init__(
        self,
        model: BenchModel,
        *,
        layout: Layout = "chain",
        clock: Clock | None = None,
        faults: ZaberFaults | None = None,
        seed: int = 0,
        host: str = LOOPBACK,
        port: int = 0,
    ) -> None:
        super().__init__(host=host, port=port)
        self.model = model
        self.layout = layout
        self.clock = clock or model.clock
        self.faults = faults or ZaberFaults()
        self.dice = FaultDice(seed, STREAM_ZABER)
        self.moves = 0
        self.received: list[str] = []
        self.sent: list[str] = []
        self.checksum_replies = False
        self._lock = threading.RLock()
        self._ticker = MotionTicker(self.advance, name="wire-zaber-motion")
        st = model.cfg.stage
        step = 1.0 / st.steps_per_mm
        here = np.asarray(model.commanded, dtype=float)
        self.axes: list[EmulatedAxis] = []
        for i, name in enumerate("xyz"):
            lo, hi = model.travel[name]
            device, number = (i + 1, 1) if layout == "chain" else (1, i + 1)
            self.axes.append(
                EmulatedAxis(
                    device=device,
                    number=number,
                    index=i,
                    microstep_mm=step,
                    limit_min=lround(lo / step),
                    limit_max=lround(hi / step),
                    maxspeed=max(1, round(st.max_rate_mm_min / 60.0 / step * VELOCITY_UNITS)),
                    accel=max(1, round(st.accel_mm_s2 / step / ACCEL_MICROSTEPS_S2)),
                    resolution=64,
                    pos=lround(float(here[i]) / step),
                    warnings={"WR"} if self.faults.unreferenced else set(),
                )
            )
        self.home_usteps = [lround(float(h) / step) for h in st.home_mm]
        self._moved = False  # an axis moved since the model last followed
        self._conn: socket.socket | None = None

    # -- addressing --------------------------------------------------------------
    @property
    def devices(self) -> list[int]:
        return sorted({a.device for a in self.axes})

    def axes_of(self, device: int) -> list[EmulatedAxis]:
        return [a for a in self.axes if a.device == device]

    # -- motion -------------------------------------------------------------------
    def on_start(self) -> None:
        self._ticker.start()

    def on_stop(self) -> None:
        self._ticker.stop()

    def _position(self, ax: EmulatedAxis, now: float) -> int:
        if ax.motion is None:
            return ax.pos
        return lround(float(ax.motion.position(now)[0]))

    def _settle(self, ax: EmulatedAxis, where: int) -> None:
        ax.pos = where
        ax.motion = None
        ax.stall_at = None
        self._moved = True

    def advance(self) -> None:
        """Bring every axis up to ``clock.now()``; the model follows once all are at rest."""
        with self._lock:
            now = self.clock.now()
            for ax in self.axes:
                m = ax.motion
                if m is None:
                    continue
                if ax.stall_at is not None and now >= ax.stall_at:
                    self._settle(ax, lround(float(m.position(ax.stall_at)[0])))
                    ax.warnings.add("FS")
                    continue
                if m.hold_at is not None:
                    if m.hold_complete(now):
                        self._settle(ax, lround(float(m.position(now)[0])))
                    continue
                if now >= m.t0 + m.duration:
                    self._settle(ax, ax.target)
            if self._moved and all(ax.motion is None for ax in self.axes):
                self._moved = False
                q = [0.0, 0.0, 0.0]
                for ax in self.axes:
                    q[ax.index] = ax.pos * ax.microstep_mm
                self.model.move((q[0], q[1], q[2]))

    def _start_move(self, ax: EmulatedAxis, target: int, *, homing: bool = False) -> None:
        now = self.clock.now()
        here = self._position(ax, now)
        if ax.motion is not None:
            ax.warnings.add("NI")  # a new command interrupted the move
        ax.target = target
        ax.stall_at = None
        if target == here:
            self._settle(ax, here)
            return
        ax.motion = Move(
            np.array([float(here)]),
            np.array([float(target)]),
            ax.speed_usteps_s,
            ax.accel_usteps_s2,
            now,
        )
        if homing:
            return
        self.moves += 1
        if self.faults.stall_at_move == self.moves:
            ax.stall_at = now + 0.5 * ax.motion.duration

    def _halt_axis(self, ax: EmulatedAxis, *, emergency: bool) -> None:
        now = self.clock.now()
        m = ax.motion
        if m is None:
            return
        ax.warnings.add("NI")
        if emergency or (m.hold_at is not None and m.hold_complete(now)):
            self._settle(ax, self._position(ax, now))
        elif m.hold_at is None:
            m.hold_at = now  # decelerate at accel from the speed it has
            ax.stall_at = None

    # -- replies -------------------------------------------------------------------
    @staticmethod
    def _flag(warnings: set[str]) -> str:
        for f in PRIORITY:
            if f in warnings:
                return f
        return sorted(warnings)[0] if warnings else "--"

    def _reply(
        self,
        device: int,
        axis: int,
        mid: int | None,
        flag: str,
        data: str,
        axes: list[EmulatedAxis],
    ) -> str:
        busy = any(a.motion is not None for a in axes)
        warn: set[str] = set()
        for a in axes:
            warn |= a.warnings
        head = f"@{device:02d} {axis}" + (f" {mid}" if mid is not None else "")
        text = f"{head} {flag} {'BUSY' if busy else 'IDLE'} {self._flag(warn)} {data}"
        if self.checksum_replies:
            body = text[1:].encode("ascii")
            text += f":{(-sum(body)) & 0xFF:02X}"
        return text

    # -- the line ---------------------------------------------------------------------
    def serve_client(self, conn: socket.socket) -> None:
        with self._lock:
            self._conn = conn
        buf = bytearray()
        on_this_link = 0
        try:
            while True:
                data = self.recv(conn)
                if data is None:
                    return
                for byte in data:
                    if byte in (0x0A, 0x0D):
                        line = buf.decode("ascii", "replace")
                        buf.clear()
                        if not line.startswith("/"):
                            continue  # CR LF: the second footer ends an empty line
                        on_this_link += 1
                        limit = self.faults.disconnect_after_requests
                        if limit is not None and on_this_link > limit:
                            self.drop_client(conn)
                            return
                        for out in self.execute(line):
                            self._send(conn, out)
                    elif byte == 0x2F and buf:  # '/' starts a new command ("Message Format")
                        buf[:] = b"/"
                    else:
                        buf.append(byte)
        finally:
            with self._lock:
                self._conn = None

    def _send(self, conn: socket.socket, text: str) -> None:
        faults = self.faults
        if self.dice.roll(faults.drop_probability):
            return
        if self.dice.roll(faults.corrupt_probability) and len(text) > 4:
            mid = len(text) // 2
            text = text[:mid] + "#" + text[mid + 1 :]
        self.sent.append(text)
        # a client gone mid-reply is normal: the next one finds the devices as they are
        with contextlib.suppress(OSError):
            self.send(conn, (text + "\r\n").encode("ascii"))

    def execute(self, raw: str) -> list[str]:
        """Run one command line (starting with ``/``); the reply lines it brings."""
        self.received.append(raw)
        text = raw.strip()[1:]
        if len(text) >= 3 and text[-3] == ":":
            body, cc = text[:-3], text[-2:]
            try:
                given = int(cc, 16)
            except ValueError:
                return []
            if (sum(body.encode("ascii")) + given) & 0xFF:
                return []  # "Command Checksums": a message that fails its checksum is dropped
            text = body
        tokens = text.split()
        numbers: list[int] = []
        while tokens and tokens[0].isdigit() and len(numbers) < 3:
            numbers.append(int(tokens.pop(0)))
        device = numbers[0] if numbers else 0
        axis = numbers[1] if len(numbers) > 1 else 0
        mid = numbers[2] if len(numbers) > 2 else None
        if mid is not None and mid > 99:
            return [self._reply(device or 1, axis, None, "RJ", "BADMESSAGEID", [])]
        targets = self.devices if device == 0 else [device]
        out: list[str] = []
        with self._lock:
            self.advance()
            for d in targets:
                if d not in self.devices:
                    continue  # no device at that address: silence
                out.append(self._command(d, axis, mid, tokens))
        return out

    def _command(self, device: int, axis: int, mid: int | None, words: list[str]) -> str:
        own = self.axes_of(device)
        if axis == 0:
            scope = own
        else:
            scope = [a for a in own if a.number == axis]
            if not scope:
                return self._reply(device, axis, mid, "RJ", "BADAXIS", own)
        now = self.clock.now()

        def ok(data: str = "0") -> str:
            self.advance()
            return self._reply(device, axis, mid, "OK", data, scope)

        def rj(reason: str) -> str:
            return self._reply(device, axis, mid, "RJ", reason, scope)

        if not words:
            return ok()
        cmd = words[0]
        if cmd == "get" and len(words) == 2:
            key = words[1]
            if key == "comm.checksum":
                return ok(str(int(self.checksum_replies)))
            if key not in SETTINGS:
                return rj("BADCOMMAND")
            values = [
                self._position(a, now) if key == "pos" else getattr(a, key.replace(".", "_"))
                for a in scope
            ]
            return ok(" ".join(str(v) for v in values))
        if cmd == "set" and len(words) == 3:
            key, value = words[1], words[2]
            if key == "comm.checksum":
                if value not in ("0", "1"):
                    return rj("BADDATA")
                self.checksum_replies = value == "1"
                return ok()
            if key not in SETTINGS or (key == "pos" and any(a.motion for a in scope)):
                return rj("BADCOMMAND" if key not in SETTINGS else "BUSY")
            try:
                number = int(value)
            except ValueError:
                return rj("BADDATA")
            for a in scope:
                if key == "pos":
                    a.pos = number
                else:
                    setattr(a, key.replace(".", "_"), number)
            return ok()
        if cmd == "move" and len(words) == 3 and words[1] in ("abs", "rel"):
            try:
                n = int(words[2])
            except ValueError:
                return rj("BADDATA")
            goals = [n if words[1] == "abs" else self._position(a, now) + n for a in scope]
            if any(not a.limit_min <= g <= a.limit_max for a, g in zip(scope, goals, strict=True)):
                return rj("BADDATA")
            for a, g in zip(scope, goals, strict=True):
                self._start_move(a, g)
            return ok()
        if cmd == "home" and len(words) == 1:
            for a in scope:
                home = max(a.limit_min, min(a.limit_max, self.home_usteps[a.index]))
                self._start_move(a, home, homing=True)
                a.warnings -= HOMING_FLAGS  # the reference is established by the cycle
            return ok()
        if cmd in ("stop", "estop") and len(words) == 1:
            for a in scope:
                self._halt_axis(a, emergency=cmd == "estop")
            return ok()
        if cmd == "warnings" and len(words) in (1, 2):
            if len(words) == 2 and words[1] != "clear":
                return rj("BADCOMMAND")
            flags: set[str] = set()
            for a in scope:
                flags |= a.warnings
            listing = sorted(flags, key=lambda f: PRIORITY.index(f) if f in PRIORITY else 99)
            answer = self._reply(
                device, axis, mid, "OK", " ".join([f"{len(listing):02d}", *listing]), scope
            )
            if len(words) == 2:
                for a in scope:
                    a.warnings &= HOMING_FLAGS
            return answer
        return rj("BADCOMMAND")

    # -- for tests -----------------------------------------------------------------
    def positions_usteps(self) -> list[int]:
        """Every axis's position now (x, y, z), microsteps."""
        with self._lock:
            self.advance()
            now = self.clock.now()
            return [self._position(a, now) for a in self.axes]

    def busy(self) -> bool:
        with self._lock:
            self.advance()
            return any(a.motion is not None for a in self.axes)


# -- this controller's row in a simulated bench (sim.stage.controller: zaber) ----------------
def zaber_build(wire: WireContext, port: int) -> ZaberEmulator:
    """The emulator of ``wire``'s stage: its model, clock, faults and ``zaber_layout``."""
    return ZaberEmulator(
        wire.model,
        layout=wire.options.zaber_layout,
        clock=wire.clock,
        faults=wire.faults.zaber,
        seed=wire.seed,
        host=wire.host,
        port=port,
    )


def zaber_section(
    wire: WireContext, server: StageServer
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """(buses, stage): the bench file's ``zaber`` bus and ``stage:`` section of the real
    ``zaber`` driver pointed at ``server`` (docs/reference.md §12)."""
    assert isinstance(server, ZaberEmulator)
    st = wire.sim.stage
    buses: dict[str, dict[str, Any]] = {
        "zaber": {"port": server.url, "baudrate": 115200, "timeout_s": 0.5}
    }
    stage: dict[str, Any] = {
        "driver": "zaber",
        "bus": "zaber",
        "axes": {
            name: {"device": ax.device, "axis": ax.number, "microstep_mm": ax.microstep_mm}
            for name, ax in zip("xyz", server.axes, strict=True)
        },
        "feed_mm_min": st.feed_mm_min,
        "travel_mm": {a: [float(lo), float(hi)] for a, (lo, hi) in st.travel_mm.items()},
        "home_on_start": False,
    }
    return buses, stage


def zaber_faults(server: StageServer, faults: WireFaults) -> None:
    if isinstance(server, ZaberEmulator):
        server.faults = faults.zaber
