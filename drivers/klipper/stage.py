"""The Klipper stage (:class:`KlipperStage`): a printer or CNC through Moonraker's HTTP API.

As Moonraker's and Klipper's documentation describe them (docs/reference.md §12):

- **State** from ``/printer/info``: ``ready``; ``startup`` (waited for,
  bounded); ``shutdown`` and ``error`` are
  :class:`~drivers.errors.EmergencyStopAlarm` naming Klipper's state message
  (a shutdown needs ``FIRMWARE_RESTART``, which orthod leaves to the operator).
- **Frames**: this stage's coordinates are the machine's own, the kinematic
  frame of ``toolhead.position`` and ``motion_report.live_position``. With a
  skew in force Klipper transforms every G-code position r to
  x − y·xy − z·(xz − xy·yz), y − z·yz, z; the driver sends the G-code
  position whose transform is the target (``gcode_move`` is the G-code
  frame), so a move lands where it was asked in machine coordinates either
  way, and a verification run measures the axes through the firmware's
  correction.
- **Moves**: ``/printer/gcode/script`` answers a ``G1`` once it is queued, and
  Klipper cannot cancel a queued move, so a move goes out as segments of
  about :data:`SEGMENT_S` of motion, at most two queued: the next is sent
  when the one before it is nearly done (``live_position`` has passed the
  end of the segment before), and a :meth:`stop` sends no more, so the
  stage stands within about a second, decelerated, position kept. The move
  ends with ``M400`` (answered when motion has ended) bounded by the
  remaining motion's duration × 1.5 + 5 s, and ``toolhead.position`` at the
  target.
- **Refusals**: a target outside ``travel_mm`` (default ``axis_minimum`` /
  ``axis_maximum``) is refused before anything is sent; Klipper's own "Move
  out of range" and "Must home axis first" are
  :class:`~drivers.errors.CommandRejected` naming the axis.
- **Emergency stop** only as the last resort (a stop whose ``M400`` is not
  answered in time): ``/printer/emergency_stop``, a ``position_lost`` event,
  and an error saying Klipper needs ``FIRMWARE_RESTART``.
- **Limits** from ``configfile.settings``: each stepper's step =
  rotation_distance / (full_steps_per_rotation × microsteps); ``max_velocity``,
  ``max_accel`` (Z: ``max_z_velocity``, ``max_z_accel``); the box
  ``axis_minimum``/``axis_maximum``.
- **Skew in force** read at connect (:mod:`drivers.klipper.skew`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import (
    AXES,
    AxisLimits,
    Clock,
    FirmwareCompensation,
    Stage,
    StageLimits,
    Vec3,
    vec3,
)
from drivers.bus import Bus
from drivers.errors import (
    CommandRejected,
    DeviceError,
    DeviceTimeout,
    EmergencyStopAlarm,
    MoveStopped,
    NotReferencedAlarm,
    StageError,
    TransportError,
)
from drivers.klipper.config import KlipperConfig
from drivers.klipper.moonraker import (
    MOVE_OUT_OF_RANGE,
    MUST_HOME,
    KlippyUnavailable,
    MoonrakerClient,
)
from drivers.klipper.skew import (
    PLANES,
    PRINTED_RESOLUTION,
    is_zero,
    parse_current_skew,
    profile_factors,
    set_skew_line,
)

#: motion per queued segment, s: a stop takes effect within about two of them
SEGMENT_S = 0.4
#: how long Klipper may take to come out of startup, s
STARTUP_WAIT_S = 30.0
#: at the target when within half a step of it (and this, for float noise), mm
AT_TARGET_SLACK_MM = 1e-6
_ZERO_SKEW = {"xy": 0.0, "xz": 0.0, "yz": 0.0}


def read_api_key(path: Path | None) -> str | None:
    """The first line of ``api_key_file`` (None without one)."""
    if path is None:
        return None
    try:
        key = path.read_text(encoding="utf-8").splitlines()[0].strip()
    except (OSError, IndexError, UnicodeDecodeError) as exc:
        raise TransportError(
            f"stage.api_key_file {path}: cannot read Moonraker's API key ({exc})", device="stage"
        ) from None
    return key or None


def trapezoid_s(length_mm: float, v_mm_s: float, a_mm_s2: float) -> float:
    """Duration of a rest-to-rest move with constant acceleration (Klipper's planner), s."""
    if length_mm <= 0:
        return 0.0
    if length_mm >= v_mm_s * v_mm_s / a_mm_s2:
        return length_mm / v_mm_s + v_mm_s / a_mm_s2
    return 2.0 * math.sqrt(length_mm / a_mm_s2)


class KlipperStage(Stage):
    """A Klipper machine through Moonraker; targets and positions in mm, machine
    (kinematic) coordinates."""

    controller_name = "Klipper"
    position_name = "Klipper toolhead.position"
    can_home = True

    def __init__(
        self,
        url: str,
        *,
        travel_mm: Mapping[str, tuple[float, float]] | None = None,
        feed_mm_min: float = 300.0,
        home_on_start: bool = False,
        api_key: str | None = None,
        timeout_s: float = 5.0,
        name: str = "stage",
        clock: Clock | None = None,
        poll_interval_s: float = 0.02,
        segment_s: float = SEGMENT_S,
    ) -> None:
        self.client = MoonrakerClient(url, api_key=api_key, timeout_s=timeout_s, name=name)
        self.name = name
        self._travel = (
            {k: (float(v[0]), float(v[1])) for k, v in travel_mm.items()} if travel_mm else None
        )
        self.feed_mm_min = float(feed_mm_min)
        self.home_on_start = home_on_start
        self.clock = clock or Clock()
        self.poll_interval_s = poll_interval_s
        self.segment_s = segment_s
        self._settings: dict[str, Any] | None = None
        self._toolhead: dict[str, Any] | None = None
        self._skew: dict[str, float] | None = None  # in force, read at connect
        self._skew_profile = ""
        self._ready = False
        self._stop = threading.Event()
        self._mover: int | None = None
        self._idle = threading.Event()
        self._idle.set()
        self._in_motion = False  # segments may still be queued in Klipper

    @classmethod
    def from_config(cls, cfg: KlipperConfig, bus: Bus | None = None) -> KlipperStage:
        """The registry's opener: the section names its own transport (``url``), no bus."""
        return cls(
            cfg.url,
            travel_mm=None if cfg.travel_mm is None else dict(cfg.travel_mm.items()),
            feed_mm_min=cfg.feed_mm_min,
            home_on_start=cfg.home_on_start,
            api_key=read_api_key(cfg.api_key_file),
            timeout_s=cfg.timeout_s,
        )

    # -- the printer's state ------------------------------------------------------------
    def _shutdown_error(self, state: str, message: str) -> EmergencyStopAlarm:
        text = message.splitlines()[0] if message else state
        return EmergencyStopAlarm(
            state,
            f"Klipper is in {state}: {text}; it needs FIRMWARE_RESTART (from its console, "
            "e.g. Mainsail or Fluidd) once the cause is cleared, then homing",
            device=self.name,
        )

    def _wait_ready(self) -> None:
        """Klippy ready, waiting out a startup (bounded); shutdown and error raise."""
        deadline = time.monotonic() + STARTUP_WAIT_S
        while True:
            try:
                info = self.client.info()
            except KlippyUnavailable:
                info = None
            if info is not None and info.state == "ready":
                return
            if info is not None and info.state in ("shutdown", "error"):
                raise self._shutdown_error(info.state, info.state_message)
            if time.monotonic() > deadline:
                state = info.state if info is not None else "disconnected"
                raise DeviceTimeout(
                    f"Klipper did not become ready within {STARTUP_WAIT_S:.0f} s (state {state})",
                    device=self.name,
                )
            time.sleep(0.1)

    def _read_machine(self) -> None:
        status = self.client.query({"configfile": ["settings"], "toolhead": None})
        settings = status.get("configfile", {}).get("settings")
        toolhead = status.get("toolhead")
        if not isinstance(settings, dict) or not isinstance(toolhead, dict):
            raise StageError(
                "Moonraker answered without configfile.settings or toolhead: is this Klipper?",
                device=self.name,
            )
        self._settings = settings
        self._toolhead = toolhead

    def _machine(self) -> tuple[dict[str, Any], dict[str, Any]]:
        if self._settings is None or self._toolhead is None:
            self._read_machine()
        assert self._settings is not None and self._toolhead is not None
        return self._settings, self._toolhead

    # -- Stage: travel, limits ----------------------------------------------------------
    @property
    def travel_mm(self) -> Mapping[str, tuple[float, float]]:
        """The bench file's ``travel_mm``, else the printer's axis_minimum/axis_maximum."""
        if self._travel is None:
            _, toolhead = self._machine()
            lo, hi = toolhead["axis_minimum"], toolhead["axis_maximum"]
            self._travel = {a: (float(lo[i]), float(hi[i])) for i, a in enumerate(AXES)}
        return self._travel

    @travel_mm.setter
    def travel_mm(self, value: Mapping[str, tuple[float, float]]) -> None:
        self._travel = {k: (float(v[0]), float(v[1])) for k, v in value.items()}

    def limits(self) -> StageLimits:
        """Step, rate, acceleration and box per axis, from configfile.settings and toolhead."""
        settings, toolhead = self._machine()
        printer = settings.get("printer", {})
        axes = []
        for i, axis in enumerate(AXES):
            stepper = settings.get(f"stepper_{axis}", {})
            try:
                step = float(stepper["rotation_distance"]) / (
                    float(stepper.get("full_steps_per_rotation", 200))
                    * float(stepper.get("microsteps"))
                )
            except (KeyError, TypeError, ValueError, ZeroDivisionError):
                step = None
            v = float(toolhead.get("max_velocity") or printer.get("max_velocity") or 0) or None
            a = float(toolhead.get("max_accel") or printer.get("max_accel") or 0) or None
            if axis == "z":
                vz, az = printer.get("max_z_velocity"), printer.get("max_z_accel")
                v = min(v, float(vz)) if v and vz else v
                a = min(a, float(az)) if a and az else a
            box = (float(toolhead["axis_minimum"][i]), float(toolhead["axis_maximum"][i]))
            axes.append(
                AxisLimits(
                    step_mm=step,
                    max_rate_mm_min=None if v is None else v * 60.0,
                    accel_mm_s2=a,
                    box_mm=box,
                )
            )
        return StageLimits(
            x=axes[0],
            y=axes[1],
            z=axes[2],
            controller="Klipper",
            source="Klipper configfile.settings (rotation_distance / (full_steps_per_rotation "
            "× microsteps)) of the connected printer",
            rate_settings=("max_velocity", "max_velocity", "max_z_velocity"),
            box_name="Klipper's axis_minimum/axis_maximum box",
            box_note="(position_min/position_max of its steppers); Klipper refuses a move "
            "outside it with 'Move out of range'",
        )

    def _rate_accel(self, delta: np.ndarray) -> tuple[float, float]:
        """The speed (mm/s) and acceleration Klipper will use along ``delta``."""
        limits = self.limits()
        v = self.feed_mm_min / 60.0
        a = math.inf
        length = float(np.linalg.norm(delta))
        for i, ax in enumerate(limits.axes):
            share = abs(delta[i]) / length if length > 0 else 0.0
            if share > 0 and ax.max_rate_mm_min:
                v = min(v, ax.max_rate_mm_min / 60.0 / share)
            if share > 0 and ax.accel_mm_s2:
                a = min(a, ax.accel_mm_s2 / share)
        return v, (a if math.isfinite(a) else 1000.0)

    # -- Stage: skew in force -----------------------------------------------------------
    def _read_skew(self) -> dict[str, float]:
        """The factors in force: GET_CURRENT_SKEW (6 decimals), refined by the current
        profile's full values where they agree with it."""
        status = self.client.query(
            {
                "skew_correction": None,
                "configfile": ["settings", "save_config_pending_items"],
            }
        )
        if "skew_correction" not in status:
            self._skew_profile = ""
            return dict(_ZERO_SKEW)  # no [skew_correction] section: nothing can be in force
        self.client.script("GET_CURRENT_SKEW")
        printed = None
        for item in reversed(self.client.gcode_store(10)):
            printed = parse_current_skew(str(item.get("message", "")))
            if printed is not None:
                break
        if printed is None:
            raise StageError(
                "GET_CURRENT_SKEW gave no answer in Moonraker's gcode_store", device=self.name
            )
        name = str(status["skew_correction"].get("current_profile_name") or "")
        cfg = status.get("configfile", {})
        section = f"skew_correction {name}"
        full = profile_factors((cfg.get("save_config_pending_items") or {}).get(section))
        full = full or profile_factors((cfg.get("settings") or {}).get(section))
        if (
            name
            and full is not None
            and all(abs(full[p] - printed[p]) <= PRINTED_RESOLUTION for p in PLANES)
        ):
            self._skew_profile = name
            return full
        self._skew_profile = ""
        return printed

    def firmware_compensation(self) -> FirmwareCompensation | None:
        """The skew correction Klipper applies to every move now (None: none in force)."""
        self._wait_ready()
        skew = self._read_skew()
        self._skew = skew
        if is_zero(skew):
            return None
        return FirmwareCompensation(
            xy=skew["xy"],
            xz=skew["xz"],
            yz=skew["yz"],
            profile=self._skew_profile,
            clear_hint="SET_SKEW CLEAR=1 at Klipper's console (and SKEW_PROFILE REMOVE="
            + (self._skew_profile or "NAME")
            + " then SAVE_CONFIG, so that no start G-code loads it again)",
        )

    def hold_compensation(
        self, factors: Mapping[str, float], *, profile: str, save: bool
    ) -> FirmwareCompensation:
        """Put ``factors`` (xy, xz, yz) in force: SET_SKEW, SKEW_PROFILE SAVE=profile, and with
        ``save`` SAVE_CONFIG (Klipper restarts) and SKEW_PROFILE LOAD; read back what is in
        force."""
        self._wait_ready()
        self.client.script(set_skew_line(factors))
        self.client.script(f"SKEW_PROFILE SAVE={profile}")
        if save:
            self.client.script("SAVE_CONFIG")
            self._ready = False
            self._settings = self._toolhead = None
            time.sleep(0.05)  # Klipper leaves ready as it restarts
            self._wait_ready()
            # the factors in force are host state: a restart clears them, the profile stays
            self.client.script(f"SKEW_PROFILE LOAD={profile}")
        held = self.firmware_compensation()
        if held is None:
            return FirmwareCompensation(0.0, 0.0, 0.0, profile=profile, clear_hint="")
        return held

    def _gcode_of(self, q: np.ndarray) -> np.ndarray:
        """The G-code position whose skew transform is the machine position ``q``."""
        f = self._skew or _ZERO_SKEW
        x, y, z = q
        return np.array([x + y * f["xy"] + z * f["xz"], y + z * f["yz"], z])

    # -- Stage: connect, home -------------------------------------------------------
    def _homed_axes(self) -> str:
        status = self.client.query({"toolhead": ["homed_axes"]})
        return str(status.get("toolhead", {}).get("homed_axes", ""))

    def connect(self) -> None:
        """Klippy ready, the machine's settings and the skew in force read, G90; homes
        (G28) when ``home_on_start`` and an axis is not homed, else an unhomed axis is
        refused naming it."""
        self._stop.clear()
        self._wait_ready()
        self._read_machine()
        self._skew = self._read_skew()
        homed = self._homed_axes()
        missing = [a for a in AXES if a not in homed]
        if missing and self.home_on_start:
            self._home_cycle()
        elif missing:
            raise NotReferencedAlarm(
                MUST_HOME,
                f"Klipper: axes {', '.join(missing)} not homed (Must home axis first): run "
                "`orthod devices home BENCH.yaml` (G28) or set stage.home_on_start: true",
                axis=missing[0],
                device=self.name,
            )
        self.client.script("G90")
        self._ready = True

    def _home_cycle(self) -> None:
        settings, _ = self._machine()
        spans = [hi - lo for lo, hi in self.travel_mm.values()]
        speed = min(
            float(settings.get(f"stepper_{a}", {}).get("homing_speed", 5.0) or 5.0) for a in AXES
        )
        timeout = sum(spans) / max(speed, 1e-3) * 1.5 + 10.0
        self._begin_motion()
        try:
            self.client.script("G28", timeout_s=timeout)
            self.client.script("M400", timeout_s=timeout)
        finally:
            self._end_motion()
        self._toolhead = None
        self.emit_event("homed")

    def home(self) -> None:
        """G28 (all axes), returning once homed."""
        self._stop.clear()
        self._wait_ready()
        self._read_machine()
        self._skew = self._read_skew()
        self._home_cycle()
        self.client.script("G90")
        self._ready = True

    # -- Stage: position, move, stop ------------------------------------------------------
    def position(self) -> Vec3:
        """``toolhead.position`` (machine/kinematic frame, mm): one status query, nothing sent."""
        status = self.client.query({"toolhead": ["position"], "webhooks": None})
        hooks = status.get("webhooks", {})
        if hooks.get("state") in ("shutdown", "error"):
            raise self._shutdown_error(str(hooks["state"]), str(hooks.get("state_message", "")))
        pos = status.get("toolhead", {}).get("position")
        if not isinstance(pos, list) or len(pos) < 3:
            raise StageError("Moonraker gave no toolhead.position", device=self.name)
        return vec3(pos[:3])

    def _live(self) -> np.ndarray:
        status = self.client.query({"motion_report": ["live_position"], "webhooks": None})
        hooks = status.get("webhooks", {})
        if hooks.get("state") in ("shutdown", "error"):
            self._in_motion = False
            raise self._shutdown_error(str(hooks["state"]), str(hooks.get("state_message", "")))
        live = status.get("motion_report", {}).get("live_position")
        if not isinstance(live, list) or len(live) < 3:
            raise StageError("Moonraker gave no motion_report.live_position", device=self.name)
        return np.array(live[:3], dtype=float)

    def _begin_motion(self) -> None:
        self._mover = threading.get_ident()
        self._idle.clear()

    def _end_motion(self) -> None:
        self._mover = None
        self._idle.set()

    def _script(self, text: str, *, timeout_s: float | None = None) -> None:
        """A script, its shutdown answer turned into the typed alarm."""
        try:
            self.client.script(text, timeout_s=timeout_s)
        except CommandRejected as exc:
            info = self.client.info()
            if info.state in ("shutdown", "error"):
                self._in_motion = False
                raise self._shutdown_error(info.state, info.state_message) from None
            raise self._named(exc) from None

    def _named(self, exc: CommandRejected) -> CommandRejected:
        """Klipper's refusal, naming the axis it concerns (machine coordinates)."""
        text = exc.reason
        if exc.code == MOVE_OUT_OF_RANGE:
            try:
                values = [float(v) for v in text.split(":", 2)[-1].split()[:3]]
                box = self.limits().box_mm or {}
                out = [
                    f"{a}={v:.3f} mm outside [{box[a][0]:g}, {box[a][1]:g}]"
                    for a, v in zip(AXES, values, strict=True)
                    if a in box and not box[a][0] - 1e-9 <= v <= box[a][1] + 1e-9
                ]
            except (ValueError, DeviceError):
                out = []
            if out:
                text += f" ({'; '.join(out)}: Klipper's axis_minimum/axis_maximum)"
        elif exc.code == MUST_HOME:
            try:
                homed = self._homed_axes()
                missing = [a for a in AXES if a not in homed]
            except DeviceError:
                missing = []
            if missing:
                text += f" (axes {', '.join(missing)} not homed: run `orthod devices home`)"
        return CommandRejected(exc.code, text, device=self.name, request=exc.request)

    def move_to(self, target: Vec3) -> None:
        """Absolute move in machine coordinates; returns once the motion has ended
        (M400) with ``toolhead.position`` at the target."""
        q = np.array(vec3(target), dtype=float)
        self.check_target(vec3(q))  # before anything is sent, connect included
        if not self._ready:
            self.connect()
        self._stop.clear()
        start = np.array(self.position(), dtype=float)
        delta = q - start
        length = float(np.linalg.norm(delta))
        v, a = self._rate_accel(delta)
        seg_len = max(v * self.segment_s, 1e-3)
        count = max(1, math.ceil(length / seg_len - 1e-9))
        ends = [start + delta * (k / count) for k in range(1, count + 1)]
        feed = f"F{self.feed_mm_min:g}"
        self._begin_motion()
        try:
            queued: deque[float] = deque()  # distance along the move where each queued one ends
            sent = 0
            while sent < count or queued:
                if self._stop.is_set():
                    break
                if queued:
                    live = self._live()
                    s_live = float((live - start) @ delta) / length if length > 0 else 0.0
                    while queued and s_live >= queued[0] - 1e-6:
                        queued.popleft()
                if sent < count and len(queued) <= 1:
                    g = self._gcode_of(ends[sent])
                    self._in_motion = True
                    self._script(
                        "G1 "
                        + " ".join(f"{ax}{v_:.6f}" for ax, v_ in zip("XYZ", g, strict=True))
                        + f" {feed}"
                    )
                    sent += 1
                    queued.append(length * sent / count)
                    continue
                if sent == count:
                    break
                self.clock.sleep(self.poll_interval_s)
            remaining = trapezoid_s(seg_len * max(len(queued), 1), v, a)
            self._wait_motion_end(remaining)
        finally:
            self._end_motion()
        if self._stop.is_set():
            self.emit_event("stage_stopped", held=True, state="stopped")
            raise MoveStopped(
                "move stopped: no further segment was queued; Klipper decelerated and kept its "
                "position",
                device=self.name,
            )
        self._check_at(q)

    def _wait_motion_end(self, remaining_s: float) -> None:
        """M400, bounded by the remaining motion × 1.5 + 5 s; if Klipper does not answer,
        the last resort: its emergency stop."""
        bound = remaining_s * 1.5 + 5.0
        try:
            self._script("M400", timeout_s=bound)
        except DeviceTimeout:
            self._last_resort(f"M400 not answered within {bound:.1f} s")
        self._in_motion = False

    def _last_resort(self, why: str) -> None:
        try:
            self.client.emergency_stop()
        finally:
            self._in_motion = False
            self._ready = False
            self.emit_event("position_lost", reason=f"emergency stop: {why}")
        raise EmergencyStopAlarm(
            "emergency_stop",
            f"{why}: orthod sent Klipper's emergency stop; Klipper is shut down and needs "
            "FIRMWARE_RESTART, then homing",
            device=self.name,
        )

    def _check_at(self, q: np.ndarray) -> None:
        pos = np.array(self.position(), dtype=float)
        limits = self.limits()
        half = np.array([(ax.step_mm or 0.0) / 2 for ax in limits.axes])
        if np.any(np.abs(pos - q) > half + AT_TARGET_SLACK_MM):
            raise StageError(
                "stopped at ({:.4f}, {:.4f}, {:.4f}) mm, not at the target "
                "({:.4f}, {:.4f}, {:.4f}) mm".format(*pos, *q),
                device=self.name,
            )

    def stop(self) -> None:
        """Stop: queue nothing more, then wait (M400, bounded) for the queued segments
        to end — Klipper decelerates and keeps its position. Any thread."""
        self._stop.set()
        mover = self._mover
        if mover is not None and mover != threading.get_ident():
            self._idle.wait(2 * self.segment_s * 1.5 + 2 * self.client.timeout_s + 6.0)
            return
        if self._in_motion:
            # the mover was unwound (a signal): what it queued still runs out, bounded
            self._wait_motion_end(2 * self.segment_s)
            self.emit_event("stage_stopped", held=True, state="stopped")

    def close(self) -> None:
        self.client.close()
