"""The emulated Klipper host (klippy) behind Moonraker: G-code, toolhead, skew, config.

Written from Klipper's documentation (klipper3d.org: G-Codes, Status
Reference, Skew Correction, Config Reference, Kinematics) and Moonraker's web
API documentation (docs/external_api/printer.md); each behaviour names its
source:

- **States** (Status Reference, ``webhooks``; Moonraker ``/printer/info``):
  ``ready``, ``startup``, ``shutdown``, ``error`` with a ``state_message``.
  ``/printer/emergency_stop`` "will immediately halt the printer and put it in
  a shutdown state"; a shutdown lasts until ``FIRMWARE_RESTART`` (G-Codes:
  "FIRMWARE_RESTART: ... useful for recovering from a shutdown"). In a
  shutdown every other command fails with the state message, which ends, as
  Klipper prints it, with the advice to use ``FIRMWARE_RESTART``. A restart
  (``RESTART``, ``FIRMWARE_RESTART``, ``SAVE_CONFIG``) passes through
  ``startup`` (Moonraker: "Klippy is currently in its startup phase") and
  loses the homing and the skew in force (the factors are host state;
  profiles are reloaded from the saved config).
- **G-code answered when processed** (Moonraker ``/printer/gcode/script``:
  "returns when the command or series of commands have completed"): a ``G1``
  completes once the move is in the toolhead's queue, not when the motion
  ends; ``M400`` (G-Codes: "Wait for current moves to finish") returns once
  the queue has run out. Several lines in one script run in order; the first
  error ends the script.
- **Moves** (G-Codes ``G1 [X<pos>] [Y<pos>] [Z<pos>] [F<speed>]``, ``G90``
  / ``G91``, ``G28``, ``M114``; Kinematics: "Klipper implements constant
  acceleration": a trapezoid of ``max_accel`` up to ``min(F/60,
  max_velocity)``, cartesian Z also limited by ``max_z_velocity`` /
  ``max_z_accel`` in proportion to the move's Z share). Each queued move here
  runs from rest to rest (no lookahead junctions: conservative timing).
- **Errors** (Klipper's own texts, kinematics' ``check_move``): a target
  outside ``position_min``/``position_max`` is ``Move out of range: x y z
  [e]`` and a move of an unhomed axis ``Must home axis first: x y z [e]``
  (kinematic end position, 3 decimals), both before anything moves.
- **Status** (Status Reference): ``toolhead.position`` (last commanded
  position in the config's coordinate system, i.e. after the skew
  transform), ``homed_axes``, ``axis_minimum``/``axis_maximum``,
  ``max_velocity``, ``max_accel``; ``motion_report.live_position`` (the
  requested position interpolated to now, also the kinematic frame);
  ``gcode_move.gcode_position`` (the G-code frame: "positions that one might
  directly send to a G1 command"), ``position``, ``homing_origin``,
  ``speed``, ``absolute_coordinates``; ``configfile.settings`` /
  ``config`` / ``save_config_pending`` / ``save_config_pending_items``;
  ``skew_correction.current_profile_name``; ``webhooks.state`` /
  ``state_message``.
- **Steps** (Rotation Distance: "full_steps_per_rotation × microsteps" steps
  per ``rotation_distance``): the carriage lands on whole microsteps; the
  reported positions are the requested ones, not rounded.
- **Skew correction** (Skew Correction guide, G-Codes ``[skew_correction]``;
  the transform of docs/reference.md §9, ported by Klipper from Marlin's
  planner): every move's G-code position r is sent to the kinematics as
  ``x − y·xy − z·(xz − xy·yz), y − z·yz, z``; reading back, the G-code
  position of kinematic q is ``x + y·xy + z·xz, y + z·yz, z``.
  ``SET_SKEW XY=ac,bd,ad XZ=… YZ=…`` sets each given plane's factor from the
  three lengths of a printed square (planes not given keep theirs);
  ``SET_SKEW CLEAR=1`` zeroes all three; ``GET_CURRENT_SKEW`` reports them;
  ``SKEW_PROFILE SAVE=name`` keeps the factors in a profile for the session
  and marks ``[skew_correction name]`` (``xy_skew``, ``xz_skew``, ``yz_skew``)
  pending for ``SAVE_CONFIG``; ``LOAD=name`` puts a profile in force;
  ``REMOVE=name`` deletes it (the factors in force stay). ``SAVE_CONFIG``
  writes the pending items and restarts.

The factor from three lengths is orthod's own derivation
(:func:`orthod.machine.transform.skew_factor_from_lengths` would be an upward
import): angle A of the parallelogram ABCD from its diagonals AC, BD and
side AD by the parallelogram law and the law of cosines, factor cot(A).

Positions: the printer's kinematic coordinates are the model's stage axis
coordinates (:class:`~sim_backends.bench.BenchModel`); when a move ends, or
is cut short by an emergency stop, the carriage's new place (whole steps) is
handed to :meth:`BenchModel.move`, so the rulers show where it went. Motion
follows ``clock`` (model seconds); restarts take ``restart_s`` wall seconds.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.base import AXES, Clock
from sim_backends.bench import BenchModel
from sim_backends.steps import lround
from sim_backends.wire.faults import KlipperFaults
from sim_backends.wire.grbl.motion import Move

#: Klipper's text after a shutdown's reason (klippy.py's message_shutdown)
SHUTDOWN_ADVICE = (
    "\nOnce the underlying issue is corrected, use the\n"
    '"FIRMWARE_RESTART" command to reset the firmware, reload the\n'
    "config, and restart the host software.\n"
    "Printer is shutdown\n"
)
READY_MESSAGE = "Printer is ready"
STARTUP_MESSAGE = "Printer is not ready\nThe klippy host software is attempting to connect."
#: the reason webhooks' emergency stop gives (Moonraker /printer/emergency_stop)
ESTOP_REASON = "Shutdown due to webhooks request"
M112_REASON = "Shutdown due to M112 command"


class KlipperCommandError(Exception):
    """A G-code command failed; ``message`` is Klipper's text (Moonraker answers 400)."""

    def __init__(self, message: str) -> None:
        self.message = message
        super().__init__(message)


