"""A three-axis stage of Zaber devices: connect, home, move, stop; warnings read by their meaning.

Following Zaber's ASCII protocol manual (https://www.zaber.com/protocol-manual?protocol=ASCII):

- Each stage axis is one ``device axis`` pair: three devices on one daisy
  chain (``1 1``, ``2 1``, ``3 1``) or three axes of one controller
  (``1 1``, ``1 2``, ``1 3``); every command is addressed to its pair.
- **Opening** reads, per axis, ``limit.min``, ``limit.max``, ``maxspeed``,
  ``accel`` and ``resolution`` (:class:`~drivers.zaber.settings.ZaberAxisSettings`),
  then ``warnings``. Nothing is reset, homed or moved by reading.
- **Warnings by meaning** (:mod:`drivers.zaber.protocol`): no reference
  position (``WR``/``WH``) needs homing (done at connect with
  ``home_on_start``, else refused naming the axis); a driver that is off
  (``FD``, ``FO``, ``FH``…) is refused naming the axis (it must be enabled
  at the device: the driver never overrides a hardware stop); a fault during
  a move (stall ``FS``, unexpected limit ``WL``, encoder ``FQ``…) ends it at
  once with the typed alarm of its kind (:data:`FAULT_KINDS`: a stall is a
  :class:`~drivers.errors.StallAlarm`) naming the axis, the other axes stopped; the
  next connect clears the latched flags (``warnings clear``) and reports it.
  Notices (``NI`` interrupted, ``NC`` manual control) are cleared and noted.
- **Moves** go to the nearest microstep of each axis (``move abs N``) and are
  done when every axis is ``IDLE`` at its microstep. A target outside the
  accepted box (``travel_mm``, which lies inside ``limit.min``–``limit.max``)
  is refused before anything is sent: :class:`ZaberLimitError` names the axis
  and the limit.
- **Stop** is ``stop`` on every axis (decelerate, keep the position; the
  device then shows ``NI``), from any thread; ``estop`` only as the last
  resort, when an axis is still busy after the deceleration bound.

Positions are mm in machine coordinates: microsteps × ``microstep_mm``.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar

from drivers.base import (
    AXES,
    TRAVEL_TOLERANCE_MM,
    Clock,
    EventSink,
    Stage,
    StageLimits,
    Vec3,
    outside_travel,
)
from drivers.bus import Bus
from drivers.errors import (
    DeviceError,
    DeviceTimeout,
    DriverAlarm,
    LimitAlarm,
    MoveStopped,
    NotReferencedAlarm,
    StageAlarm,
    StageError,
    StallAlarm,
    TravelLimitError,
)
from drivers.zaber.protocol import (
    DRIVER_OFF_FLAGS,
    MOVE_FAULT_FLAGS,
    NEEDS_HOME_FLAGS,
    NO_WARNING,
    POSITION_LOST_FLAGS,
    ZaberLine,
    describe_flag,
    parse_warnings,
)
from drivers.zaber.session import EventHook, ZaberRejected, ZaberSession
from drivers.zaber.settings import ZaberAxisSettings, zaber_limits

if TYPE_CHECKING:
    from drivers.zaber.config import ZaberConfig

_Error = TypeVar("_Error", bound=DeviceError)


@dataclass(frozen=True)
class ZaberAxis:
    """Where one stage axis lives on the chain, and its microstep (mm)."""

    device: int
    axis: int
    microstep_mm: float

    @property
    def address(self) -> str:
        return f"device {self.device} axis {self.axis}"


#: the contract's alarm kind of each fault flag, by its meaning (protocol.WARNING_FLAGS)
FAULT_KINDS: dict[str, type[StageAlarm]] = {
    "FS": StallAlarm,  # stalled and stopped
    "FQ": StallAlarm,  # encoder error: the position is not known
    "FI": StallAlarm,  # index error
    "FA": StallAlarm,  # analog encoder sync error
    "FT": StallAlarm,  # excessive twist
    "FP": StallAlarm,  # interpolated path deviation
    "WL": LimitAlarm,  # unexpected limit trigger
    "FE": LimitAlarm,  # limit error
    "FB": LimitAlarm,  # stream bounds error
    "FD": DriverAlarm,
    "FO": DriverAlarm,
    "FH": DriverAlarm,
    "FV": DriverAlarm,
    "FC": DriverAlarm,
    "FM": DriverAlarm,
    "FZ": DriverAlarm,
    "FN": DriverAlarm,
    "FR": DriverAlarm,  # overdrive limit exceeded
    "WR": NotReferencedAlarm,
    "WH": NotReferencedAlarm,
}


def fault_alarm(
    flag: str, message: str, *, axis: str, position_lost: bool, **kw: Any
) -> StageAlarm:
    """The typed alarm of a Zaber fault flag (``code`` is the flag, ``axis`` the stage axis)."""
    kind = FAULT_KINDS.get(flag, StageAlarm)
    return kind(flag, message, axis=axis, position_lost=position_lost, **kw)


class ZaberLimitError(TravelLimitError):
    """A target beyond an axis's ``limit.min``/``limit.max``; nothing was sent."""

    def __init__(
        self,
        axis: str,
        value: float,
        limits: tuple[float, float],
        which: str,
        where: str,
        **kw: Any,
    ) -> None:
        super().__init__(axis, value, limits, **kw)
        self.which = which
        self.reason = (
            f"target {axis}={value:.6g} mm is beyond {which} of {where} "
            f"([{limits[0]:.6g}, {limits[1]:.6g}] mm = limit.min..limit.max)"
        )
        self.args = (self._compose(),)


