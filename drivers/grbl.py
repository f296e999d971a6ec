"""``grbl``: a three-axis stepper stage under a GRBL 1.1 controller (USB serial, 115200 8N1).

GRBL answers every line it is sent with ``ok`` or ``error:N``, and pushes
other lines at any time: ``ALARM:N``, ``[MSG:…]`` and friends, the banner
``Grbl 1.1h ['$' for help]`` after a reset, and ``<Idle|MPos:…|FS:…>`` in
answer to the real-time byte ``?``. Every incoming line is classified by its
first character (:func:`classify_line`).

Moves are absolute, in machine coordinates (``G53 G1 X… Y… Z… F…``), after
``G90 G21`` (absolute, mm). ``ok`` to a motion line only means GRBL has
planned it, so completion is detected by polling ``?`` until the state is
Idle at the target (within 0.001 mm of MPos, or of WPos + WCO when the
controller reports work positions). That wait is bounded by the move's own
length: length / feed × 1.5 + 5 s, not by the bus timeout.

Opening does not unlock or move anything: :meth:`GrblStage.position` only
waits for the banner and asks for a status report. :meth:`connect` (called
by the first :meth:`move_to`/:meth:`home` if nobody did) unlocks with ``$X``
when the controller starts in alarm, or homes with ``$H`` if so configured.

Positions here are GRBL's own idea of where the stage is (open loop); the
rulers, not this, are the position truth of a measurement.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field

from drivers.base import AXES, Clock, Stage, Vec3
from drivers.bus import Bus
from drivers.config import GrblConfig
from drivers.errors import DeviceTimeout, ProtocolError, StageAlarm, StageError

# Real-time bytes: acted on by GRBL the moment they arrive, outside the line buffer.
STATUS_QUERY = b"?"
FEED_HOLD = b"!"
CYCLE_START = b"~"
SOFT_RESET = b"\x18"
BANNER_WAIT_S = 5.0  # SPEC §5: how long a board may take to speak after the port opens
JOG_CANCEL = b"\x85"

BANNER_PREFIX = "Grbl "
AT_TARGET_MM = 0.001

#: GRBL 1.1 error codes (doc/csv/error_codes_en_US.csv of gnea/grbl)
ERROR_CODES: dict[int, str] = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "numeric value format is not valid or missing an expected value",
    3: "'$' system command was not recognized or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle is not enabled via settings ($22)",
    6: "minimum step pulse time must be greater than 3 µs",
    7: "EEPROM read failed; reset and restored to default values",
    8: "'$' command cannot be used unless GRBL is idle",
    9: "G-code locked out during alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "max characters per line exceeded; line was not executed",
    12: "'$' setting value exceeds the maximum step rate supported",
    13: "safety door detected as opened and door state initiated",
    14: "build info or startup line exceeded EEPROM line length limit",
    15: "jog target exceeds machine travel; command ignored",
    16: "jog command with no '=' or contains prohibited G-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid G-code command found in block",
    21: "more than one G-code command from same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    23: "G-code command in block requires an integer value",
    24: "two G-code commands that both require the use of the XYZ axis words were detected",
    25: "a G-code word was repeated in the block",
    26: "a G-code command requires XYZ axis words in the block, but none were detected",
    27: "N line number value is not within the valid range of 1 - 9,999,999",
    28: "a G-code command is missing some required P or L value words",
    29: "GRBL supports six work coordinate systems G54-G59; G59.1-G59.3 are not supported",
    30: "G53 requires either a G0 seek or G1 feed motion mode to be active",
    31: "there are unused axis words in the block and G80 motion mode cancel is active",
    32: "a G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane",
    33: "the motion command has an invalid target",
    34: "a G2 or G3 arc, traced with the radius definition, had a mathematical error",
    35: "a G2 or G3 arc, traced with the offset definition, is missing the IJK offset word",
    36: "there are unused, leftover G-code words that aren't used by any command in the block",
    37: "G43.1 dynamic tool length offset cannot apply an offset to an axis other than its configured axis",
    38: "tool number greater than max supported value",
}

#: GRBL 1.1 alarm codes (doc/csv/alarm_codes_en_US.csv of gnea/grbl)
ALARM_CODES: dict[int, str] = {
    1: "hard limit triggered; machine position is likely lost, re-homing is highly recommended",
    2: "G-code motion target exceeds machine travel (soft limit); position retained, may be unlocked",
    3: "reset while in motion; position cannot be guaranteed, re-homing is highly recommended",
    4: "probe fail: the probe is not in the expected initial state before the probe cycle",
    5: "probe fail: the probe did not contact the workpiece within the programmed travel",
    6: "homing fail: reset during active homing cycle",
    7: "homing fail: safety door was opened during active homing cycle",
    8: "homing fail: cycle failed to clear limit switch when pulling off (check pull-off, wiring)",
    9: "homing fail: could not find limit switch within search distance",
    10: "homing fail: could not find the second limit switch for self-squaring",
}


# -- incoming lines -------------------------------------------------------------
@dataclass(frozen=True)
class GrblLine:
    """One line from GRBL. ``kind``: ok, error, alarm, status, message, banner, setting, other."""

    kind: str
    text: str
    code: int | None = None


def _code(text: str, prefix: str) -> int | None:
    rest = text[len(prefix) :]
    return int(rest) if rest.isdigit() else None


def classify_line(text: str) -> GrblLine:
    """Classify by the first character, as GRBL 1.1's interface document prescribes."""
    first = text[:1]
    if first == "o" and text == "ok":
        return GrblLine("ok", text)
    if first == "e" and text.startswith("error:"):
        return GrblLine("error", text, _code(text, "error:"))
    if first == "A" and text.startswith("ALARM:"):
        return GrblLine("alarm", text, _code(text, "ALARM:"))
    if first == "<" and text.endswith(">"):
        return GrblLine("status", text)
    if first == "[" and text.endswith("]"):
        return GrblLine("message", text)
    if first == "G" and text.startswith(BANNER_PREFIX):
        return GrblLine("banner", text)
    if first == "$":
        return GrblLine("setting", text)  # $N=value and $N=… lines of a '$$' dump
    return GrblLine("other", text)


