"""The GRBL stage (:class:`GrblStage`): bring it to accept moves, home, move, stop.

A three-axis stepper stage under a GRBL 1.1 controller (USB serial, 115200
8N1), on a :class:`~drivers.grbl.session.GrblSession`. The rules are
docs/reference.md §5 ("GRBL, as the real firmware behaves"):

- Recovery: in a critical alarm (1, 2, 3, 10) GRBL answers no ``?``, so
  recovery never asks: soft reset, banner, then ``$H`` (``home_on_start``,
  or the alarm lost the position and ``$22=1``) or ``$X``.
- Stop: feed hold ``!``, wait (bounded by the deceleration at ``$12x`` + 1 s)
  for ``Hold:0`` or Idle, then soft reset: GRBL keeps its position and raises
  no alarm. A stop that had to reset during motion says so (``position_lost``
  event) and the next connect homes when homing is enabled.
- A failed move never leaves the stage moving: a wait that ends in a timeout
  or an error (no ``ok``, not Idle at the target in time, Door/Sleep) ends
  with the stop procedure before the error is raised. An alarm needs none:
  GRBL has stopped the steppers itself.
- Timeouts follow the feed override in force (the ``Ov:`` field, its lowest
  value since the move began): a move at ``Ov:10`` may take ten times as long.
- Limit switches: after a hard limit (``ALARM:1``) recovery reads ``Pn:``. A
  switch still pressed is homed off when homing is enabled; otherwise the
  stage stays locked with a message naming the switch and what to do: stock
  GRBL re-alarms the moment a move lets a switch go (the pin-change
  interrupt of limits.c), so "unlock, then move off" would only loop.
- ``$22=1`` with ``home_on_start: false``: an unlock with ``$X`` is said (a
  ``warning`` event, and :attr:`messages`): the machine position, and the
  soft limits with it, count from wherever the machine powered up.

Moves are absolute, in machine coordinates (``G53 G1 X… Y… Z… F…``), after
``G90 G21``. ``ok`` to a motion line only means GRBL has planned it, so
completion is detected by polling ``?`` until Idle at the target (MPos, or
WPos + WCO when ``$10`` reports work positions; at the target is
:meth:`~drivers.grbl.settings.GrblSettings.at_target`, the wait bounded by
:meth:`~drivers.grbl.settings.GrblSettings.move_timeout_s`). During ``$H``
GRBL may not answer ``?``: the driver does not ask, it waits for the ``ok``.

Positions here are GRBL's own idea of where the stage is (open loop); the
rulers, not this, are the position truth of a measurement.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

from drivers.base import AXES, Clock, EventSink, Stage, StageLimits, Vec3
from drivers.bus import Bus
from drivers.errors import (
    DeviceError,
    DeviceTimeout,
    MoveStopped,
    StageAlarm,
    StageError,
    TravelLimitError,
)
from drivers.grbl.config import GrblConfig
from drivers.grbl.protocol import FEED_HOLD, MOVING_STATES, GrblStatus
from drivers.grbl.session import BANNER_BRIEF_S, BOOT_WAIT_S, EventHook, GrblSession
from drivers.grbl.settings import GrblSettings


class SoftLimitTargetError(TravelLimitError):
    """A target outside GRBL's soft-limit box ($20=1, $13x); nothing was sent.

    A travel error (exit 2: the bench or the target is wrong, not the hardware).
    """

    def __init__(
        self, axis: str, value: float, limits: tuple[float, float], message: str, **kw: Any
    ) -> None:
        self.axis = axis
        self.value = value
        self.limits = limits
        StageError.__init__(self, message, **kw)


class GrblStage(GrblSession, Stage):
    """A GRBL 1.1 stage; targets and positions in mm, machine coordinates (O-XYZ).

    The :class:`~drivers.base.Stage` contract on GRBL: :meth:`limits` from
    ``$$`` (step ``$100``-``$102``, rate ``$110``-``$112``, acceleration
    ``$120``-``$122``, the soft-limit box with ``$20=1``); events through
    ``on_event`` (the sink :meth:`set_event_sink` sets); alarms by kind
    (:func:`drivers.grbl.session.alarm_kind`).
    """

    controller_name = "GRBL"
    position_name = "GRBL MPos"
    can_home = True

    def __init__(
        self,
        bus: Bus,
        *,
        travel_mm: Mapping[str, tuple[float, float]],
        feed_mm_min: float = 300.0,
        home_on_start: bool = False,
        name: str = "stage",
        clock: Clock | None = None,
        banner_timeout_s: float = BANNER_BRIEF_S,
        boot_wait_s: float = BOOT_WAIT_S,
        poll_interval_s: float = 0.05,
        home_timeout_s: float | None = None,
        on_event: EventHook | None = None,
    ) -> None:
        super().__init__(
            bus,
            name=name,
            clock=clock or Clock(),
            banner_timeout_s=banner_timeout_s,
            boot_wait_s=boot_wait_s,
            on_event=on_event,
        )
        self.travel_mm = {k: (float(v[0]), float(v[1])) for k, v in travel_mm.items()}
        self.feed_mm_min = float(feed_mm_min)
        self.home_on_start = home_on_start
        self.poll_interval_s = poll_interval_s
        self.home_timeout_override_s = home_timeout_s
        self._stop_lock = threading.Lock()
        self._halted = False  # a stop completed and nothing moved since
        self._mover: int | None = None  # thread running move_to/home
        self._idle = threading.Event()
        self._idle.set()

    @classmethod
    def from_config(
        cls, cfg: GrblConfig, bus: Bus, *, name: str = "stage", clock: Clock | None = None
    ) -> GrblStage:
        if cfg.travel_mm is None:  # GrblConfig requires it (travel_from_controller False)
            raise ValueError("a GRBL stage needs travel_mm")
        return cls(
            bus,
            travel_mm={k: (float(v[0]), float(v[1])) for k, v in cfg.travel_mm.items()},
            feed_mm_min=cfg.feed_mm_min,
            home_on_start=cfg.home_on_start,
            name=name,
            clock=clock,
        )

    def step_mm(self) -> Vec3 | None:
        """One step of each axis (mm), from ``$100``–``$102``."""
        try:
            return self.controller_settings().step_mm
        except StageError:
            return None

    def limits(self) -> StageLimits:
        """GRBL's ``$$`` in neutral terms, read from the connected controller (gently)."""
        return self.controller_settings().limits("GRBL $100-$102 of the connected controller")

    def set_event_sink(self, sink: EventSink | None) -> EventSink | None:
        """Events go to ``on_event`` (GrblSession's hook); returns the previous one."""
        previous = self.on_event
        self.on_event = sink
        return previous

    def emit_event(self, kind: str, **fields: Any) -> None:
        self._event(kind, **fields)

    def mark_position_lost(self, reason: str) -> None:
        """Known from elsewhere (a run's events) that GRBL's position is not to be trusted:
        the next connect homes when homing is enabled."""
        if not self._position_lost:
            self._position_lost = True
            self._ready = False
            self._event("position_lost", reason=reason)

    def _refuse_if_moving(self, status: GrblStatus) -> None:
        if status.state in MOVING_STATES:
            raise self._error(
                StageError,
                f"the controller reports {status.state}: another program is moving the "
                "stage; nothing was sent or reset. Wait for it to finish",
            )

    def connect(self) -> None:
        """Bring GRBL to accept moves: recover from an alarm, unlock ($X) or home ($H).

        Recovery (after an alarm, in this process or found at connect): soft
        reset, banner, then ``$H`` when ``home_on_start`` or when the position
        was lost and homing is enabled (``$22=1``), else ``$X``.
        """
        self._attach()
        self._stop.clear()
        self._halted = False
        if self._latched is not None or self._needs_reset or self._alarm is not None:
            self._recover()
            return
        if self._ready and self._session == self.bus.opens:
            return
        status = self.query_status()
        self._refuse_if_moving(status)
        settings = self.settings or self._read_settings()
        pins = self.limit_pins(status) if status.state == "Alarm" else ""
        if self.home_on_start and not self._homed:
            self._home_cycle()
        elif self._position_lost and settings.homing_enabled:
            self._event("stage_recovery", action="$H", reason="position lost")
            self._home_cycle()
        elif pins and settings.homing_enabled:
            # found in Alarm on a pressed switch ([MSG:Check Limits]): home off it
            self._event("stage_recovery", action="$H", reason=f"limit switch pressed (Pn:{pins})")
            self._home_cycle()
        elif pins:
            raise self._pressed_switch_error(pins, self._last_alarm or "Check Limits", settings)
        elif status.state == "Alarm" or self._locked:
            self._unlock(settings)
        self._command("G90 G21")
        self._ready = True

    def _unlock(self, settings: GrblSettings) -> None:
        """``$X``; with homing enabled and no ``$H`` on this connection, say what it means."""
        self._command("$X")
        self._locked = False
        if settings.homing_enabled and not self._homed:
            message = (
                "GRBL was unlocked with $X without homing ($22=1, home_on_start: false): its "
                "machine position"
                + (", and the soft-limit box ($20=1) with it," if settings.soft_limits else "")
                + " counts from wherever the machine was when it powered up, not from the "
                "switches. Set home_on_start: true, or home first (orthod devices home)"
            )
            self.messages.append(message)
            self._event("warning", reason="unlocked_without_homing", message=message)

    def _pressed_switch_error(
        self, pins: str, alarm: int | str, settings: GrblSettings
    ) -> StageError:
        names = " and ".join(f"{p} limit switch" for p in pins)
        after = f"ALARM:{alarm}" if isinstance(alarm, int) else f"[MSG:{alarm}]"
        err = self._error(
            StageError,
            f"after {after} the {names} {'is' if len(pins) == 1 else 'are'} still "
            f"pressed (Pn:{pins}); homing is disabled ($22=0), and stock GRBL raises "
            "ALARM:1 again the moment a move lets the switch go, so the stage was left "
            "locked (nothing unlocked or moved). Either enable homing ($22=1) and home "
            "(orthod devices home), or disable hard limits ($21=0), jog off the switch, "
            "and enable them again ($21=1)",
        )
        self._event("limit_switch_pressed", pins=pins, alarm=alarm, message=err.reason)
        return err

    def _recover(self) -> None:
        """After an alarm: soft reset (no '?' first: a critical alarm answers none),
        banner, then $H or $X, in this process."""
        alarm = self._latched.code if self._latched is not None else self._last_alarm
        self._soft_reset(f"recovery after ALARM:{alarm}")
        self._alarm = self._latched = None
        status = self.query_status()
        self._refuse_if_moving(status)
        settings = self.settings or self._read_settings()
        lost = self._position_lost
        pins = self.limit_pins(status)
        if self.home_on_start or ((lost or pins) and settings.homing_enabled):
            action = "$H"  # homing pulls off a pressed switch
            self._home_cycle()
        elif pins:
            raise self._pressed_switch_error(pins, alarm, settings)
        elif status.state == "Alarm" or self._locked:
            action = "$X"
            self._unlock(settings)
        else:
            action = "none"
        self._command("G90 G21")
        self._ready = True
        self._event(
            "stage_recovered",
            alarm=alarm,
            action=action,
            position_lost=lost,
            message=f"after ALARM:{alarm}: soft reset"
            + (f", then {action}" if action != "none" else "")
            + (
                "; the position was lost and homing is disabled ($22=0): it is not re-established"
                if lost and not settings.homing_enabled
                else ""
            ),
        )

    def _home_cycle(self) -> None:
        settings = self.settings or self._read_settings()
        timeout = self.home_timeout_override_s or settings.home_timeout_s()
        self._begin_motion()
        try:
            # GRBL may not answer '?' while homing: wait for the ok, do not poll.
            try:
                self._command("$H", timeout_s=timeout, abort_on_stop=True)
            except DeviceTimeout as exc:
                # GRBL ignores a feed hold while homing: only a reset stops it
                try:
                    self._soft_reset("stop: $H not finished in time")
                    exc.reason += "; homing was stopped (soft reset)"
                except DeviceError as stop_exc:
                    exc.reason += f"; stopping the homing cycle failed too: {stop_exc}"
                exc.args = (exc._compose(),)
                raise
        finally:
            self._end_motion()
        self._locked = False
        self._position_lost = False
        self._homed = True
        self._event("homed")

    def home(self) -> None:
        """Run GRBL's homing cycle ($H); blocks until it reports ``ok``."""
        self._attach()
        self._stop.clear()
        self._halted = False
        if self._latched is not None or self._needs_reset or self._alarm is not None:
            alarm = self._latched.code if self._latched is not None else self._last_alarm
            self._soft_reset(f"before homing, after ALARM:{alarm}")
            self._alarm = self._latched = None
        status = self.query_status()
        self._refuse_if_moving(status)
        self._home_cycle()
        self._command("G90 G21")
        self._ready = True

    # -- motion -----------------------------------------------------------------
    def _mpos(self, status: GrblStatus) -> Vec3:
        if status.mpos is not None:
            return status.mpos
        if status.wpos is not None:
            # $10 reports WPos: MPos = WPos + WCO; GRBL sends WCO every 10–30 reports.
            for _ in range(31):
                if self._wco is not None:
                    (wx, wy, wz), (ox, oy, oz) = status.wpos, self._wco
                    return (wx + ox, wy + oy, wz + oz)
                status = self.query_status()
                if status.mpos is not None:
                    return status.mpos
        raise self._error(
            StageError,
            "status reports give neither MPos nor WPos with WCO (set $10=1)",
        )

    def position(self) -> Vec3:
        """GRBL's machine position (MPos) in mm. Never unlocks, resets or moves the stage."""
        return self._mpos(self._attach() or self.query_status())

    def _begin_motion(self) -> None:
        self._mover = threading.get_ident()
        self._idle.clear()

    def _end_motion(self) -> None:
        self._mover = None
        self._idle.set()

    def _check_soft_limits(self, target: Vec3, settings: GrblSettings) -> None:
        box = settings.soft_limit_box()
        if box is None:
            return
        for axis, value in zip(AXES, target, strict=True):
            lo, hi = box[axis]
            if not lo - 1e-9 <= value <= hi + 1e-9:
                raise SoftLimitTargetError(
                    axis,
                    value,
                    (lo, hi),
                    f"target {axis}={value:.4f} mm is outside GRBL's soft-limit box "
                    f"{axis} [{lo:g}, {hi:g}] ($20=1, $13x); travel_mm.{axis} is "
                    f"[{self.travel_mm[axis][0]:g}, {self.travel_mm[axis][1]:g}]; nothing was sent",
                    device=self.name,
                    bus=self.bus.name,
                )

    def move_to(self, target: Vec3) -> None:
        """Absolute move in machine coordinates; returns when Idle at the target
        (within half a step + 0.0005 mm on every axis)."""
        x, y, z = target
        target = (float(x), float(y), float(z))
        self.check_target(target)  # before anything is sent, connect included
        if self._latched is not None:
            raise self._latched
        if not self._ready or self._session != self.bus.opens:
            self.connect()
        settings = self.settings or self._read_settings()
        self._check_soft_limits(target, settings)
        self._stop.clear()
        self._halted = False
        start = self._mpos(self.query_status())
        words = " ".join(f"{a.upper()}{v:.4f}" for a, v in zip(AXES, target, strict=True))
        command = f"G53 G1 {words} F{self.feed_mm_min:g}"
        self._lowest_override = self.feed_override
        self._begin_motion()
        try:
            try:
                self._command(command)
            except DeviceTimeout as exc:
                # no ok: the line may have been planned and be running
                raise self._stopped_after(exc, force=True) from None
            try:
                self._wait_idle_at(target, start, command, settings)
            except StageAlarm:
                raise  # GRBL stopped the steppers itself; the recovery resets
            except DeviceError as exc:
                if self._halted:  # a stop asked meanwhile has already done it
                    raise
                raise self._stopped_after(exc) from None
        finally:
            self._end_motion()

    def _stopped_after(self, exc: DeviceError, *, force: bool = False) -> DeviceError:
        """A failed wait ends with the stop procedure (feed hold, Hold:0, reset), so
        the stage is never left moving; ``exc`` says so, or that the stop failed too.

        Skipped when the last status report (after the move line's ``ok``) said
        Idle, unless ``force`` (no ``ok``: the line may be running unseen)."""
        if not force and self.last_status is not None and self.last_status.state == "Idle":
            return exc  # it has just said it stands still: nothing to stop
        try:
            self._halted = False
            self.bus.write(FEED_HOLD, device=self.name, note=f"feed hold: {exc.reason}")
            self._finish_stop()
            state = self.events[-1].get("state", "") if self.events else ""
            exc.reason += f"; the stage was stopped (feed hold, then reset; it was {state})"
        except DeviceError as stop_exc:
            exc.reason += f"; stopping the stage failed too: {stop_exc}"
            self._event("stop_failed", error=str(stop_exc), after=str(exc))
        exc.args = (exc._compose(),)
        return exc

    def _move_timeout_s(self, start: Vec3, target: Vec3, settings: GrblSettings) -> float:
        """The move's duration at the feed GRBL uses — F × the lowest override seen —
        at its rate clamp and acceleration, ×1.5 + 5 s."""
        feed = self.feed_mm_min * self._lowest_override / 100.0
        return settings.move_timeout_s(start, target, feed)

    def _wait_idle_at(
        self, target: Vec3, start: Vec3, command: str, settings: GrblSettings
    ) -> None:
        t0 = self.clock.now()
        timeout_s = self._move_timeout_s(start, target, settings)
        idle_short = 0
        while True:
            if self._stop.is_set():
                self._finish_stop()
                raise MoveStopped("move stopped (feed hold, then reset)", device=self.name)
            status = self.query_status(during=repr(command))
            if status.state == "Alarm":
                raise self._alarm_error(repr(command))
            if status.state == "Idle":
                pos = self._mpos(status)
                if settings.at_target(pos, target):
                    return
                # Idle just after 'ok' can precede the motion start; only repeated
                # Idle short of the target means the move ended elsewhere.
                idle_short += 1
                if idle_short >= 3:
                    raise self._error(
                        StageError,
                        "idle at ({:.4f}, {:.4f}, {:.4f}) mm, not at the target "
                        "({:.4f}, {:.4f}, {:.4f}) mm".format(*pos, *target),
                        request=repr(command),
                    )
            elif status.state in ("Door", "Sleep"):
                raise self._error(
                    StageError,
                    f"controller entered {status.state} state during the move",
                    request=repr(command),
                )
            else:
                idle_short = 0
            # an override lowered meanwhile (or first seen now) lengthens the wait
            timeout_s = max(timeout_s, self._move_timeout_s(start, target, settings))
            if self.clock.now() > t0 + timeout_s:
                ov = (
                    f" at feed override {self._lowest_override} %"
                    if self._lowest_override != 100
                    else ""
                )
                raise self._error(
                    DeviceTimeout,
                    f"move not finished within {timeout_s:.1f} s (its duration at GRBL's "
                    f"rate and acceleration{ov} × 1.5 + 5 s); last state {status.state}",
                    request=repr(command),
                )
            self.clock.sleep(self.poll_interval_s)

    def stop(self) -> None:
        """Stop motion: feed hold now, then (Hold:0 or Idle) a soft reset. Any thread.

        The feed hold goes out at once, outside the bus lock (GRBL acts on
        real-time bytes outside its line buffer). A move in progress finishes
        the stop itself (in its own thread: a signal handler must not block);
        otherwise this call does. Stopped at Hold:0, GRBL keeps its position
        and raises no alarm.
        """
        if not self._attached:
            return  # nothing of ours is moving: never disturb another program's board
        if self._halted and self._mover is None:
            return  # already stopped and reset; a '!' now would leave an idle board in Hold
        self._stop.set()
        self.bus.write(FEED_HOLD, device=self.name, note="feed hold")
        mover = self._mover
        if mover is not None:
            if mover != threading.get_ident():
                # the mover completes the stop; wait for it, bounded
                self._idle.wait(self._stop_bound_s() + 2 * self.bus.timeout_s + 1.0)
            return
        self._finish_stop()

    def _stop_bound_s(self) -> float:
        if self.settings is not None:
            return self.settings.stop_timeout_s(self.feed_mm_min)
        return self.feed_mm_min / 60.0 / 10.0 + 1.0  # GRBL's default 10 mm/s²

    def _finish_stop(self) -> None:
        """After the feed hold: wait for Hold:0 or Idle (bounded), then soft reset."""
        with self._stop_lock:
            if self._halted:
                return
            bound = self._stop_bound_s()
            deadline = self.clock.now() + bound
            held = False
            state = "unknown"
            while not self._needs_reset:
                status = self._ask_status(
                    max(min(self.bus.timeout_s, deadline - self.clock.now()), 0.05),
                    raise_alarm=False,
                )
                if status is not None:
                    state = status.state + (
                        f":{status.substate}" if status.substate is not None else ""
                    )
                    if status.state == "Idle" or (status.state == "Hold" and status.substate == 0):
                        held = True
                        break
                    if status.state == "Alarm":
                        break
                if self.clock.now() >= deadline:
                    break
                self.clock.sleep(self.poll_interval_s)
            # An alarm already stopped the steppers; only a reset of a moving board loses steps.
            in_motion = (
                not held
                and not self._needs_reset
                and state.split(":")[0] in MOVING_STATES | {"unknown"}
            )
            try:
                self._soft_reset("stop" + ("" if held else f" (state {state} after {bound:.1f} s)"))
            finally:
                self._halted = True
            if in_motion and not self._position_lost:  # else ALARM:3 already said so
                self._position_lost = True
                self._event(
                    "position_lost",
                    reason=f"stop: no Hold:0 within {bound:.1f} s (state {state}); "
                    "reset during motion",
                )
            self._event("stage_stopped", held=held, state=state, reset_during_motion=in_motion)

    def close(self) -> None:
        """Nothing to release: the bus owner closes the port."""
