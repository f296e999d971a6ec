"""The emulated GRBL 1.1 board on its serial line: bytes in, real-time bytes and lines acted on.

Written from GRBL 1.1's own documentation and sources (gnea/grbl):
``doc/markdown/interface.md`` (the line protocol, push messages),
``commands.md`` (``$`` commands, real-time bytes), ``jogging.md``, and
``grbl/protocol.c``, ``limits.c``, ``system.c``. What a driver sees, and
where it comes from (the board itself, its motion and states:
:mod:`.machine`):

- **Opening the port** resets nothing (a board without DTR auto-reset, or a
  USB-serial bridge that does not pulse it): no banner unless
  ``reset_on_open`` (an Arduino that reboots on open: banner after
  ``BOOT_S``). Whatever was moving keeps moving for the new client.
- **Lines**: one ``ok`` or ``error:N`` per line (interface.md); ``ok`` to a
  motion line once planned (15-block planner), not when it ends; ``G4`` is
  a buffer sync (ok after the motion before it and the dwell). CR and LF
  each end a line. The G-code subset and its errors:
  :mod:`sim_backends.wire.gcode`.
- **Real-time bytes** act at once, even mid-line (commands.md): ``?``,
  ``!``, ``~``, 0x18, 0x85, and the overrides 0x90–0x9D (:mod:`.machine`).
  In a critical alarm only 0x18 is heard, and only once GRBL has said
  ``[MSG:Reset to continue]`` (report.c's 500 ms, :mod:`.machine`).
- **Soft limits** (limits.c ``limits_soft_check``, system.c
  ``system_check_travel_limits``): with ``$20=1`` the machine space is
  [−``$13x``, 0] per axis (GRBL stores max travel negative); a G-code target
  outside it is ``ALARM:2`` (GRBL feed-holds first if moving, so the position
  is kept; here the carriage stops where it stands); a jog target outside it
  is ``error:15``. ``$20=1`` needs ``$22=1`` (``error:10``).
- **Homing** ``$H`` (system.c, limits.c ``limits_go_home``): only Idle or
  Alarm (``error:8`` otherwise), ``error:5`` with ``$22=0``; state ``Home``;
  ok when done. The switches are at machine 0 (positive homing direction,
  ``$23=0``) and GRBL then sets MPos to −``$27`` (the pull-off) on each axis;
  without soft limits the board's switches sit at ``sim.stage.home_mm`` (the
  model's home) instead, so positive travel stays usable. The homing-failure
  fault gives what GRBL prints when a switch is not found: ``ALARM:9``,
  ``ok`` (the ``$H`` line's status after mc_reset), the banner, the unlock
  message.
- **System commands** (system.c): ``$$`` (``error:8`` in a cycle or hold),
  ``$X`` (``[MSG:Caution: Unlocked]`` in Alarm), ``$G``, ``$#``, ``$I``,
  ``$N``, ``$x=value`` (changes the setting), ``$J=`` (jogging.md).
"""

from __future__ import annotations

import contextlib
import queue
import socket
import threading
import time

import numpy as np

from drivers.base import Clock
from sim_backends.bench import BenchModel
from sim_backends.wire.faults import STREAM_GRBL, FaultDice, GrblFaults
from sim_backends.wire.gcode import GcodeError, Modal, apply, clean_line, parse_block
from sim_backends.wire.grbl.board import (
    ALARM_HOMING_APPROACH,
    ALARM_SOFT_LIMIT,
    BANNER,
    BOOT_S,
    ERR_INVALID_STATEMENT,
    ERR_JOG_TRAVEL,
    ERR_LOCKED,
    ERR_NOT_IDLE,
    ERR_SETTING_DISABLED,
    ERR_SOFT_LIMIT_NEEDS_HOMING,
    PLANNER_BLOCKS,
    UNLOCK_MSG,
    VERSION,
    BoardSettings,
    format_setting,
)
from sim_backends.wire.grbl.machine import GrblMachine
from sim_backends.wire.grbl.motion import Move
from sim_backends.wire.lines import SocketLine
from sim_backends.wire.loopback import LOOPBACK