class ZaberStage(ZaberSession, Stage):
    """Three axes of Zaber devices; targets and positions in mm, machine coordinates.

    The :class:`~drivers.base.Stage` contract on Zaber: :meth:`limits` from
    each axis's microstep, ``maxspeed``, ``accel`` and ``limit.min``/``limit.max``;
    events through ``on_event`` (the sink :meth:`set_event_sink` sets); faults by
    kind (:data:`FAULT_KINDS`); every stop is ``stop``, ``estop`` the last resort.
    """

    controller_name = "Zaber"
    position_name = "Zaber pos × microstep_mm"
    can_home = True

    def __init__(
        self,
        bus: Bus,
        *,
        axes: Mapping[str, ZaberAxis],
        travel_mm: Mapping[str, tuple[float, float]] | None = None,
        feed_mm_min: float = 300.0,
        home_on_start: bool = False,
        checksums: bool = False,
        name: str = "stage",
        clock: Clock | None = None,
        poll_interval_s: float = 0.05,
        on_event: EventHook | None = None,
    ) -> None:
        super().__init__(
            bus, name=name, clock=clock or Clock(), checksums=checksums, on_event=on_event
        )
        missing = set(AXES) - set(axes)
        if missing:
            raise ValueError(f"axes {sorted(missing)} missing")
        self.axes: dict[str, ZaberAxis] = {a: axes[a] for a in AXES}
        self._travel_cfg = (
            {k: (float(v[0]), float(v[1])) for k, v in travel_mm.items()}
            if travel_mm is not None
            else None
        )
        self.feed_mm_min = float(feed_mm_min)
        self.home_on_start = home_on_start
        self.poll_interval_s = poll_interval_s
        #: each axis's settings, read once per connection (None until then)
        self.settings: dict[str, ZaberAxisSettings] | None = None
        self._session = -1
        self._ready = False
        self._homed = False
        self._position_lost = False
        self._latched: StageAlarm | None = None
        self._stop = threading.Event()
        self._stop_lock = threading.Lock()
        self._halted = True
        self._mover: int | None = None
        self._idle = threading.Event()
        self._idle.set()

    @classmethod
    def from_config(
        cls, cfg: ZaberConfig, bus: Bus, *, name: str = "stage", clock: Clock | None = None
    ) -> ZaberStage:
        return cls(
            bus,
            axes={a: ZaberAxis(c.device, c.axis, c.microstep_mm) for a, c in cfg.axes.items()},
            travel_mm={str(k): v for k, v in cfg.travel_mm.items()} if cfg.travel_mm else None,
            feed_mm_min=cfg.feed_mm_min,
            home_on_start=cfg.home_on_start,
            checksums=cfg.checksums,
            name=name,
            clock=clock,
        )

    # -- helpers ----------------------------------------------------------------
    def _error(self, kind: type[_Error], message: str) -> _Error:
        return kind(message, device=self.name, bus=self.bus.name)

    def _ask(self, a: str, command: str, *, timeout_s: float | None = None) -> ZaberLine:
        ax = self.axes[a]
        # a get answers one integer (pos, a setting): anything else is a garbled reply
        integer = command.startswith("get ")
        return self.request(ax.device, ax.axis, command, timeout_s=timeout_s, integer=integer)

    def _where(self, a: str) -> str:
        return f"axis {a} ({self.axes[a].address})"

    # -- settings and limits -----------------------------------------------------------
    def _attach(self) -> dict[str, ZaberAxisSettings]:
        """Read every axis's settings once per connection (port (re)opened: read again)."""
        if self.settings is not None and self._session == self.bus.opens:
            return self.settings
        self.bus.open()
        self._ready = self._homed = False
        out: dict[str, ZaberAxisSettings] = {}
        for a in AXES:
            values = {
                key: self._ask(a, f"get {key}").integer()
                for key in ("limit.min", "limit.max", "maxspeed", "accel", "resolution")
            }
            out[a] = ZaberAxisSettings(
                microstep_mm=self.axes[a].microstep_mm,
                limit_min=values["limit.min"],
                limit_max=values["limit.max"],
                maxspeed=values["maxspeed"],
                accel=values["accel"],
                resolution=values["resolution"],
            )
        self.settings = out
        self._session = self.bus.opens
        self._check_travel_inside_limits(out)
        return out

    def axis_settings(self) -> dict[str, ZaberAxisSettings]:
        """Every axis's settings as the devices report them (read on first use)."""
        return self._attach()

    def limits(self) -> StageLimits:
        """The devices' settings in neutral terms, read from them (nothing moves)."""
        return zaber_limits(
            self._attach(),
            "the connected Zaber devices' limit.min/limit.max, maxspeed and accel, "
            "with the bench's microstep_mm",
        )

    def set_event_sink(self, sink: EventSink | None) -> EventSink | None:
        """Events go to ``on_event`` (ZaberSession's hook); returns the previous one."""
        previous = self.on_event
        self.on_event = sink
        return previous

    def emit_event(self, kind: str, **fields: Any) -> None:
        self._event(kind, **fields)

    def _check_travel_inside_limits(self, settings: Mapping[str, ZaberAxisSettings]) -> None:
        if self._travel_cfg is None:
            return
        for a in AXES:
            lo, hi = self._travel_cfg[a]
            dlo, dhi = settings[a].limits_mm
            if lo < dlo - TRAVEL_TOLERANCE_MM or hi > dhi + TRAVEL_TOLERANCE_MM:
                raise self._error(
                    StageError,
                    f"travel_mm.{a} [{lo:g}, {hi:g}] leaves {self._where(a)}'s limits "
                    f"[{dlo:.6g}, {dhi:.6g}] mm (limit.min {settings[a].limit_min}, limit.max "
                    f"{settings[a].limit_max} microsteps): set travel_mm inside them",
                )

    @property
    def travel_mm(self) -> Mapping[str, tuple[float, float]]:
        """The accepted box (mm): the bench's ``travel_mm``, else limit.min..limit.max."""
        if self._travel_cfg is not None:
            return self._travel_cfg
        return {a: s.limits_mm for a, s in self._attach().items()}

    @travel_mm.setter
    def travel_mm(self, box: Mapping[str, tuple[float, float]]) -> None:
        """A box of the bench's own (mm per axis), held to the devices' limits: at once
        when they are read already, else when they are."""
        before, self._travel_cfg = (
            self._travel_cfg,
            {k: (float(v[0]), float(v[1])) for k, v in box.items()},
        )
        if self.settings is not None:
            try:
                self._check_travel_inside_limits(self.settings)
            except StageError:
                self._travel_cfg = before  # a refused box changes nothing
                raise

    def step_mm(self) -> Vec3 | None:
        """One microstep of each axis, mm."""
        x, y, z = (self.axes[a].microstep_mm for a in AXES)
        return (x, y, z)

    def _microsteps(self, target: Vec3) -> dict[str, int]:
        settings = self._attach()
        return {a: settings[a].to_microsteps(v) for a, v in zip(AXES, target, strict=True)}

    def check_target(self, target: Vec3) -> None:
        """Refuse, before anything moves, a target outside the box or beyond an axis's limits.

        The nearest microstep of each coordinate must lie within
        ``limit.min``..``limit.max`` (:class:`ZaberLimitError` naming the
        limit) and the target within ``travel_mm``.
        """
        settings = self._attach()
        for a, value in zip(AXES, target, strict=True):
            s = settings[a]
            n = s.to_microsteps(value)
            which = "limit.max" if n > s.limit_max else "limit.min" if n < s.limit_min else ""
            if which:
                raise ZaberLimitError(
                    a, float(value), s.limits_mm, which, self._where(a), device=self.name
                )
        outside = outside_travel(target, self.travel_mm)
        if outside:
            axis, value, limits = outside[0]
            raise TravelLimitError(axis, value, limits, device=self.name)

    # -- warnings --------------------------------------------------------------------
    def _warnings(self, a: str, *, clear: bool = False) -> list[str]:
        ax = self.axes[a]
        line = self.request(
            ax.device, ax.axis, "warnings clear" if clear else "warnings", validate=parse_warnings
        )
        return parse_warnings(line)

    def mark_position_lost(self, reason: str) -> None:
        """Known from elsewhere (a run's events) that the position is not to be trusted."""
        if not self._position_lost:
            self._position_lost = True
            self._ready = False
            self._event("position_lost", reason=reason)

    def _fault(self, a: str, line: ZaberLine, during: str) -> StageAlarm:
        flag = line.warning
        pos = (
            self.axes[a].microstep_mm * int(line.data) if line.data.lstrip("-").isdigit() else None
        )
        at = f" at {pos:.6f} mm" if pos is not None else ""
        lost = flag in POSITION_LOST_FLAGS
        err = fault_alarm(
            flag,
            f"{self._where(a)}: {describe_flag(flag)}{at} during {during}; the axis stopped"
            + ("; its position may be off: home it to re-establish it" if lost else "")
            + ". The next connect clears the warning",
            axis=a,
            position_lost=lost,
            device=self.name,
            bus=self.bus.name,
        )
        if lost and not self._position_lost:
            self._position_lost = True
            self._event("position_lost", axis=a, flag=flag, reason=describe_flag(flag))
        self._latched = err
        self._ready = False
        return err

    # -- connect and home ---------------------------------------------------------------
    def connect(self) -> None:
        """Bring every axis to accept moves: read settings, check and clear warnings, home if asked.

        Homes every axis when ``home_on_start`` (once per connection) or when
        the position was lost (a stall, an unexpected limit, an ``estop``,
        :meth:`mark_position_lost`). Refuses (nothing moved) an axis that is busy (another program's move),
        one whose driver is off, and one without a reference position unless
        ``home_on_start``.
        """
        self._attach()
        self._stop.clear()
        self._halted = False
        if self._ready and self._latched is None:
            return
        needs_home: list[str] = []
        cleared: dict[str, list[str]] = {}
        for a in AXES:
            pos = self._ask(a, "get pos")
            if pos.busy:
                raise self._error(
                    StageError,
                    f"{self._where(a)} is moving (BUSY): another program is driving the "
                    "stage; nothing was sent. Wait for it to finish",
                )
            flags = self._warnings(a)
            off = [f for f in flags if f in DRIVER_OFF_FLAGS]
            if off:
                raise fault_alarm(
                    off[0],
                    f"{self._where(a)}: {describe_flag(off[0])}: enable the driver at the "
                    "device ('driver enable' once the cause is cleared) and connect again",
                    axis=a,
                    position_lost=False,
                    device=self.name,
                    bus=self.bus.name,
                )
            if any(f in NEEDS_HOME_FLAGS for f in flags):
                needs_home.append(a)
            others = [f for f in flags if f not in NEEDS_HOME_FLAGS]
            if others:
                self._warnings(a, clear=True)
                cleared[a] = others
        if cleared or self._latched is not None:
            self._event(
                "stage_recovered",
                cleared={a: fl for a, fl in cleared.items()},
                position_lost=self._position_lost,
                message="warnings cleared: "
                + (
                    "; ".join(
                        f"{a}: " + ", ".join(describe_flag(f) for f in fl)
                        for a, fl in cleared.items()
                    )
                    or "none latched on the devices"
                ),
            )
            self._latched = None
        if needs_home and not self.home_on_start:
            raise NotReferencedAlarm(
                "WR",
                f"{self._where(needs_home[0])} has no reference position (WR/WH, not homed): "
                "home the stage first (orthod devices home BENCH, or stage.home_on_start: true)",
                axis=needs_home[0],
                device=self.name,
                bus=self.bus.name,
            )
        if self._position_lost:
            # a stall, an unexpected limit or an estop: the counter may be off by
            # what slipped; homing re-establishes it (every Zaber axis can home)
            self._event("stage_recovery", action="home", reason="position lost")
            self._home_all()
        elif self.home_on_start and not self._homed:
            self._home_all()
        self._ready = True

    def _home_all(self) -> None:
        settings = self._attach()
        self._begin_motion()
        try:
            for a in AXES:
                self._ask(a, "home")
            timeout = max(s.home_timeout_s() for s in settings.values())
            self._wait_idle({a: None for a in AXES}, timeout, "home")
        finally:
            self._end_motion()
        self._homed = True
        self._position_lost = False
        self._event("homed")

    def home(self) -> None:
        """Home every axis (``home``); blocks until each is idle at its home."""
        self._attach()
        self._stop.clear()
        self._halted = False
        for a in AXES:
            if self._ask(a, "get pos").busy:
                raise self._error(
                    StageError, f"{self._where(a)} is moving (BUSY): nothing was sent"
                )
            flags = self._warnings(a)
            off = [f for f in flags if f in DRIVER_OFF_FLAGS]
            if off:
                raise fault_alarm(
                    off[0],
                    f"{self._where(a)}: {describe_flag(off[0])}: enable the driver",
                    axis=a,
                    position_lost=False,
                    device=self.name,
                    bus=self.bus.name,
                )
            if any(f not in NEEDS_HOME_FLAGS for f in flags):
                self._warnings(a, clear=True)
        self._latched = None
        self._home_all()
        self._ready = True

    # -- motion ---------------------------------------------------------------------------
    def position(self) -> Vec3:
        """Every axis's ``pos`` in mm. Never homes, clears or moves anything."""
        x, y, z = (self._ask(a, "get pos").integer() * self.axes[a].microstep_mm for a in AXES)
        return (x, y, z)

    def _begin_motion(self) -> None:
        self._mover = threading.get_ident()
        self._idle.clear()
        self._halted = False

    def _end_motion(self) -> None:
        self._mover = None
        self._idle.set()

    def move_to(self, target: Vec3) -> None:
        """Absolute move to the nearest microsteps of ``target``; returns when every axis is
        idle there. Refused before anything is sent when outside the box or the limits."""
        x, y, z = (float(t) for t in target)
        target = (x, y, z)
        self.check_target(target)
        if self._latched is not None or not self._ready or self._session != self.bus.opens:
            self.connect()
        self._stop.clear()
        settings = self._attach()
        goal = self._microsteps(target)
        start = {a: self._ask(a, "get pos").integer() for a in AXES}
        timeout = max(
            settings[a].move_timeout_s((goal[a] - start[a]) * settings[a].microstep_mm)
            for a in AXES
        )
        self._begin_motion()
        try:
            for a in AXES:
                if goal[a] != start[a]:
                    self._ask(a, f"move abs {goal[a]}")
            where = ", ".join(f"{a} {goal[a]}" for a in AXES)
            self._wait_idle(dict(goal), timeout, f"the move to microsteps {where}")
        finally:
            self._end_motion()

    def _wait_idle(self, goal: dict[str, int | None], timeout_s: float, during: str) -> None:
        """Poll ``get pos`` until every axis is idle (at ``goal[a]`` where given).

        A fault flag ends the wait at once (the other axes stopped); a stop
        asked meanwhile finishes the stop here and raises.
        """
        deadline = self.clock.now() + timeout_s
        pending = set(goal)
        while pending:
            if self._stop.is_set():
                self._finish_stop()
                raise self._error(
                    MoveStopped, f"{during} stopped ('stop': decelerated, position kept)"
                )
            for a in sorted(pending):
                line = self._ask(a, "get pos")
                if line.warning in MOVE_FAULT_FLAGS:
                    err = self._fault(a, line, during)
                    self._stop_all_quietly()
                    raise err
                if line.busy:
                    continue
                want = goal[a]
                if want is not None and line.integer() != want:
                    raise self._error(
                        StageError,
                        f"{self._where(a)} idle at microstep {line.integer()}, not at its target "
                        f"{want} during {during} (warning {describe_flag(line.warning)})"
                        if line.warning != NO_WARNING
                        else f"{self._where(a)} idle at microstep {line.integer()}, not at its "
                        f"target {want} during {during}",
                    )
                pending.discard(a)
            if not pending:
                return
            if self.clock.now() > deadline:
                self._stop_all_quietly()
                raise self._error(
                    DeviceTimeout,
                    f"{during} not finished within {timeout_s:.1f} s (its duration at the "
                    f"devices' maxspeed and accel × 1.5 + 5 s); still busy: {sorted(pending)}",
                )
            self.clock.sleep(self.poll_interval_s)

    # -- stop -------------------------------------------------------------------------------
    def stop(self) -> None:
        """Stop every axis with ``stop`` (decelerate, keep the position). Any thread.

        The stops go out at once. A move waited for in another thread finishes
        the stop itself (waits for idle, ``estop`` only as the last resort);
        otherwise this call does.
        """
        if self.settings is None:
            return  # never connected: nothing of ours moves
        if self._halted and self._mover is None:
            return
        self._stop.set()
        mover = self._mover
        if mover is not None and mover != threading.get_ident():
            for a in AXES:
                ax = self.axes[a]
                self.send_now(ax.device, ax.axis, "stop", note="stop")
            bound = max(s.stop_timeout_s() for s in (self.settings or {}).values())
            self._idle.wait(bound + 4 * self.bus.timeout_s + 1.0)
            return
        self._finish_stop()

    def _stop_all_quietly(self) -> None:
        """After a fault or a timeout: stop every axis, never masking the error at hand."""
        try:
            self._finish_stop()
        except DeviceError:
            pass

    def _finish_stop(self) -> None:
        """``stop`` every axis, wait (bounded) for idle; ``estop`` what is still busy."""
        with self._stop_lock:
            if self._halted:
                return
            settings = self._attach()
            for a in AXES:
                self._ask(a, "stop")
            bound = max(s.stop_timeout_s() for s in settings.values())
            deadline = self.clock.now() + bound
            busy = set(AXES)
            positions: dict[str, float] = {}
            while busy:
                for a in sorted(busy):
                    line = self._ask(a, "get pos")
                    if not line.busy:
                        busy.discard(a)
                        positions[a] = line.integer() * self.axes[a].microstep_mm
                if not busy or self.clock.now() >= deadline:
                    break
                self.clock.sleep(self.poll_interval_s)
            estopped = sorted(busy)
            for a in estopped:  # the last resort: still moving after the deceleration bound
                self._ask(a, "estop")
            self._halted = True
            if estopped:
                self._position_lost = True
                self._event(
                    "position_lost",
                    reason=f"estop on {estopped}: still busy {bound:.1f} s after 'stop'",
                )
            self._event(
                "stage_stopped",
                held=not estopped,
                state="estop" if estopped else "IDLE",
                positions_mm=positions,
                estop=estopped,
            )

    def close(self) -> None:
        """Nothing to release: the bus owner closes the port."""


def rejection_of(err: BaseException) -> str | None:
    """The ``RJ`` reason of a :class:`ZaberRejected`, else None."""
    return err.rejection if isinstance(err, ZaberRejected) else None
