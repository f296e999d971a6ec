"""The sequential decision rule: verdicts after each look of a campaign that stops when decided.

A campaign with ``acquisition.until: decided`` is analysed after each of
its K rounds (looks). Looking K times at growing data and stopping at the
first decisive look would, with the fixed design's k = 2 at every look,
give more wrong verdicts than one look at the end: each look is another
chance for the noise to cross the line. The rule here widens the interval
at each look instead: at look j the verdict is the fixed rule of
:func:`orthod.estimate.angles.verdict` with U replaced by k_j·u_j
(u_j the look's standard uncertainty of the deviation), with

    k_j = c · t_j^(Δ − 1/2)

the Wang & Tsiatis (1987) family of group-sequential boundaries (Δ = 0:
O'Brien & Fleming 1979; Δ = 1/2: Pocock 1977), t_j the information
fraction of look j (the share of the planned points acquired by then; the
slope's information Σ(t − t̄)² grows with it, each round spanning the whole
line), Δ = 1/4 here, and c the smallest constant for which a pair whose
true deviation lies U/2 beyond the threshold (U = k·u of the full plan) is
given the wrong verdict over all K looks no more often than the fixed
design gives it at the end: Φ(−k − k/2) = 0.135 % for k = 2. Nearer the
threshold the sequential rule then errs less often than the fixed one
(at the threshold itself, the worst case of both, 1.86 % against 2.28 % for
K = 4); docs/estimator.md derives it and gives the numbers for K = 2…6.

The probability of crossing is computed exactly for the normal model (the
deviation's estimates at the looks are a Gaussian random walk in the
information: Z_j = (d̂_j − T)/u_j has mean θ·√t_j, θ = (d − T)/u_K, and
corr(Z_i, Z_j) = √(t_i/t_j)) by the recursive numerical integration of
Armitage, McPherson & Rowe (1969), one-sided: a wrong verdict needs the
estimate to cross the boundary on the wrong side of T; ignoring that the
walk may first stop on the right side makes the bound conservative.

Pure functions: numbers in, numbers out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.special import ndtr

from orthod.errors import EstimationError
from orthod.estimate.angles import overall_verdict, verdict
from orthod.estimate.results import AngleDecision, AngleRecord, Results, RunDecision

#: Wang–Tsiatis shape: between O'Brien–Fleming (0, late stops, final k ≈ 2.06)
#: and Pocock (1/2, early stops, final k ≈ 2.65 for K = 4)
WANG_TSIATIS_DELTA = 0.25
#: grid points per look of the numerical integration (boundaries to ~1e-4)
GRID_POINTS = 301
#: how far (in standard deviations of the walk) the grid reaches above the boundary
GRID_REACH_SD = 10.0

Verdict = Literal["orthogonal", "non-orthogonal", "undecided"]


def wrong_crossing_probability(
    ks: Sequence[float], fractions: Sequence[float], theta: float
) -> float:
    """P(Z_j ≤ −k_j at some look j) when Z_j = (W(t_j) + θ·t_j)/√t_j.

    ``ks``: the boundary of each look; ``fractions``: the information
    fraction t_j of each look, increasing, the last 1; ``theta``: the true
    distance of the deviation beyond the threshold, in units of the full
    plan's standard uncertainty u_K (θ ≥ 0: on the side where crossing
    the lower boundary is the wrong verdict). Recursive integration over
    the score S = Z·√t on the continuation region S > −k_j·√t_j.
    """
    if len(ks) != len(fractions) or not ks:
        raise ValueError("one boundary per look")
    total = 0.0
    grid: np.ndarray | None = None
    dens = np.empty(0)
    prev_t = 0.0
    for k, t in zip(ks, fractions, strict=True):
        dt = t - prev_t
        if dt <= 0:
            raise ValueError("information fractions must increase")
        b = -k * math.sqrt(t)
        sd = math.sqrt(dt)
        if grid is None:
            total += float(ndtr((b - theta * t) / sd))
            new = np.linspace(b, max(theta * t, b) + GRID_REACH_SD * math.sqrt(t), GRID_POINTS)
            dens = np.exp(-0.5 * ((new - theta * t) / sd) ** 2) / (sd * math.sqrt(2 * math.pi))
        else:
            w = np.full(grid.size, grid[1] - grid[0])
            w[0] *= 0.5
            w[-1] *= 0.5
            mass = w * dens
            mean = grid + theta * dt
            total += float(np.sum(mass * ndtr((b - mean) / sd)))
            new = np.linspace(b, max(grid[-1] + theta * dt, b) + GRID_REACH_SD * sd, GRID_POINTS)
            kernel = np.exp(-0.5 * ((new[:, None] - mean[None, :]) / sd) ** 2)
            dens = kernel @ mass / (sd * math.sqrt(2 * math.pi))
        grid = new
        prev_t = t
    return total


def fixed_wrong_probability(k: float, theta: float) -> float:
    """The fixed design's wrong-verdict probability Φ(−k − θ) (one look, at the end)."""
    return float(ndtr(-k - theta))


def sequential_boundaries(
    fractions: Sequence[float], k: float = 2.0, delta: float = WANG_TSIATIS_DELTA
) -> tuple[float, ...]:
    """k_j of each look (see the module docstring), for looks at ``fractions``.

    ``k``: the fixed design's coverage factor (analysis.uncertainty.k). The
    constant c is found by bisection so that the wrong-verdict probability at
    θ* = k/2 (U/2 beyond the threshold) equals the fixed design's there.
    """
    ts = [float(t) for t in fractions]
    if abs(ts[-1] - 1.0) > 1e-9:
        raise ValueError("the last look's information fraction must be 1")
    if len(ts) == 1:
        return (float(k),)
    theta = k / 2.0
    target = fixed_wrong_probability(k, theta)

    def ks_for(c: float) -> list[float]:
        return [c * t ** (delta - 0.5) for t in ts]

    lo, hi = k, 4.0 * k + 4.0
    for _ in range(32):
        mid = 0.5 * (lo + hi)
        if wrong_crossing_probability(ks_for(mid), ts, theta) > target:
            lo = mid
        else:
            hi = mid
    return tuple(ks_for(hi))


