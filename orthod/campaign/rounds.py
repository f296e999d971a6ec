"""A plan split into rounds (``acquisition.until: decided``): each spans every trajectory.

Round j of K takes each trajectory's points j, j+K, j+2K, … (by index), so
that every round covers the trajectory's whole length and the slope's
information grows by about 1/K per round; with ``passes: 2`` each round goes
out over its points and back over them in reverse order before the next
trajectory. Every round starts each pass from ``approach_mm`` behind its
first point, as the whole plan does (backlash). These approach points lie on
the segment between the plan's own approach points and its points, so the
plan's travel and sensor-range checks cover them.
"""

from __future__ import annotations

from orthod.campaign.plan import Plan, PlannedPoint, PlannedTrajectory, approach_point


def round_of(index: int, looks: int) -> int:
    """The round (0-based) a trajectory's point ``index`` is acquired in."""
    return index % looks


def in_rounds(plan: Plan, looks: int, approach_mm: float) -> list[list[PlannedTrajectory]]:
    """The plan's trajectories as K rounds, each a list of partial trajectories.

    A trajectory with returns (``passes: 2``) gets its round's returns too.
    """
    rounds: list[list[PlannedTrajectory]] = []
    for j in range(looks):
        trajs = []
        for t in plan.trajectories:
            pts = [p for p in t.points if round_of(p.index, looks) == j]
            if not pts:
                continue
            appr = (
                approach_point(t.name, pts[0].target, t.direction, approach_mm)
                if approach_mm > 0
                else None
            )
            reversal: PlannedPoint | None = None
            returns: list[PlannedPoint] = []
            if t.returns:
                returns = [PlannedPoint(p.trajectory, p.index, p.target, 1) for p in reversed(pts)]
                if approach_mm > 0:
                    reversal = approach_point(t.name, pts[-1].target, t.direction, approach_mm, 1)
            trajs.append(
                PlannedTrajectory(
                    t.name,
                    t.direction,
                    appr,
                    pts,
                    reversal,
                    returns,
                    source=t.source,
                    start_source=t.start_source,
                )
            )
        rounds.append(trajs)
    return rounds


def points_per_round(rounds: list[list[PlannedTrajectory]]) -> list[int]:
    """Rows (samples.csv) each round adds."""
    return [sum(len(t.points) + len(t.returns) for t in r) for r in rounds]


def round_order(rounds: list[list[PlannedTrajectory]]) -> Plan:
    """The rounds as one plan, in the order the stage visits them (for the duration)."""
    return Plan(trajectories=[t for r in rounds for t in r])