class KlippyNotReady(Exception):
    """The host is restarting: Moonraker has no Klippy connection to forward to (503)."""


def skew_factor(ac: float, bd: float, ad: float) -> float:
    """cot(A) of a parallelogram ABCD from its diagonals AC, BD and its side AD (mm),
    the number SET_SKEW's three lengths mean (Klipper's Skew Correction document).

    Worked from coordinates, independently of orthod's own
    :func:`orthod.machine.transform.skew_factor_from_lengths` (the emulator checks
    it): A = (0, 0), D = (AD, 0), B = (u, v) with v > 0 and C = B + D. The two
    circles |B + D| = AC and |B − D| = BD give, subtracted, 4·AD·u = AC² − BD²;
    then v = √(BD² − (u − AD)²), and the factor is the run of AB over its rise, u / v.
    """
    if not ad > 0:
        raise ValueError("the lengths do not form a parallelogram")
    u = (ac * ac - bd * bd) / (4.0 * ad)
    rise2 = bd * bd - (u - ad) ** 2
    if not rise2 > 0:
        raise ValueError("the lengths do not form a parallelogram")
    return u / math.sqrt(rise2)


@dataclass
class KlipperConfig:
    """printer.cfg of the emulated machine (Config Reference: [printer], [stepper_*])."""

    position_min: tuple[float, float, float]
    position_max: tuple[float, float, float]
    position_endstop: tuple[float, float, float]
    max_velocity: float = 300.0  # mm/s
    max_accel: float = 3000.0  # mm/s²
    max_z_velocity: float = 25.0
    max_z_accel: float = 100.0
    rotation_distance: tuple[float, float, float] = (40.0, 40.0, 8.0)
    full_steps_per_rotation: int = 200
    microsteps: int = 16
    homing_speed: float = 5.0  # mm/s
    skew_correction: bool = True  # a [skew_correction] section exists
    #: persisted profiles: name -> {"xy_skew", "xz_skew", "yz_skew"}
    saved_profiles: dict[str, dict[str, float]] = field(default_factory=dict)

    def step_mm(self) -> np.ndarray:
        steps = self.full_steps_per_rotation * self.microsteps
        return np.array([r / steps for r in self.rotation_distance], dtype=float)

    def settings(self) -> dict[str, dict[str, Any]]:
        """``configfile.settings``: parsed values, lower-case names (Status Reference)."""
        out: dict[str, dict[str, Any]] = {
            "printer": {
                "kinematics": "cartesian",
                "max_velocity": self.max_velocity,
                "max_accel": self.max_accel,
                "max_z_velocity": self.max_z_velocity,
                "max_z_accel": self.max_z_accel,
            }
        }
        for i, axis in enumerate(AXES):
            out[f"stepper_{axis}"] = {
                "rotation_distance": self.rotation_distance[i],
                "full_steps_per_rotation": self.full_steps_per_rotation,
                "microsteps": self.microsteps,
                "position_min": self.position_min[i],
                "position_max": self.position_max[i],
                "position_endstop": self.position_endstop[i],
                "homing_speed": self.homing_speed,
            }
        if self.skew_correction:
            out["skew_correction"] = {}
            for name, prof in self.saved_profiles.items():
                out[f"skew_correction {name}"] = dict(prof)
        return out


