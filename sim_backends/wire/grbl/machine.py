"""The emulated GRBL 1.1 board without its link: steps, planner, states, resets, alarms.

Written from GRBL 1.1's own documentation and sources (gnea/grbl):

- **Status report** (report.c, ``report_realtime_status``):
  ``<State|MPos:x,y,z|FS:speed,0[|Pn:…][|WCO:…][|Ov:…]>``, MPos to 3
  decimals, or WPos = MPos − WCO when ``$10`` bit 0 is clear; ``WCO:`` in
  the first report after a reset and then every 10 reports (30 while busy),
  ``Ov:100,100,100`` in the report after a ``WCO:`` and then every 10 (20
  busy); ``Pn:`` lists triggered limit inputs (a hard limit leaves its switch
  pressed until homing). FS is the real-time speed (mm/min).
- **Steps** (planner.c, ``plan_buffer_line``: ``lround(target·steps/mm)``):
  every target is rounded to whole steps of ``$100``–``$102``; MPos is the
  step count over steps/mm, so ``X21.35`` at 250 steps/mm ends at 21.352.
- **Rate and acceleration** (planner.c, ``limit_value_by_axis_maximum``): F
  is clamped so that no axis exceeds its ``$11x``; G0 runs at that limit;
  acceleration along the move is limited by ``$12x`` the same way. Each
  block is a trapezoid from rest to rest (:class:`~.motion.Move`).
- **Feed hold** ``!`` (protocol.c, ``protocol_exec_rt_system``): in a cycle
  the carriage decelerates at the block's acceleration (``Hold:1``), then
  stands (``Hold:0``, "hold complete"); ``!`` while Idle is ``Hold:0`` at
  once; ``~`` resumes only a complete hold; during a jog, a hold is a jog
  cancel (decelerate, flush, Idle). Ignored in Alarm and during homing.
- **Soft reset** 0x18 (motion_control.c, ``mc_reset``): stops the steppers
  where they are. ``ALARM:3`` only when motion was running or still
  decelerating (Run, Jog, Hold:1); ``ALARM:6`` during homing; a reset at
  Hold:0 or Idle keeps the position and raises nothing. Then the banner
  ``\\r\\nGrbl 1.1h ['$' for help]`` (report.c, ``report_init_message``),
  the parser modes reset (gc_init), and, when in Alarm,
  ``[MSG:'$H'|'$X' to unlock]`` (protocol.c, start of
  ``protocol_main_loop``: an alarm survives a reset).
- **Critical alarms** (protocol.c ``protocol_exec_rt_system``: ``ALARM:1``
  hard limit, ``ALARM:2`` soft limit): ``ALARM:N``, then report.c's
  ``report_alarm_message`` waits 500 ms (``delay_ms(500)``, wall time:
  :data:`~.board.ALARM_REPORT_DELAY_S`), then ``[MSG:Reset to continue]``,
  and protocol.c clears any reset received meanwhile
  (``system_clear_exec_state_flag(EXEC_RESET)``): a 0x18 sent within those
  500 ms is discarded (counted in ``discarded_resets``) and GRBL goes on
  waiting. It blocks in a loop until a reset: no ``?`` answered, no line
  executed (lines sent meanwhile are flushed by the reset). A soft-limit
  alarm raised while planning a line holds that line's ``ok`` back until the
  reset: the late ``ok`` comes after the reset, before the banner.
- **Limit switches** (limits.c, the limit pin-change interrupt; report.c's
  ``Pn:``): a hard limit (the ``alarm_at_move`` fault with ``alarm_code: 1``)
  leaves its switch pressed: ``Pn:X`` (the axis that hit it) in every status
  report until it lets go. After a reset with a switch pressed GRBL says
  ``[MSG:Check Limits]`` and stays in Alarm (protocol.c, config.h's default
  ``CHECK_LIMITS_AT_INIT``). The interrupt fires on either edge and stock
  GRBL (no ``HARD_LIMIT_FORCE_STATE_CHECK``) does not look at the pin: a move
  that carries the carriage :data:`~.board.SWITCH_RELEASE_MM` off the switch
  releases it and trips ``ALARM:1`` again (a reset in motion, the position
  lost). Homing clears the switches (``$H`` ignores them while it runs).
- **Overrides** (config.h ``CMD_FEED_OVR_*``, ``CMD_RAPID_OVR_*``,
  ``CMD_SPINDLE_OVR_*``; protocol.c): 0x90 feed 100 %, 0x91/0x92 ±10 %,
  0x93/0x94 ±1 %, within [10, 200] %; 0x95/0x96/0x97 rapids 100/50/25 %;
  0x99–0x9D the spindle's (kept, nothing spins). A change is reported at once:
  the next status report carries ``Ov:feed,rapid,spindle`` (report.c sets
  ``report_ovr_counter`` to 0). Its effect on motion: :mod:`.motion`.
- **Power-up** (main.c ``HOMING_INIT_LOCK``): in Alarm when ``$22=1``.

Positions: the model (:class:`~sim_backends.bench.BenchModel`) is the one
physical truth; the board's machine coordinates are the model's stage
coordinates (it powers up believing it is where the model's carriage is).
When a block ends, or motion is stopped part-way, the carriage's new place
is handed to :meth:`BenchModel.move`, so the rulers show where it went.
Motion follows ``clock`` (model seconds; a ``ScaledWallClock`` of
``sim.time_scale`` on a bench, a manual clock in tests): a move's progress
and states are functions of that clock alone, so tests step time instead of
sleeping.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from drivers.base import Clock
from sim_backends.bench import BenchModel
from sim_backends.steps import lround
from sim_backends.wire.faults import GrblFaults
from sim_backends.wire.gcode import Modal
from sim_backends.wire.grbl.board import (
    ALARM_ABORT_CYCLE,
    ALARM_HARD_LIMIT,
    ALARM_HOMING_RESET,
    ALARM_REPORT_DELAY_S,
    AXIS_LETTERS,
    BANNER,
    CHECK_LIMITS_MSG,
    CMD_FEED_OVR_COARSE_MINUS,
    CMD_FEED_OVR_COARSE_PLUS,
    CMD_FEED_OVR_FINE_MINUS,
    CMD_FEED_OVR_FINE_PLUS,
    CMD_FEED_OVR_RESET,
    CMD_RAPID_OVR_LOW,
    CMD_RAPID_OVR_MEDIUM,
    CMD_RAPID_OVR_RESET,
    CMD_SPINDLE_OVR,
    CRITICAL,
    FEED_OVR_MAX,
    FEED_OVR_MIN,
    OVR_BUSY,
    OVR_IDLE,
    RAPID_OVR_LOW,
    RAPID_OVR_MEDIUM,
    RESET_MSG,
    SPINDLE_OVR_MAX,
    SPINDLE_OVR_MIN,
    SWITCH_RELEASE_MM,
    UNLOCK_MSG,
    WCO_BUSY,
    WCO_IDLE,
    BoardSettings,
    eeprom,
)
from sim_backends.wire.grbl.motion import Move
from sim_backends.wire.ticker import MotionTicker


class GrblMachine:
    """The board's state on the model's clock; :meth:`_deliver` is where its pushed lines go.

    ``moves`` counts motion blocks started (the alarm fault's ``alarm_at_move``
    is 1-based on it); ``resets`` the soft resets; ``sent`` every line pushed
    to the client, in order. ``faults`` may be reassigned while running.
    """

    def __init__(
        self, model: BenchModel, board: BoardSettings, faults: GrblFaults, clock: Clock
    ) -> None:
        self.model = model
        self.board = board
        self.faults = faults
        self.clock = clock
        travel = np.array([model.travel[a] for a in ("x", "y", "z")], dtype=float)
        lengths = board.max_travel_mm or tuple(float(hi - lo) for lo, hi in travel)
        self.values = eeprom(board, lengths)
        self.home_mm = np.array(model.cfg.stage.home_mm, dtype=float)
        self.steps = self._to_steps(np.array(model.commanded, dtype=float))  # sys_position
        self.wco = np.zeros(3)  # G92 offset (the only work offset kept)
        self.moves = 0
        self.resets = 0
        self.sent: list[str] = []
        self._lock = threading.RLock()
        self._ticker = MotionTicker(self.advance, name="wire-grbl-motion")
        self._planner: list[Move] = []  # [0] is executing once started
        self._alarm = board.homing_enabled  # locked until $H or $X (main.c HOMING_INIT_LOCK)
        self._critical = False  # ALARM:1/2: nothing but a reset is acted on
        self._held_ok = False  # the ok a soft-limit alarm held back, sent after the reset
        self._idle_hold = False  # '!' while Idle: Hold:0 until '~' or reset
        self._homing = False
        self._pins = ""  # Pn: limit inputs triggered
        #: per pressed switch's axis index, the direction (±1) that ran into it
        self._pin_side: dict[int, float] = {}
        # a critical alarm's 500 ms: when its ALARM line went out (wall s), and
        # whether GRBL listens for a reset yet ([MSG:Reset to continue] sent)
        self._critical_at = 0.0
        self._reset_listening = False
        self.discarded_resets = 0  # resets that came within the 500 ms (for tests)
        self.feed_ov = 100  # % (config.h DEFAULT_FEED_OVERRIDE)
        self.rapid_ov = 100
        self.spindle_ov = 100
        self._generation = 0  # bumped by every reset: lines queued before it are flushed
        # status reports still to go before the next one that carries WCO / Ov (0: this
        # one); the first report after a reset carries WCO
        self._reports_before_wco = 0
        self._reports_before_ov = 0
        self.modal = Modal()

    # -- settings -----------------------------------------------------------------
    def _axis(self, base: int) -> np.ndarray:
        return np.array([self.values[base + i] for i in range(3)], dtype=float)

    def _to_steps(self, mm: np.ndarray) -> np.ndarray:
        """Whole steps as planner.c takes them: lround, halves away from zero."""
        return np.array([lround(v * s) for v, s in zip(mm, self._axis(100), strict=True)])

    @property
    def mpos(self) -> np.ndarray:
        """Machine position from the step counters, mm."""
        return np.asarray(self.steps / self._axis(100))

    def soft_box(self) -> np.ndarray | None:
        """(3, 2) [−$13x, 0] when ``$20=1``, else None."""
        if not self.values[20]:
            return None
        return np.stack([-np.abs(self._axis(130)), np.zeros(3)], axis=1)

    def _limited(self, per_axis: np.ndarray, delta: np.ndarray) -> float:
        length = float(np.linalg.norm(delta))
        if length <= 0:
            return float(per_axis.min())
        unit = np.abs(delta) / length
        with np.errstate(divide="ignore"):
            ratios = np.where(unit > 1e-12, per_axis / np.maximum(unit, 1e-300), np.inf)
        return float(ratios.min())

    # -- the motion thread ---------------------------------------------------------
    def start_motion(self) -> None:
        self._ticker.start()

    def stop_motion(self) -> None:
        self._ticker.stop()

    # -- output ------------------------------------------------------------------
    def _push(self, *lines: str) -> None:
        """Send lines to the connected client (GRBL ends lines with CR LF)."""
        self.sent.extend(lines)
        self._deliver(lines)

    def _deliver(self, lines: tuple[str, ...]) -> None:
        """Put pushed lines on the link; without one (this base) they are only recorded."""

    # -- motion state ----------------------------------------------------------------
    def advance(self) -> None:
        """Bring the board up to ``clock.now()``: finish blocks, start the next, trip faults."""
        with self._lock:
            if (
                self._critical
                and not self._reset_listening
                and time.monotonic() >= self._critical_at + ALARM_REPORT_DELAY_S
            ):
                # report_alarm_message's delay is over: the message, then GRBL
                # listens for a reset (one sent before is gone)
                self._reset_listening = True
                self._push(RESET_MSG)
            now = self.clock.now()
            while self._planner:
                blk = self._planner[0]
                if blk.hold_at is not None:
                    if blk.jog and blk.hold_complete(now):  # jog cancel: flush, Idle
                        self._settle(blk.position(now))
                        self._flush()
                    return
                end = blk.t0 + blk.duration
                if blk.alarm_at is not None and now >= blk.t0 + blk.alarm_at:
                    self._settle(blk.position(blk.t0 + blk.alarm_at))
                    if blk.releases:  # the switch let go: no longer pressed
                        self._pins, self._pin_side = "", {}
                    elif blk.alarm_code == ALARM_HARD_LIMIT:  # it hit one: pressed now
                        axis = int(np.argmax(np.abs(blk.target - blk.start)))
                        self._pins = AXIS_LETTERS[axis]
                        self._pin_side = {axis: float(np.sign(blk.target[axis] - blk.start[axis]))}
                    self._raise_alarm(blk.alarm_code)
                    return
                if now < end:
                    return
                if blk.kind != "dwell":
                    self._settle(blk.target)
                if blk.kind == "home":
                    self._homing = False
                    self._alarm = False
                    self._pins = ""
                    self._pin_side = {}
                self._planner.pop(0)
                blk.done_event.set()
                if self._planner:
                    self._start(self._planner[0], end)

    def _start(self, blk: Move, t0: float) -> None:
        """Block ``blk`` begins at ``t0`` from where the carriage stands."""
        blk.t0 = t0
        if blk.kind == "move" and blk.length > 0:
            # the overrides in force now (a block takes them when it starts)
            blk.replan(blk.start, self._rate(blk), t0)
            self.moves += 1
            if self.faults.alarm_at_move == self.moves:
                blk.alarm_at = 0.5 * blk.duration  # a limit switch hit mid-travel
                blk.alarm_code = self.faults.alarm_code
            self._switch_release(blk)
        if self._idle_hold:
            blk.hold_at = t0  # planned during a hold: waits, standing still

    def _rate(self, blk: Move) -> float:
        """The block's rate under the overrides in force, mm/s (planner.c)."""
        if blk.jog:
            return blk.nominal_mm_s  # jogs take no override (jog.c)
        if blk.rapid:
            return blk.rapid_mm_s * self.rapid_ov / 100.0
        return min(blk.nominal_mm_s * self.feed_ov / 100.0, blk.rapid_mm_s)

    def _switch_release(self, blk: Move) -> None:
        """A move off a pressed switch: it lets go SWITCH_RELEASE_MM on, and the
        pin change trips ALARM:1 (limits.c: stock GRBL does not check the pin)."""
        for axis, side in self._pin_side.items():
            d = float(blk.target[axis] - blk.start[axis])
            if d * side < 0 and abs(d) > SWITCH_RELEASE_MM:
                e = blk.time_at(SWITCH_RELEASE_MM / abs(d) * blk.length)
                if blk.alarm_at is None or e < blk.alarm_at:
                    blk.alarm_at, blk.alarm_code, blk.releases = e, ALARM_HARD_LIMIT, True

    def _settle(self, where: np.ndarray) -> None:
        """The carriage ends a block (or is stopped) at ``where``: whole steps, the model follows."""
        steps = self._to_steps(np.asarray(where, dtype=float))
        if not np.array_equal(steps, self.steps):
            self.steps = steps
            q = self.mpos
            self.model.move((float(q[0]), float(q[1]), float(q[2])))

    def _flush(self) -> None:
        blocks, self._planner = self._planner, []
        for blk in blocks:
            blk.done_event.set()

    def _raise_alarm(self, code: int, *, hold_ok: bool = False) -> None:
        """Stop everything and report ``ALARM:code`` (limits are critical: reset needed)."""
        self._flush()
        self._alarm = True
        self._homing = False
        self._idle_hold = False
        if code in CRITICAL:
            self._critical = True
            self._held_ok = hold_ok
            # [MSG:Reset to continue] follows report_alarm_message's 500 ms (advance)
            self._critical_at = time.monotonic()
            self._reset_listening = False
            self._push(f"ALARM:{code}")
        else:
            self._push(f"ALARM:{code}")

    def _position_now(self) -> np.ndarray:
        blk = self._planner[0] if self._planner else None
        if blk is None or blk.kind == "dwell":
            return self.mpos
        q = blk.position(self.clock.now())
        return np.asarray(self._to_steps(q) / self._axis(100))

    def position_mm(self) -> np.ndarray:
        """MPos now (whole steps), mm."""
        with self._lock:
            self.advance()
            return self._position_now()

    def state_name(self) -> str:
        """Alarm, Home, Hold:1 (decelerating) / Hold:0 (stopped), Jog, Run or Idle."""
        with self._lock:
            self.advance()
            if self._homing:
                return "Home"
            if self._alarm or self._critical:
                return "Alarm"
            blk = self._planner[0] if self._planner else None
            if self._idle_hold and (blk is None or blk.hold_at is not None):
                if blk is None or blk.hold_complete(self.clock.now()):
                    return "Hold:0"
                return "Hold:1"
            if blk is not None and blk.hold_at is not None:
                if blk.jog:
                    return "Jog"
                return "Hold:0" if blk.hold_complete(self.clock.now()) else "Hold:1"
            if blk is not None:
                return "Jog" if blk.jog else "Run"
            return "Idle"

    def status_report(self) -> str:
        """``<State|MPos:…|FS:…[|Pn:…][|WCO:…][|Ov:…]>``, the fields of grbl's interface
        document ("Real-time Status Reports"; the real firmware's own output checked it)."""
        with self._lock:
            state = self.state_name()
            pos = self._position_now()
            blk = self._planner[0] if self._planner else None
            speed = blk.speed_now(self.clock.now()) * 60.0 if blk is not None else 0.0
            busy = state not in ("Idle", "Alarm")
            parts = [state]
            if int(self.values[10]) & 1:
                parts.append("MPos:" + ",".join(f"{v:.3f}" for v in pos))
            else:
                parts.append("WPos:" + ",".join(f"{v:.3f}" for v in pos - self.wco))
            parts.append(f"FS:{speed:.0f},0")
            if self._pins:
                parts.append(f"Pn:{self._pins}")
            # WCO and Ov ride on one report in every few (fewer while busy), never both
            # on the same one: an Ov falling due with a WCO waits for the next report
            wco_due = self._reports_before_wco == 0
            ov_due = self._reports_before_ov == 0 and not wco_due
            if wco_due:
                parts.append("WCO:" + ",".join(f"{v:.3f}" for v in self.wco))
                self._reports_before_wco = (WCO_BUSY if busy else WCO_IDLE) - 1
            else:
                self._reports_before_wco -= 1
            if ov_due:
                parts.append(f"Ov:{self.feed_ov},{self.rapid_ov},{self.spindle_ov}")
                self._reports_before_ov = (OVR_BUSY if busy else OVR_IDLE) - 1
            elif self._reports_before_ov > 0:
                self._reports_before_ov -= 1
        return "<" + "|".join(parts) + ">"

    # -- real-time commands --------------------------------------------------------
    def soft_reset(self, *, reboot: bool = False) -> bool:
        """0x18 (mc_reset, then the main loop's re-initialisation); False when discarded
        (within a critical alarm's 500 ms, before [MSG:Reset to continue]).

        ``reboot``: the board restarts (a DTR pulse on opening the port), which
        nothing discards."""
        with self._lock:
            self.advance()
            if self._critical and not self._reset_listening and not reboot:
                self.discarded_resets += 1
                return False
            self.resets += 1
            now = self.clock.now()
            blk = self._planner[0] if self._planner else None
            moving = blk is not None and blk.kind != "dwell"
            in_motion = False
            lines: list[str] = []
            if blk is not None and moving:
                in_motion = not (blk.hold_at is not None and blk.hold_complete(now))
                self._settle(blk.position(now))  # the steppers stop where they are
            if self._homing:
                lines.append(f"ALARM:{ALARM_HOMING_RESET}")
                self._alarm = True
            elif in_motion:
                lines.append(f"ALARM:{ALARM_ABORT_CYCLE}")
                self._alarm = True
            self._flush()
            self._generation += 1
            self._homing = self._idle_hold = False
            if self._held_ok:  # the line that tripped the soft limit completes now
                lines.append("ok")
                self._held_ok = False
            self._critical = False
            self.modal = Modal()
            self._reports_before_wco = self._reports_before_ov = 0
            lines += ["", BANNER]
            if self._pins:
                # CHECK_LIMITS_AT_INIT: a limit switch pressed at start-up
                self._alarm = True
                lines.append(CHECK_LIMITS_MSG)
            if self._alarm:
                lines.append(UNLOCK_MSG)
        self._push(*lines)
        return True

    def override(self, byte: int) -> None:
        """A feed, rapid or spindle override byte (config.h CMD_*_OVR_*)."""
        with self._lock:
            self.advance()
            feed, rapid, spindle = self.feed_ov, self.rapid_ov, self.spindle_ov
            steps = {
                CMD_FEED_OVR_COARSE_PLUS: 10,
                CMD_FEED_OVR_COARSE_MINUS: -10,
                CMD_FEED_OVR_FINE_PLUS: 1,
                CMD_FEED_OVR_FINE_MINUS: -1,
            }
            if byte == CMD_FEED_OVR_RESET:
                feed = 100
            elif byte in steps:
                feed = min(max(feed + steps[byte], FEED_OVR_MIN), FEED_OVR_MAX)
            elif byte in (CMD_RAPID_OVR_RESET, CMD_RAPID_OVR_MEDIUM, CMD_RAPID_OVR_LOW):
                rapid = {
                    CMD_RAPID_OVR_RESET: 100,
                    CMD_RAPID_OVR_MEDIUM: RAPID_OVR_MEDIUM,
                    CMD_RAPID_OVR_LOW: RAPID_OVR_LOW,
                }[byte]
            elif byte in CMD_SPINDLE_OVR:
                i = byte - CMD_SPINDLE_OVR.start
                spindle = (
                    100
                    if i == 0
                    else min(
                        max(spindle + (10, -10, 1, -1)[i - 1], SPINDLE_OVR_MIN), SPINDLE_OVR_MAX
                    )
                )
            else:
                return
            if (feed, rapid, spindle) == (self.feed_ov, self.rapid_ov, self.spindle_ov):
                return
            self.feed_ov, self.rapid_ov, self.spindle_ov = feed, rapid, spindle
            self._reports_before_ov = 0  # an override change shows on the next report
            blk = self._planner[0] if self._planner else None
            if blk is not None and blk.kind == "move" and blk.hold_at is None:
                now = self.clock.now()
                blk.replan(
                    self._to_steps(blk.position(now)) / self._axis(100), self._rate(blk), now
                )

    def _feed_hold(self) -> None:
        with self._lock:
            self.advance()
            if self._alarm or self._critical or self._homing:
                return  # GRBL acts on no hold in these states
            now = self.clock.now()
            blk = self._planner[0] if self._planner else None
            if blk is None:
                self._idle_hold = True  # Idle: the hold is complete at once
            elif blk.hold_at is None:
                blk.hold_at = now
                if not blk.jog:
                    self._idle_hold = True

    def _cycle_start(self) -> None:
        with self._lock:
            self.advance()
            now = self.clock.now()
            blk = self._planner[0] if self._planner else None
            if blk is None:
                self._idle_hold = False
                return
            if blk.hold_at is None or not blk.hold_complete(now):
                return  # resume only a complete hold
            here = blk.position(now)
            rest = Move(here, blk.target, blk.nominal_mm_s, blk.a, now, blk.kind, blk.jog)
            rest.rapid, rest.rapid_mm_s = blk.rapid, blk.rapid_mm_s
            rest.replan(here, self._rate(rest) if blk.kind == "move" else blk.v or 1e-9, now)
            rest.done_event = blk.done_event
            self._planner[0] = rest
            self._idle_hold = False