class GrblEmulator(GrblMachine, SocketLine):
    """GRBL 1.1 on ``socket://127.0.0.1:PORT`` driving a :class:`BenchModel`.

    ``moves`` counts motion blocks started (the alarm fault's ``alarm_at_move``
    is 1-based on it); ``lines`` the lines received; ``resets`` the soft
    resets; ``sent`` every line pushed to the client, in order, and ``realtime``
    every real-time byte but ``?`` with the state it found (for tests).
    ``faults`` may be reassigned while serving.
    """

    name = "grbl"

    def __init__(
        self,
        model: BenchModel,
        *,
        settings: BoardSettings | None = None,
        faults: GrblFaults | None = None,
        clock: Clock | None = None,
        seed: int = 0,
        host: str = LOOPBACK,
        port: int = 0,
    ) -> None:
        SocketLine.__init__(self, host=host, port=port)
        GrblMachine.__init__(
            self, model, settings or BoardSettings(), faults or GrblFaults(), clock or model.clock
        )
        self.dice = FaultDice(seed, STREAM_GRBL)
        self.lines = 0
        #: every real-time byte but '?' received, with the state it found (for tests)
        self.realtime: list[tuple[int, str]] = []
        self._conn: socket.socket | None = None

    # -- life cycle --------------------------------------------------------------
    def on_start(self) -> None:
        self.start_motion()

    def on_stop(self) -> None:
        self.stop_motion()

    # -- output ------------------------------------------------------------------
    def _deliver(self, lines: tuple[str, ...]) -> None:
        conn = self._conn
        if conn is None:
            return
        data = "".join(line + "\r\n" for line in lines).encode("ascii")
        # A client gone mid-reply is normal: the next one finds the board as it is.
        with contextlib.suppress(OSError):
            self.send(conn, data)

    def _reply(self, text: str) -> None:
        """The answer to one line, through the link's faults."""
        faults = self.faults
        if self.dice.roll(faults.drop_probability):
            return
        if self.dice.roll(faults.corrupt_probability) and text:
            mid = len(text) // 2
            text = text[:mid] + "#" + text[mid + 1 :]
        self._push(text)

    def _realtime(self, byte: int) -> None:
        if byte != 0x3F:
            with self._lock:
                self.realtime.append((byte, self.state_name()))
        if byte == 0x3F:  # ?
            with self._lock:
                silent = self._critical
            if not silent:  # in a critical alarm GRBL loops waiting for a reset
                self._push(self.status_report())
        elif byte == 0x18:
            self.soft_reset()
        elif self._critical:
            return
        elif 0x90 <= byte <= 0x9D:  # feed, rapid, spindle overrides
            self.override(byte)
        elif byte == 0x21:  # !
            self._feed_hold()
        elif byte == 0x7E:  # ~
            self._cycle_start()
        elif byte == 0x85:  # jog cancel
            with self._lock:
                blk = self._planner[0] if self._planner else None
                if blk is not None and blk.jog and blk.hold_at is None:
                    blk.hold_at = self.clock.now()

    # -- connection --------------------------------------------------------------
    def serve_client(self, conn: socket.socket) -> None:
        with self._lock:
            self._conn = conn
        if self.board.reset_on_open:
            # DTR pulses reset: the board reboots (its step counters kept, so its
            # machine coordinates stay the model's) and speaks once booted.
            time.sleep(BOOT_S)
            self.soft_reset(reboot=True)
        lines: queue.Queue[tuple[int, str] | None] = queue.Queue()
        worker = threading.Thread(
            target=self._line_loop, args=(lines,), name="wire-grbl-lines", daemon=True
        )
        worker.start()
        buf = bytearray()
        on_this_link = 0
        try:
            while True:
                data = self.recv(conn)
                if data is None:
                    return
                for byte in data:
                    if byte in (0x3F, 0x21, 0x7E, 0x18) or byte >= 0x80:
                        resets = self.resets
                        self._realtime(byte)
                        if byte == 0x18 and self.resets > resets:
                            buf.clear()  # a reset acted on flushes the serial buffer
                        continue
                    if byte in (0x0A, 0x0D):
                        # Like GRBL, CR and LF each end a line: CR LF is two lines
                        # (the second empty, answered ok).
                        text = buf.decode("ascii", "replace")
                        buf.clear()
                        on_this_link += 1
                        limit = self.faults.disconnect_after_requests
                        if limit is not None and on_this_link > limit:
                            self.drop_client(conn)
                            return
                        with self._lock:
                            gen = self._generation
                        lines.put((gen, text))
                    else:
                        buf.append(byte)
        finally:
            lines.put(None)
            worker.join(2.0)
            with self._lock:
                self._conn = None

    def _line_loop(self, lines: queue.Queue[tuple[int, str] | None]) -> None:
        while True:
            item = lines.get()
            if item is None:
                return
            generation, text = item
            # A critical alarm blocks the line processing until a reset, which
            # flushes the serial buffer: lines received before it are gone.
            while True:
                with self._lock:
                    stale = generation != self._generation
                    blocked = self._critical
                if stale or not blocked or self.stopping:
                    break
                time.sleep(0.002)
            if stale or self.stopping:
                continue
            self.lines += 1
            answer = self.execute_line(text, generation)
            if answer is not None:
                self._reply(answer)

    def _wait_block(self, blk: Move, generation: int) -> bool:
        """Wait (polling the clock) until ``blk`` is done; False if a reset or stop came."""
        while not blk.done_event.is_set():
            self.advance()
            if blk.done_event.wait(0.002):
                break
            if self.stopping:
                return False
        with self._lock:
            return generation == self._generation

    # -- line protocol -----------------------------------------------------------
    def execute_line(self, raw: str, generation: int | None = None) -> str | None:
        """Run one line; returns ``ok``/``error:N`` (None when an alarm answered it)."""
        if generation is None:
            with self._lock:
                generation = self._generation
        line = clean_line(raw)
        if not line:
            return "ok"
        if line.startswith("$"):
            return self._system_command(line, generation)
        with self._lock:
            if self._alarm:
                return f"error:{ERR_LOCKED}"
        return self._gcode(line, jog=False, generation=generation)

    def _idle_or_alarm(self) -> bool:
        with self._lock:
            self.advance()
            return not self._planner and not self._idle_hold

    def _system_command(self, line: str, generation: int) -> str | None:
        if line == "$":
            self._push("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
            return "ok"
        if line.startswith("$J="):
            with self._lock:
                if self._alarm:
                    return f"error:{ERR_LOCKED}"
            return self._gcode(line[3:], jog=True, generation=generation)
        if line == "$$":
            with self._lock:
                state = self.state_name()
            if state.startswith(("Run", "Hold")):
                return f"error:{ERR_NOT_IDLE}"  # system.c: takes too long to print
            self._push(*(f"${k}={format_setting(k, v)}" for k, v in sorted(self.values.items())))
            return "ok"
        if line == "$X":
            with self._lock:
                if self._alarm:
                    self._alarm = False
                    self._push("[MSG:Caution: Unlocked]")
            return "ok"
        if line == "$G":
            m = self.modal
            dist = "G90" if m.absolute else "G91"
            units = "G20" if m.inches else "G21"
            self._push(
                f"[GC:G{m.motion} G54 G17 {units} {dist} G94 M5 M9 T0 F{m.feed_mm_min or 0:g} S0]"
            )
            return "ok"
        if not self._idle_or_alarm():
            return f"error:{ERR_NOT_IDLE}"
        if line == "$H":
            return self._home(generation)
        if line == "$#":
            zero = "0.000,0.000,0.000"
            g92 = ",".join(f"{v:.3f}" for v in self.wco)
            self._push(
                *(f"[G{n}:{zero}]" for n in range(54, 60)),
                f"[G28:{zero}]",
                f"[G30:{zero}]",
                f"[G92:{g92}]",
                "[TLO:0.000]",
                "[PRB:0.000,0.000,0.000:0]",
            )
            return "ok"
        if line == "$I":
            self._push(f"[VER:{VERSION}.20190825:]", "[OPT:V,15,128]")
            return "ok"
        if line == "$N":
            self._push("$N0=", "$N1=")
            return "ok"
        if line.startswith("$") and "=" in line:
            key, _, value = line[1:].partition("=")
            try:
                n, v = int(key), float(value)
            except ValueError:
                return f"error:{ERR_INVALID_STATEMENT}"
            if n not in self.values:
                return f"error:{ERR_INVALID_STATEMENT}"
            if n == 20 and v and not self.values[22]:
                return f"error:{ERR_SOFT_LIMIT_NEEDS_HOMING}"
            if n in (100, 101, 102, 110, 111, 112, 120, 121, 122) and v <= 0:
                return "error:4"
            with self._lock:  # step counters stay; at a new $10x they mean other mm
                self.values[n] = v
            return "ok"
        return f"error:{ERR_INVALID_STATEMENT}"

    def _home(self, generation: int) -> str | None:
        if not self.values[22]:
            return f"error:{ERR_SETTING_DISABLED}"
        with self._lock:
            if self.values[20]:
                # switches at machine 0, then MPos = −$27 (limits.c, positive direction)
                target = np.full(3, -abs(float(self.values[27])))
            else:
                target = self.home_mm.copy()
            fail = self.faults.homing_fails
            self._homing = True
            self._pins = ""
            self._pin_side = {}
            now = self.clock.now()
            seek = max(float(self.values[25]), 1e-6) / 60.0
            accel = float(self._axis(120).min())
            if fail:
                # the switch is never found: GRBL searches 1.5 × $13x, then gives up
                blk = Move(self.mpos, self.mpos, seek, accel, now, "homefail")
                blk.duration = 1.5 * float(np.abs(self._axis(130)).max()) / seek
            else:
                blk = Move(self.mpos, target, seek, accel, now, "home")
            self._planner.append(blk)
            self._start(blk, now)
        if not self._wait_block(blk, generation):
            return None
        if fail:
            with self._lock:
                self._homing = False
                self._alarm = True
                self._push(f"ALARM:{ALARM_HOMING_APPROACH}", "ok")
                self._generation += 1
                self.resets += 1
                self.modal = Modal()
                self._push("", BANNER, UNLOCK_MSG)
            return None
        return "ok"

    def _gcode(self, line: str, *, jog: bool, generation: int) -> str | None:
        try:
            blk = parse_block(line, self.modal, jog=jog)
        except GcodeError as exc:
            return f"error:{exc.code}"
        if not jog:
            apply(blk, self.modal)
        if blk.set_offset:
            with self._lock:
                self.advance()
                # against the parser's position: the end of what is planned (gcode.c)
                here = self._planner[-1].target if self._planner else self.mpos
                for i, value in blk.axes.items():
                    self.wco[i] = here[i] - value
                self._reports_before_wco = 0  # a new offset shows on the next report
            return "ok"
        if blk.clear_offset:
            with self._lock:
                self.wco[:] = 0.0
                self._reports_before_wco = 0  # a new offset shows on the next report
            return "ok"
        if blk.dwell_s is not None:
            with self._lock:
                now = self.clock.now()
                base = self._planner[-1].target if self._planner else self.mpos
                dwell = Move(base, base, 1.0, 1.0, now, "dwell", dwell_s=blk.dwell_s)
                self._planner.append(dwell)
                if len(self._planner) == 1:
                    self._start(dwell, now)
            return "ok" if self._wait_block(dwell, generation) else None
        if not blk.axes:
            return "ok"
        with self._lock:
            base = self._planner[-1].target if self._planner else self.mpos
            target = np.array(base, dtype=float)
            offset = np.zeros(3) if blk.machine else self.wco
            for i, value in blk.axes.items():
                target[i] = value + offset[i] if blk.absolute else target[i] + value
            # planner.c: whole steps
            target = self._to_steps(target) / self._axis(100)
            delta = target - base
            rapid = self._limited(self._axis(110), delta)
            rate = rapid if blk.motion == 0 else min(float(blk.feed_mm_min or 0), rapid)
            accel = self._limited(self._axis(120), delta)
            box = self.soft_box()
            if box is not None and not (
                np.all(target >= box[:, 0] - 1e-9) and np.all(target <= box[:, 1] + 1e-9)
            ):
                if jog:
                    return f"error:{ERR_JOG_TRAVEL}"
                # A soft-limit violation is a critical alarm, not an error; GRBL
                # holds first when moving, so the position is kept.
                if self._planner:
                    self._settle(self._position_now())
                self._raise_alarm(ALARM_SOFT_LIMIT, hold_ok=True)
                return None
        # Wait for room in the planner, as GRBL holds back its ok when the buffer is full.
        while True:
            with self._lock:
                if generation != self._generation:
                    return None
                self.advance()
                if len(self._planner) < PLANNER_BLOCKS:
                    now = self.clock.now()
                    move = Move(base, target, rate / 60.0, accel, now, jog=jog)
                    move.rapid, move.rapid_mm_s = blk.motion == 0, rapid / 60.0
                    self._planner.append(move)
                    if len(self._planner) == 1:
                        self._start(move, now)
                    return "ok"
            time.sleep(0.002)
            if self.stopping:
                return None