@dataclass(frozen=True)
class GrblStatus:
    """A parsed ``<State|MPos:x,y,z|…>`` report; positions in mm."""

    state: str  # Idle, Run, Hold, Jog, Alarm, Door, Check, Home, Sleep
    substate: int | None = None
    mpos: Vec3 | None = None
    wpos: Vec3 | None = None
    wco: Vec3 | None = None
    fields: dict[str, str] = field(default_factory=dict)


def _vec3(text: str, where: str) -> Vec3:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts[:3])
    except ValueError:
        raise ProtocolError(f"bad coordinates {text!r} in {where}") from None
    if len(values) != 3:
        raise ProtocolError(f"expected three coordinates in {where}, got {text!r}")
    return values  # type: ignore[return-value]


def parse_status(text: str) -> GrblStatus:
    """``<Idle|MPos:1.000,2.000,3.000|FS:0,0|WCO:0.000,0.000,0.000>`` → GrblStatus."""
    if not (text.startswith("<") and text.endswith(">")):
        raise ProtocolError(f"not a status report: {text!r}")
    parts = text[1:-1].split("|")
    state, _, sub = parts[0].partition(":")
    fields = {}
    for part in parts[1:]:
        key, _, value = part.partition(":")
        fields[key] = value
    return GrblStatus(
        state=state,
        substate=int(sub) if sub.isdigit() else None,
        mpos=_vec3(fields["MPos"], text) if "MPos" in fields else None,
        wpos=_vec3(fields["WPos"], text) if "WPos" in fields else None,
        wco=_vec3(fields["WCO"], text) if "WCO" in fields else None,
        fields=fields,
    )


def move_timeout_s(start: Vec3, target: Vec3, feed_mm_min: float) -> float:
    """SPEC §5: a move's wait for Idle is bounded by length / feed × 1.5 + 5 s."""
    length = math.dist(start, target)
    return length / (feed_mm_min / 60.0) * 1.5 + 5.0


