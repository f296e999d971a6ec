"""One planner block of the emulated GRBL: a trapezoidal speed profile, and a feed hold on it.

From gnea/grbl planner.c, simplified: each block runs from rest to rest (no
junction speed: conservative) at the acceleration along the move (``$12x``
limited per axis, as ``limit_value_by_axis_maximum`` does) up to its rate,
or as a triangle when too short to reach it. A feed hold
(protocol.c, ``protocol_exec_rt_system``) decelerates at the block's
acceleration from the speed it had, and is complete (``Hold:0``) once
stopped. Distances in mm along the move, times in model seconds.

Overrides (protocol.c, ``protocol_exec_rt_system``; planner.c,
``plan_compute_profile_nominal_speed``): a feed block's rate is its F × the
feed override, capped at the axes' rapid rate; a G0's is the rapid rate ×
the rapid override; jogs and homing take no override. A block that starts
takes the overrides then in force; one under way when an override changes is
re-planned from where it stands (:meth:`Move.replan`, simplified: from rest,
where GRBL's planner keeps the speed it has — the path is the same, the
timing close).
"""

from __future__ import annotations

import math
import threading

import numpy as np


class Move:
    """One block from rest to rest along a straight line: a trapezoidal speed profile.

    Distances in mm along the move, times in model seconds since ``t0``.
    """

    def __init__(
        self,
        start: np.ndarray,
        target: np.ndarray,
        rate_mm_s: float,
        accel_mm_s2: float,
        t0: float,
        kind: str = "move",
        jog: bool = False,
        dwell_s: float = 0.0,
    ) -> None:
        self.start = np.asarray(start, dtype=float)
        self.target = np.asarray(target, dtype=float)
        self.kind = kind
        self.jog = jog
        self.dwell_s = dwell_s
        self.a = max(accel_mm_s2, 1e-9)
        #: mm/s: the programmed rate (F clamped to the axes' limits, or the rapid
        #: rate of a G0) and the axes' rapid rate along the move, before overrides
        self.nominal_mm_s = rate_mm_s
        self.rapid_mm_s = rate_mm_s
        self.rapid = False  # a G0: the rapid override applies, not the feed one
        self._profile(self.start, rate_mm_s)
        self.t0 = t0
        self.hold_at: float | None = None  # model time of the feed hold
        self.done_event = threading.Event()
        self.alarm_at: float | None = None  # an alarm trips at this elapsed time
        self.alarm_code = 1  # … this one
        self.releases = False  # … because a pressed limit switch lets go

    def _profile(self, start: np.ndarray, rate_mm_s: float) -> None:
        self.start = np.asarray(start, dtype=float)
        self.length = float(np.linalg.norm(self.target - self.start))
        v = max(rate_mm_s, 1e-9)
        if self.length <= 0:
            self.v, self.t_acc, self.t_cruise = 0.0, 0.0, 0.0
        elif self.length >= v * v / self.a:
            self.v, self.t_acc = v, v / self.a
            self.t_cruise = (self.length - v * v / self.a) / v
        else:  # never reaches the rate: a triangle
            self.v = math.sqrt(self.a * self.length)
            self.t_acc, self.t_cruise = self.v / self.a, 0.0
        self.duration = self.dwell_s if self.kind == "dwell" else 2 * self.t_acc + self.t_cruise

    def replan(self, start: np.ndarray, rate_mm_s: float, t0: float) -> None:
        """Go on from ``start`` (where the carriage stands, mm) at ``rate_mm_s`` from ``t0``.

        A pending alarm keeps its place on the path: it trips at the same point.
        """
        trip = None
        if self.alarm_at is not None:
            trip = self.position(self.t0 + self.alarm_at)
        self._profile(start, rate_mm_s)
        self.t0 = t0
        if trip is not None:
            self.alarm_at = self.time_at(float(np.linalg.norm(trip - self.start)))

    def time_at(self, dist: float) -> float:
        """Elapsed time (s) at which ``dist`` mm of the move are covered (s is monotonic)."""
        if dist <= 0 or self.length <= 0:
            return 0.0
        if dist >= self.length:
            return self.duration
        lo, hi = 0.0, self.duration
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if self.s(mid) < dist:
                lo = mid
            else:
                hi = mid
        return hi

    def s(self, e: float) -> float:
        """Distance covered after ``e`` s of motion."""
        e = min(max(e, 0.0), self.duration)
        a, v, ta, tc = self.a, self.v, self.t_acc, self.t_cruise
        if self.kind == "dwell" or self.length <= 0:
            return 0.0
        if e <= ta:
            return 0.5 * a * e * e
        if e <= ta + tc:
            return 0.5 * a * ta * ta + v * (e - ta)
        r = self.duration - e
        return self.length - 0.5 * a * r * r

    def speed(self, e: float) -> float:
        if self.kind == "dwell" or self.length <= 0 or not 0 <= e <= self.duration:
            return 0.0
        if e <= self.t_acc:
            return self.a * e
        if e <= self.t_acc + self.t_cruise:
            return self.v
        return self.a * (self.duration - e)

    def point(self, dist: float) -> np.ndarray:
        if self.length <= 0:
            return self.target.copy()
        return np.asarray(
            self.start + (self.target - self.start) * (min(dist, self.length) / self.length)
        )

    # -- feed hold ------------------------------------------------------------
    def hold_profile(self) -> tuple[float, float, float]:
        """(distance at the hold, speed then, distance when stopped)."""
        assert self.hold_at is not None
        e = self.hold_at - self.t0
        s0, u = self.s(e), self.speed(e)
        return s0, u, min(s0 + u * u / (2 * self.a), self.length)

    def hold_complete(self, now: float) -> bool:
        assert self.hold_at is not None
        _, u, _ = self.hold_profile()
        return now - self.hold_at >= u / self.a

    def position(self, now: float) -> np.ndarray:
        if self.hold_at is None:
            return self.point(self.s(now - self.t0))
        s0, u, s_stop = self.hold_profile()
        tau = min(now - self.hold_at, u / self.a)
        return self.point(min(s0 + u * tau - 0.5 * self.a * tau * tau, s_stop))

    def speed_now(self, now: float) -> float:
        if self.hold_at is None:
            return self.speed(now - self.t0)
        _, u, _ = self.hold_profile()
        return max(u - self.a * (now - self.hold_at), 0.0)