def information_fractions(points_per_look: Sequence[int]) -> tuple[float, ...]:
    """t_j: the share of the planned points acquired by look j (cumulative counts)."""
    cumulative = np.cumsum(points_per_look, dtype=float)
    return tuple(float(v) for v in cumulative / cumulative[-1])


def rule_text(ks: Sequence[float], k: float, delta: float = WANG_TSIATIS_DELTA) -> str:
    """results.json's ``decision.rule``: the rule in words, with its numbers."""
    kk = ", ".join(f"{v:.3f}" for v in ks)
    return (
        f"group-sequential (Wang-Tsiatis, Delta = {delta:g}): at look j the verdict uses "
        f"U_j = k_j*u_j with k_j = c*t_j^(Delta-1/2), t_j the share of the points acquired; "
        f"k_j = [{kk}], c chosen so that a deviation U/2 beyond the threshold gets a wrong "
        f"verdict no more often than with the fixed design (k = {k:g}, one look); a pair "
        "decided at a look is final (docs/estimator.md)"
    )


@dataclass(frozen=True)
class PairLook:
    """One pair at one look: the estimate then and the verdict under the look's boundary."""

    angle_deg: float
    deviation_deg: float
    u_deg: float
    U_deg: float  # the analysis' own expanded U (k = analysis.uncertainty.k)
    k_look: float
    U_look_deg: float  # k_look · u_deg, what the look's verdict used
    verdict: Verdict
    final: bool  # decided at this look or before
    decided_at: int | None  # the look (1-based) at which the pair became final
    k_decided: float | None = None  # the boundary of that look

    def as_dict(self) -> dict[str, Any]:
        return {
            "angle_deg": self.angle_deg,
            "deviation_deg": self.deviation_deg,
            "u_deg": self.u_deg,
            "U_deg": self.U_deg,
            "k_look": self.k_look,
            "U_look_deg": self.U_look_deg,
            "verdict": self.verdict,
            "final": self.final,
            "decided_at": self.decided_at,
            "k_decided": self.k_decided,
        }


def look_verdicts(
    angles: dict[str, AngleRecord],
    look: int,
    k_look: float,
    threshold_deg: float,
    earlier: dict[str, PairLook],
) -> dict[str, PairLook]:
    """Every pair at look ``look`` (1-based) from that look's analysis ``angles``.

    ``earlier``: each pair's record at the previous look (empty at the first);
    a pair final there keeps its verdict. A pair the analysis itself calls
    undecided whatever its U (a line too short to trust) stays undecided.
    """
    out: dict[str, PairLook] = {}
    for pair, a in angles.items():
        if a.deviation_deg is None or a.u_deg is None or a.U_deg is None:
            raise EstimationError(f"pair {pair!r} has no uncertainty: no sequential verdict")
        dev, u = float(a.deviation_deg), float(a.u_deg)
        before = earlier.get(pair)
        trusted = not (
            a.verdict == "undecided" and verdict(dev, float(a.U_deg), threshold_deg) != "undecided"
        )
        if before is not None and before.final:
            v: Verdict = before.verdict
            decided_at, k_decided = before.decided_at, before.k_decided
        else:
            v = verdict(dev, k_look * u, threshold_deg) if trusted else "undecided"
            decided_at = look if v != "undecided" else None
            k_decided = k_look if v != "undecided" else None
        out[pair] = PairLook(
            angle_deg=float(a.angle_deg),
            deviation_deg=dev,
            u_deg=u,
            U_deg=float(a.U_deg),
            k_look=k_look,
            U_look_deg=k_look * u,
            verdict=v,
            final=decided_at is not None,
            decided_at=decided_at,
            k_decided=k_decided,
        )
    return out


def all_final(looks: dict[str, PairLook]) -> bool:
    return all(p.final for p in looks.values())


def apply_decisions(
    results: Results,
    last: dict[str, PairLook],
    *,
    looks_planned: int,
    looks_used: int,
    rule: str,
) -> Results:
    """The final results document of a sequential run (a new document).

    Each pair's ``verdict`` becomes its sequential one (final at the look it
    was decided; the last look's boundary for pairs still open at the end of
    the plan), with ``angles.<pair>.decision`` saying at which look and with
    which k; ``decision`` says how the run stopped; ``verdict`` and
    ``orthogonal`` follow the pairs'.
    """
    doc = results.model_copy(deep=True)
    for name, rec in doc.angles.items():
        p = last[name]
        rec.verdict = p.verdict
        rec.decision = AngleDecision(
            look=p.decided_at if p.decided_at is not None else looks_used,
            final=p.final,
            k_look=p.k_decided if p.k_decided is not None else p.k_look,
        )
    overall = overall_verdict([a.verdict or "undecided" for a in doc.angles.values()])
    doc.verdict = overall
    doc.orthogonal = overall == "orthogonal"
    doc.decision = RunDecision(
        until="decided",
        looks_planned=looks_planned,
        looks_used=looks_used,
        stopped="decided" if all_final(last) and looks_used < looks_planned else "complete",
        rule=rule,
    )
    return doc