# -- the stage ----------------------------------------------------------------------
class GrblStage(Stage):
    """A GRBL 1.1 stage; targets and positions in mm, machine coordinates (O-XYZ)."""

    def __init__(
        self,
        bus: Bus,
        *,
        travel_mm: Mapping[str, tuple[float, float]],
        feed_mm_min: float = 300.0,
        home_on_start: bool = False,
        name: str = "stage",
        clock: Clock | None = None,
        banner_timeout_s: float | None = None,
        poll_interval_s: float = 0.05,
        home_timeout_s: float | None = None,
    ) -> None:
        self.bus = bus
        self.travel_mm = {k: (float(v[0]), float(v[1])) for k, v in travel_mm.items()}
        self.feed_mm_min = float(feed_mm_min)
        self.home_on_start = home_on_start
        self.name = name
        self.clock = clock or Clock()
        if banner_timeout_s is None:
            # A board on a local serial port (or rfc2217, which carries DTR) may
            # reset on open and boot for seconds: 5 s (SPEC §5). Over a raw socket
            # nothing resets it; a banner sent at connect may have been discarded by
            # pyserial's open, so ask for one (soft reset) sooner.
            banner_timeout_s = 0.5 if bus.port.startswith("socket://") else BANNER_WAIT_S
        self.banner_timeout_s = banner_timeout_s
        self.poll_interval_s = poll_interval_s
        if home_timeout_s is None:
            # Homing seeks each axis over up to 1.5 × its travel; GRBL's seek
            # rate is a controller setting we do not know, so assume the feed.
            span = sum(hi - lo for lo, hi in self.travel_mm.values())
            home_timeout_s = max(60.0, 1.5 * span / (self.feed_mm_min / 60.0) + 10.0)
        self.home_timeout_s = home_timeout_s
        self.messages: list[str] = []  # [MSG:…] and other pushed text, for logs
        self.last_status: GrblStatus | None = None
        self._attached = False
        self._session = 0
        self._ready = False
        self._locked = False
        self._needs_reset = False  # a critical alarm: GRBL ignores all but a soft reset
        self._wco: Vec3 | None = None
        self._alarm: GrblLine | None = None
        # An alarm raised to the caller stays latched: no automatic unlock by the
        # next move; only an explicit connect() or home() clears it.
        self._latched: StageAlarm | None = None
        self._stop = threading.Event()

    @classmethod
    def from_config(
        cls, cfg: GrblConfig, bus: Bus, *, name: str = "stage", clock: Clock | None = None
    ) -> GrblStage:
        return cls(
            bus,
            travel_mm={k: (float(v[0]), float(v[1])) for k, v in cfg.travel_mm.items()},
            feed_mm_min=cfg.feed_mm_min,
            home_on_start=cfg.home_on_start,
            name=name,
            clock=clock,
        )

    # -- lines -------------------------------------------------------------------
    def _next_line(self, timeout_s: float) -> GrblLine | None:
        """The next line, with pushed messages recorded as they pass."""
        raw = self.bus.read_line(max(timeout_s, 0.0), device=self.name)
        if raw is None:
            return None
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            # Garbage on a board reset is normal; keep it for the log, it is no reply.
            return GrblLine("other", raw.decode("ascii", "replace").strip())
        line = classify_line(text)
        if line.kind == "alarm":
            self._alarm = line
            self._ready = False
        elif line.kind == "message":
            self.messages.append(text)
            if "'$H'|'$X' to unlock" in text:
                self._locked = True
                self._ready = False
            elif text.startswith("[MSG:Reset to continue"):
                self._needs_reset = self._locked = True
                self._ready = False
        elif line.kind == "banner":
            # A reset happened (ours, or the board's): modes are gone.
            self._ready = False
            self._needs_reset = False
        elif line.kind == "status":
            self.last_status = parse_status(text)
            if self.last_status.wco is not None:
                self._wco = self.last_status.wco
        return line

    def _raise_alarm(self, during: str) -> None:
        line = self._alarm
        if line is None:
            return
        self._alarm = None
        code = line.code if line.code is not None else 0
        text = ALARM_CODES.get(code, "unknown alarm")
        err = StageAlarm(
            code,
            f"{line.text} during {during}: {text}. The stage is locked; home it or "
            "check the limits before moving again",
            device=self.name,
            bus=self.bus.name,
        )
        self._latched = err
        raise err

    def _command(self, command: str, timeout_s: float | None = None) -> None:
        """Send one line and wait for its ``ok``; error:N and ALARM:N raise."""
        timeout_s = self.bus.timeout_s if timeout_s is None else timeout_s
        with self.bus.transaction():
            self.bus.write(command.encode("ascii") + b"\n", device=self.name)
            deadline = self.clock.now() + timeout_s
            while True:
                line = self._next_line(deadline - self.clock.now())
                if line is None:
                    raise DeviceTimeout(
                        f"no 'ok' within {timeout_s:g} s",
                        device=self.name,
                        bus=self.bus.name,
                        request=repr(command),
                    )
                if line.kind == "ok":
                    return
                if line.kind == "error":
                    code = line.code if line.code is not None else 0
                    raise StageError(
                        f"GRBL rejected it with {line.text}: {ERROR_CODES.get(code, 'unknown error')}",
                        device=self.name,
                        bus=self.bus.name,
                        request=repr(command),
                    )
                if line.kind == "alarm":
                    self._raise_alarm(repr(command))

    def query_status(self) -> GrblStatus:
        """Send ``?`` and return the status report it brings (bus timeout)."""
        with self.bus.transaction():
            self.bus.write(STATUS_QUERY, device=self.name)
            deadline = self.clock.now() + self.bus.timeout_s
            while True:
                line = self._next_line(deadline - self.clock.now())
                if line is None:
                    raise DeviceTimeout(
                        f"no status report within {self.bus.timeout_s:g} s",
                        device=self.name,
                        bus=self.bus.name,
                        request="'?'",
                    )
                if line.kind == "status":
                    assert self.last_status is not None
                    return self.last_status

    # -- start-up ---------------------------------------------------------------
    def _wait_banner(self, timeout_s: float) -> bool:
        deadline = self.clock.now() + timeout_s
        while self.clock.now() < deadline:
            line = self._next_line(min(deadline - self.clock.now(), 0.5))
            if line is not None and line.kind == "banner":
                return True
        return False

    def _attach(self) -> None:
        """Open the port and wait for GRBL's banner (opening may reset the board)."""
        if self._attached and self._session == self.bus.opens:
            return
        # First use, or the link dropped and the bus reopened it: a new session
        # (a board that resets on open has forgotten its modes).
        self._ready = False
        self.bus.open()
        if not self._wait_banner(self.banner_timeout_s):
            # No banner: the board did not reset on open. A soft reset makes it speak.
            self.bus.write(SOFT_RESET, device=self.name, note="soft reset: no banner")
            # A reset board answers in milliseconds; one still booting gets the
            # rest of SPEC §5's 5 s, and at least one more second.
            after_reset_s = max(BANNER_WAIT_S - self.banner_timeout_s, 1.0)
            if not self._wait_banner(after_reset_s):
                raise DeviceTimeout(
                    f"no GRBL banner on {self.bus.port} within "
                    f"{self.banner_timeout_s + after_reset_s:g} s of opening, a soft reset "
                    "included: check the port, the baud rate (115200) and that the "
                    "controller runs GRBL 1.1",
                    device=self.name,
                    bus=self.bus.name,
                )
        self._attached = True
        self._session = self.bus.opens

    def _fresh_status(self) -> GrblStatus:
        """A status report, after the soft reset a critical alarm (hard/soft limit) requires."""
        status = self.query_status()
        if self._needs_reset:
            # In a critical alarm GRBL acts on nothing but real-time bytes.
            self.bus.write(SOFT_RESET, device=self.name, note="soft reset: critical alarm")
            if not self._wait_banner(self.banner_timeout_s):
                raise DeviceTimeout(
                    "no banner after the soft reset a critical alarm requires",
                    device=self.name,
                    bus=self.bus.name,
                )
            status = self.query_status()
        return status

    def connect(self) -> None:
        """Bring GRBL to accept moves: unlock ($X) or home ($H), then ``G90 G21``."""
        if self.home_on_start:
            self.home()
            return
        self._attach()
        self._stop.clear()
        self._latched = None
        # A fresh status report also reads what was pushed since (a reset's
        # banner and its unlock message), so the lock state below is current.
        status = self._fresh_status()
        # An alarm pushed at start-up (homing required, reset in motion) is a
        # lock to clear here, not a failure of this call.
        self._alarm = None
        if self._locked or status.state == "Alarm":
            self._command("$X")
            self._locked = False
        self._command("G90 G21")
        self._ready = True

    def home(self) -> None:
        """Run GRBL's homing cycle ($H); blocks until it reports ``ok`` (home_timeout_s)."""
        self._attach()
        self._stop.clear()
        self._fresh_status()
        self._alarm = self._latched = None
        self._command("$H", timeout_s=self.home_timeout_s)
        self._locked = False
        self._command("G90 G21")
        self._ready = True

    # -- motion -----------------------------------------------------------------
    def _mpos(self, status: GrblStatus) -> Vec3:
        if status.mpos is not None:
            return status.mpos
        if status.wpos is not None:
            # WPos reports need the work offset; GRBL sends WCO every 10–30 reports.
            for _ in range(31):
                if self._wco is not None:
                    return tuple(w + o for w, o in zip(status.wpos, self._wco, strict=True))  # type: ignore[return-value]
                status = self.query_status()
                if status.mpos is not None:
                    return status.mpos
        raise StageError(
            "status reports give neither MPos nor WPos with WCO (set $10=1)",
            device=self.name,
            bus=self.bus.name,
        )

    def position(self) -> Vec3:
        """GRBL's machine position (MPos) in mm. Never unlocks or moves the stage."""
        self._attach()
        return self._mpos(self.query_status())

    def move_to(self, target: Vec3) -> None:
        """Absolute move in machine coordinates; returns when Idle within 0.001 mm of target."""
        target = tuple(float(t) for t in target)  # type: ignore[assignment]
        self.check_target(target)  # before anything is sent, connect included
        if self._latched is not None:
            raise self._latched
        if not self._ready or self._session != self.bus.opens:
            self.connect()
        self._stop.clear()
        start = self._mpos(self.query_status())
        words = " ".join(f"{a.upper()}{v:.4f}" for a, v in zip(AXES, target, strict=True))
        command = f"G53 G1 {words} F{self.feed_mm_min:g}"
        self._command(command)
        self._wait_idle_at(target, move_timeout_s(start, target, self.feed_mm_min), command)

    def _wait_idle_at(self, target: Vec3, timeout_s: float, command: str) -> None:
        deadline = self.clock.now() + timeout_s
        idle_short = 0
        while True:
            if self._stop.is_set():
                raise StageError("move stopped (feed hold + reset)", device=self.name)
            status = self.query_status()
            self._raise_alarm(repr(command))
            if status.state == "Alarm":
                self._latched = StageAlarm(
                    0,
                    "controller in alarm state during the move",
                    device=self.name,
                    bus=self.bus.name,
                    request=repr(command),
                )
                raise self._latched
            if status.state == "Idle":
                pos = self._mpos(status)
                if all(abs(p - t) <= AT_TARGET_MM + 1e-9 for p, t in zip(pos, target, strict=True)):
                    return
                # Idle just after 'ok' can precede the motion start; only repeated
                # Idle short of the target means the move ended elsewhere.
                idle_short += 1
                if idle_short >= 3:
                    raise StageError(
                        "idle at ({:.4f}, {:.4f}, {:.4f}) mm, not at the target "
                        "({:.4f}, {:.4f}, {:.4f}) mm".format(*pos, *target),
                        device=self.name,
                        bus=self.bus.name,
                        request=repr(command),
                    )
            elif status.state in ("Door", "Sleep"):
                raise StageError(
                    f"controller entered {status.state} state during the move",
                    device=self.name,
                    bus=self.bus.name,
                    request=repr(command),
                )
            else:
                idle_short = 0
            if self.clock.now() > deadline:
                raise DeviceTimeout(
                    f"move not finished within {timeout_s:.1f} s (length/feed × 1.5 + 5 s); "
                    f"last state {status.state}",
                    device=self.name,
                    bus=self.bus.name,
                    request=repr(command),
                )
            self.clock.sleep(self.poll_interval_s)

    def stop(self) -> None:
        """Feed hold, then soft reset: motion stops at once. Safe from any thread.

        Bypasses the bus lock (real-time bytes are acted on outside GRBL's line
        buffer). A reset during motion leaves GRBL in ALARM:3; the next move
        re-connects (unlocks) first.
        """
        self._stop.set()
        self._ready = False
        self.bus.write(FEED_HOLD, device=self.name, note="feed hold")
        self.bus.write(SOFT_RESET, device=self.name, note="soft reset")

    def close(self) -> None:
        """Nothing to release: the bus owner closes the port."""