def _raw(settings: dict[str, dict[str, Any]]) -> dict[str, dict[str, str]]:
    """``configfile.config``: the same options as the strings the file holds."""
    return {sec: {k: str(v) for k, v in opts.items()} for sec, opts in settings.items()}


_WORD = re.compile(r"([A-Z])\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)")


def _split_params(rest: str) -> dict[str, str]:
    """Extended-command parameters ``NAME=value`` (G-Codes: "KEY=value" form)."""
    out: dict[str, str] = {}
    for part in rest.split():
        if "=" not in part:
            raise KlipperCommandError(f"Malformed command parameter '{part}'")
        key, value = part.split("=", 1)
        out[key.upper()] = value
    return out


class KlippyHost:
    """The host's state; every method takes the lock. ``on_response`` receives
    each message the host "responds" (the console / Moonraker's gcode_store)."""

    def __init__(
        self,
        model: BenchModel,
        config: KlipperConfig,
        clock: Clock,
        *,
        faults: KlipperFaults | None = None,
        homed: bool = False,
        restart_s: float = 0.2,
        on_response: Callable[[str], None] | None = None,
    ) -> None:
        self.model = model
        self.config = config
        self.clock = clock
        self.faults = faults or KlipperFaults()
        self.restart_s = restart_s
        self.on_response = on_response or (lambda _msg: None)
        self._lock = threading.RLock()
        self._gcode_lock = threading.Lock()  # one script at a time, as klippy's gcode mutex
        self.state = "ready"
        self.state_message = READY_MESSAGE
        self._ready_at = 0.0  # wall time a restart ends
        self.moves = 0  # G1 moves queued, for faults
        self.scripts: list[str] = []  # every script received, in order (tests read it)
        self._boot(homed=homed, carriage=np.array(model.commanded, dtype=float))

    # -- boot / restart -------------------------------------------------------------
    def _boot(self, *, homed: bool, carriage: np.ndarray) -> None:
        self.homed = set(AXES) if homed else set()
        # Before homing Klipper's toolhead believes it is at 0 (toolhead.py's initial
        # commanded position); once homed the kinematic position is the carriage's.
        self.kin = carriage.copy() if homed else np.zeros(3)
        self.queue: list[Move] = []
        self.absolute = True
        self.speed = 25.0  # mm/s (gcode_move's default speed)
        self.homing_origin = np.zeros(3)
        self.skew = {"xy": 0.0, "xz": 0.0, "yz": 0.0}
        self.profiles = {k: dict(v) for k, v in self.config.saved_profiles.items()}
        self.profile_name = ""
        self.pending: dict[str, dict[str, str] | None] = {}
        self._last_gcode = self._unskew(self.kin)

    def _restart(self) -> None:
        """A host restart: startup for ``restart_s`` (wall), then ready, unhomed."""
        with self._lock:
            self._halt_motion()
            self._boot(homed=False, carriage=np.array(self.model.commanded, dtype=float))
            self.state = "startup"
            self.state_message = STARTUP_MESSAGE
            self._ready_at = time.monotonic() + self.restart_s

    def _tick_state(self) -> None:
        if self.state == "startup" and time.monotonic() >= self._ready_at:
            self.state = "ready"
            self.state_message = READY_MESSAGE

    def info(self) -> dict[str, Any]:
        """Moonraker ``/printer/info``."""
        with self._lock:
            self._tick_state()
            return {
                "state": self.state,
                "state_message": self.state_message,
                "hostname": "orthod-sim",
                "software_version": "v0.12.0-orthod-sim",
                "cpu_info": "emulated",
                "klipper_path": "/sim/klipper",
                "python_path": "/sim/python",
                "log_file": "/sim/klippy.log",
                "config_file": "/sim/printer.cfg",
            }

    def shutdown(self, reason: str) -> None:
        """Halt now (steppers stop where they are) and stay shut down until FIRMWARE_RESTART."""
        with self._lock:
            self._halt_motion()
            self.state = "shutdown"
            self.state_message = reason + SHUTDOWN_ADVICE
            self.homed = set()
            self.on_response("!! " + reason)

    def firmware_restart(self) -> None:
        self._restart()

    # -- transforms -----------------------------------------------------------------
    def _skew(self, r: np.ndarray) -> np.ndarray:
        """G-code frame → kinematic (the transform of Klipper's skew_correction)."""
        xy, xz, yz = self.skew["xy"], self.skew["xz"], self.skew["yz"]
        x, y, z = r
        return np.array([x - y * xy - z * (xz - xy * yz), y - z * yz, z])

    def _unskew(self, q: np.ndarray) -> np.ndarray:
        xy, xz, yz = self.skew["xy"], self.skew["xz"], self.skew["yz"]
        x, y, z = q
        return np.array([x + y * xy + z * xz, y + z * yz, z])

    # -- motion ---------------------------------------------------------------------
    def advance(self) -> None:
        """Bring the queue up to ``clock.now()``: finished moves land the carriage."""
        with self._lock:
            self._tick_state()
            now = self.clock.now()
            while self.queue:
                mv = self.queue[0]
                if mv.alarm_at is not None and now >= mv.t0 + mv.alarm_at:
                    # the injected fault: the MCU shuts down here, mid-move
                    here = mv.position(mv.t0 + mv.alarm_at)
                    self._land(here)
                    self.kin = here
                    self.queue = []
                    self.shutdown(self.faults.shutdown_message)
                    return
                if now < mv.t0 + mv.duration:
                    break
                self._land(mv.target)
                self.queue.pop(0)
                if self.queue:
                    self.queue[0].t0 = max(self.queue[0].t0, mv.t0 + mv.duration)

    def _land(self, q: np.ndarray) -> None:
        """The carriage stops at ``q`` (kinematic mm), on whole microsteps."""
        step = self.config.step_mm()
        landed = np.array([lround(v / s) * s for v, s in zip(q, step, strict=True)])
        if not np.allclose(landed, self.model.commanded, atol=1e-12):
            self.model.move((float(landed[0]), float(landed[1]), float(landed[2])))

    def live_position(self) -> np.ndarray:
        """Requested kinematic position now (motion_report.live_position)."""
        with self._lock:
            self.advance()
            if self.queue:
                return self.queue[0].position(self.clock.now())
            return self.kin.copy()

    def live_velocity(self) -> float:
        with self._lock:
            self.advance()
            return self.queue[0].speed_now(self.clock.now()) if self.queue else 0.0

    def _halt_motion(self) -> None:
        """Steppers stop at once (emergency stop: no deceleration), queue flushed."""
        if self.queue:
            here = self.queue[0].position(self.clock.now())
            self._land(here)
            self.kin = here
            self.queue = []

    def busy(self) -> bool:
        with self._lock:
            self.advance()
            return bool(self.queue)

    def _limits(self, delta: np.ndarray) -> tuple[float, float]:
        """Velocity and acceleration caps of a move along ``delta`` (cartesian kinematics)."""
        cfg = self.config
        length = float(np.linalg.norm(delta))
        v, a = cfg.max_velocity, cfg.max_accel
        if length > 0 and abs(delta[2]) > 0:
            share = abs(delta[2]) / length
            v = min(v, cfg.max_z_velocity / share)
            a = min(a, cfg.max_z_accel / share)
        return v, a

    def _queue_move(self, kin_target: np.ndarray, speed: float) -> None:
        cfg = self.config
        # cartesian check_move: only the axes that move are checked; an unhomed
        # axis has no range at all
        for i, axis in enumerate(AXES):
            if abs(kin_target[i] - self.kin[i]) <= 1e-12:
                continue
            if axis not in self.homed:
                raise KlipperCommandError(self._move_error("Must home axis first", kin_target))
            if not cfg.position_min[i] - 1e-9 <= kin_target[i] <= cfg.position_max[i] + 1e-9:
                raise KlipperCommandError(self._move_error("Move out of range", kin_target))
        delta = kin_target - self.kin
        if float(np.linalg.norm(delta)) <= 0:
            return
        v_cap, accel = self._limits(delta)
        now = self.clock.now()
        t0 = self.queue[-1].t0 + self.queue[-1].duration if self.queue else now
        mv = Move(self.kin, kin_target, min(speed, v_cap), accel, max(t0, now))
        self.moves += 1
        self.queue.append(mv)
        self.kin = kin_target.copy()
        if self.faults.shutdown_at_move == self.moves:
            mv.alarm_at = 0.5 * mv.duration  # half-way through this move

    @staticmethod
    def _move_error(text: str, q: np.ndarray) -> str:
        return f"{text}: {q[0]:.3f} {q[1]:.3f} {q[2]:.3f} [0.000]"

    def wait_moves(self, deadline_s: float | None = None) -> None:
        """M400: block until the queue has run out (or a shutdown ends the wait)."""
        while True:
            with self._lock:
                self.advance()
                if self.state != "ready":
                    raise KlipperCommandError(self.state_message)
                if not self.queue:
                    return
            if deadline_s is not None and time.monotonic() > deadline_s:
                raise KlipperCommandError("Timeout waiting for moves")
            time.sleep(0.002)

    # -- G-code ---------------------------------------------------------------------
    def run_script(self, script: str) -> None:
        """Run the lines of one script in order; the first error ends it (raises)."""
        with self._gcode_lock:
            self.scripts.append(script)
            for raw in script.splitlines():
                line = raw.split(";", 1)[0].strip()
                if line:
                    self._run_line(line)

    def _run_line(self, line: str) -> None:
        head, _, rest = line.partition(" ")
        cmd = head.upper()
        with self._lock:
            self._tick_state()
            if self.state == "startup":
                raise KlippyNotReady()
            if cmd == "FIRMWARE_RESTART":
                self._restart()
                return
            if cmd == "RESTART" and self.state == "ready":
                self._restart()
                return
            if self.state != "ready":
                raise KlipperCommandError(self.state_message)
        if cmd == "M400":
            self.wait_moves()
            return
        with self._lock:
            handler = self._handlers().get(cmd)
            if handler is None:
                raise KlipperCommandError(f'Unknown command:"{cmd}"')
            handler(rest)

    def _handlers(self) -> dict[str, Callable[[str], None]]:
        return {
            "G0": self._g1,
            "G1": self._g1,
            "G90": lambda _r: setattr(self, "absolute", True),
            "G91": lambda _r: setattr(self, "absolute", False),
            "G21": lambda _r: None,
            "G28": self._g28,
            "M114": self._m114,
            "M112": lambda _r: self.shutdown(M112_REASON),
            "SET_SKEW": self._set_skew,
            "GET_CURRENT_SKEW": self._get_current_skew,
            "SKEW_PROFILE": self._skew_profile,
            "SAVE_CONFIG": self._save_config,
        }

    def _gcode_position(self) -> np.ndarray:
        return np.asarray(self._last_gcode - self.homing_origin)

    def _g1(self, rest: str) -> None:
        words = {k: float(v) for k, v in _WORD.findall(rest.upper())}
        target = self._last_gcode.copy()
        for i, axis in enumerate("XYZ"):
            if axis in words:
                if self.absolute:
                    target[i] = words[axis] + self.homing_origin[i]
                else:
                    target[i] = target[i] + words[axis]
        if "F" in words:
            if words["F"] <= 0:
                raise KlipperCommandError(f"Invalid speed in '{rest.strip()}'")
            self.speed = words["F"] / 60.0
        kin_target = self._skew(target)
        self._queue_move(kin_target, self.speed)
        self._last_gcode = target

    def _g28(self, rest: str) -> None:
        """Home the axes named (all when none): move to each endstop, then homed there."""
        named = [a.lower() for a in re.findall(r"[XYZ]", rest.upper())] or list(AXES)
        self.wait_moves_locked()
        target = self.kin.copy() if self.homed else np.array(self.model.commanded, dtype=float)
        start = np.array(self.model.commanded, dtype=float)
        for axis in named:
            i = AXES.index(axis)
            target[i] = self.config.position_endstop[i]
        # homing runs at homing_speed; it is a move the carriage really makes
        mv = Move(start, target, self.config.homing_speed, self.config.max_accel, self.clock.now())
        end = mv.t0 + mv.duration
        self._lock.release()
        try:
            while self.clock.now() < end and self.state == "ready":
                time.sleep(0.002)
        finally:
            self._lock.acquire()
        if self.state != "ready":
            raise KlipperCommandError(self.state_message)
        self._land(target)
        self.kin = target
        self.homed |= set(named)
        self._last_gcode = self._unskew(self.kin)

    def wait_moves_locked(self) -> None:
        """M400 from inside a handler (the lock held): released while waiting."""
        self._lock.release()
        try:
            self.wait_moves()
        finally:
            self._lock.acquire()

    def _m114(self, _rest: str) -> None:
        g = self._gcode_position()
        self.on_response(f"X:{g[0]:.3f} Y:{g[1]:.3f} Z:{g[2]:.3f} E:0.000")

    def _require_skew(self) -> None:
        if not self.config.skew_correction:
            raise KlipperCommandError('Unknown command:"SET_SKEW"')

    def _set_skew(self, rest: str) -> None:
        self._require_skew()
        params = _split_params(rest)
        clear = params.get("CLEAR")
        if clear is not None and int(float(clear)):
            self.skew = {"xy": 0.0, "xz": 0.0, "yz": 0.0}
            self._last_gcode = self._unskew(self.kin)
            return
        for plane in ("XY", "XZ", "YZ"):
            if plane in params:
                try:
                    lengths = [float(v) for v in params[plane].split(",")]
                    if len(lengths) != 3:
                        raise ValueError
                    factor = skew_factor(*lengths)
                except ValueError:
                    raise KlipperCommandError(
                        f"skew_correction: improperly formatted entry for plane [{plane}]\n"
                        f"SET_SKEW {rest}"
                    ) from None
                self.skew[plane.lower()] = factor
        # gcode_move re-reads its position through the new transform
        self._last_gcode = self._unskew(self.kin)

    def _get_current_skew(self, _rest: str) -> None:
        self._require_skew()
        lines = ["Current Printer Skew:"]
        for plane in ("xy", "xz", "yz"):
            f = self.skew[plane]
            lines.append(f"{plane.upper()} Skew: {f:.6f} radians, {math.degrees(f):.2f} degrees")
        self.on_response("\n".join(lines))

    def _skew_profile(self, rest: str) -> None:
        self._require_skew()
        params = _split_params(rest)
        if "LOAD" in params:
            name = params["LOAD"]
            prof = self.profiles.get(name)
            if prof is None:
                self.on_response(f"skew_correction:  Load failed, unknown profile [{name}]")
                return
            self.skew = {p: prof[f"{p}_skew"] for p in ("xy", "xz", "yz")}
            self.profile_name = name
            self._last_gcode = self._unskew(self.kin)
        elif "SAVE" in params:
            name = params["SAVE"]
            prof = {f"{p}_skew": self.skew[p] for p in ("xy", "xz", "yz")}
            self.profiles[name] = prof
            self.pending[f"skew_correction {name}"] = {k: repr(v) for k, v in prof.items()}
            self.profile_name = name
            self.on_response(
                f"Skew Correction state has been saved to profile [{name}]\n"
                "for the current session.  The SAVE_CONFIG command will\n"
                "update the printer config file and restart the printer."
            )
        elif "REMOVE" in params:
            name = params["REMOVE"]
            if name in self.profiles:
                del self.profiles[name]
                self.pending[f"skew_correction {name}"] = None
                if self.profile_name == name:
                    self.profile_name = ""
                self.on_response(
                    f"Profile [{name}] removed from storage for this session.\n"
                    "The SAVE_CONFIG command will update the printer\n"
                    "configuration and restart the printer"
                )
            else:
                self.on_response(f"skew_correction: No profile named [{name}] to remove")
        else:
            raise KlipperCommandError("SKEW_PROFILE: give LOAD=, SAVE= or REMOVE=")

    def _save_config(self, _rest: str) -> None:
        for section, opts in self.pending.items():
            name = section.split(" ", 1)[1]
            if opts is None:
                self.config.saved_profiles.pop(name, None)
            else:
                self.config.saved_profiles[name] = {k: float(v) for k, v in opts.items()}
        self.pending = {}
        self._restart()

    # -- status ---------------------------------------------------------------------
    def objects(self) -> list[str]:
        names = ["webhooks", "configfile", "gcode_move", "toolhead", "motion_report"]
        if self.config.skew_correction:
            names.append("skew_correction")
        return names

    def status(self, wanted: dict[str, list[str] | None]) -> dict[str, dict[str, Any]]:
        """``/printer/objects/query``: objects and attributes that do not exist are left out."""
        with self._lock:
            self.advance()
            self._tick_state()
            full: dict[str, Callable[[], dict[str, Any]]] = {
                "webhooks": lambda: {"state": self.state, "state_message": self.state_message},
                "configfile": self._configfile_status,
                "gcode_move": self._gcode_move_status,
                "toolhead": self._toolhead_status,
                "motion_report": self._motion_report_status,
            }
            if self.config.skew_correction:
                full["skew_correction"] = lambda: {"current_profile_name": self.profile_name}
            out: dict[str, dict[str, Any]] = {}
            for name, attrs in wanted.items():
                if name not in full:
                    continue
                doc = full[name]()
                out[name] = doc if attrs is None else {k: doc[k] for k in attrs if k in doc}
            return out

    def _configfile_status(self) -> dict[str, Any]:
        settings = self.config.settings()
        return {
            "settings": settings,
            "config": _raw(settings),
            "save_config_pending": bool(self.pending),
            "save_config_pending_items": {k: v for k, v in self.pending.items() if v is not None},
            "warnings": [],
        }

    def _gcode_move_status(self) -> dict[str, Any]:
        g = self._gcode_position()
        return {
            "gcode_position": [*map(float, g), 0.0],
            "position": [*map(float, self._last_gcode), 0.0],
            "homing_origin": [*map(float, self.homing_origin), 0.0],
            "speed": self.speed,
            "speed_factor": 1.0,
            "extrude_factor": 1.0,
            "absolute_coordinates": self.absolute,
            "absolute_extrude": True,
        }

    def _toolhead_status(self) -> dict[str, Any]:
        cfg = self.config
        now = self.clock.now()
        end = self.queue[-1].t0 + self.queue[-1].duration if self.queue else now
        return {
            "position": [*map(float, self.kin), 0.0],
            "homed_axes": "".join(a for a in AXES if a in self.homed),
            "axis_minimum": [*map(float, cfg.position_min), 0.0],
            "axis_maximum": [*map(float, cfg.position_max), 0.0],
            "max_velocity": cfg.max_velocity,
            "max_accel": cfg.max_accel,
            "minimum_cruise_ratio": 0.5,
            "square_corner_velocity": 5.0,
            "print_time": end,
            "estimated_print_time": now,
            "stalls": 0,
            "extruder": "",
        }

    def _motion_report_status(self) -> dict[str, Any]:
        live = self.queue[0].position(self.clock.now()) if self.queue else self.kin
        return {
            "live_position": [*map(float, live), 0.0],
            "live_velocity": self.queue[0].speed_now(self.clock.now()) if self.queue else 0.0,
            "live_extruder_velocity": 0.0,
        }
