"""What the estimator is given: the recorded points of each trajectory.

One :class:`TrajectorySamples` per trajectory, in campaign order, built from
samples.csv (:mod:`orthod.store`) or by the simulated studies; readings in
Q-UVW, stage positions in O-XYZ, mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orthod.errors import EstimationError


@dataclass(frozen=True)
class TrajectorySamples:
    """The recorded points of one trajectory (rows of samples.csv)."""

    name: str
    index: np.ndarray  # (N,) point index along the trajectory
    cmd: np.ndarray  # (N, 3) commanded stage position, mm, O-XYZ
    enc: np.ndarray | None  # (N, 3) encoder readings, mm, O-XYZ (None: no encoders)
    s: np.ndarray  # (N, 3) mean sensor readings u, v, w, mm, Q-UVW
    s_sd: np.ndarray | None = None  # (N, 3) their standard deviation over n reads
    n: np.ndarray | None = None  # (N,) reads averaged per point
    time_s: np.ndarray | None = None  # (N,) s since the run's start (samples.csv time_s)
    pass_: np.ndarray | None = None  # (N,) 0 on the way out, 1 on the way back (None: all 0)

    @property
    def passes(self) -> np.ndarray:
        """(N,) the pass of each point: 0 out, 1 back."""
        if self.pass_ is None:
            return np.zeros(len(self.index), dtype=int)
        return np.asarray(self.pass_, dtype=int)

    @property
    def two_pass(self) -> bool:
        """Points of both passes (out and back over the same line)."""
        p = self.passes
        return bool(np.any(p == 1) and np.any(p == 0))

    @property
    def stage_positions(self) -> np.ndarray:
        """The position truth: encoders where present, else the commands."""
        return self.enc if self.enc is not None else self.cmd

    def stage_direction(self) -> np.ndarray:
        """Unit direction of travel in stage coordinates (first to last command).

        First and last by index, so that a return pass (rows in the order taken)
        does not fold the line onto itself.
        """
        idx = np.asarray(self.index)
        span = self.cmd[int(np.argmax(idx))] - self.cmd[int(np.argmin(idx))]
        norm = float(np.linalg.norm(span))
        if norm < 1e-12:
            raise EstimationError(f"trajectory {self.name!r}: zero travel (commands do not move)")
        return np.asarray(span / norm)

    def travel(self) -> np.ndarray:
        """Distance travelled from the first point along the stage direction, mm."""
        pos = self.stage_positions
        return np.asarray((pos - pos[0]) @ self.stage_direction())
