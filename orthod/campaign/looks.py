"""The looks of a campaign that stops when decided: an analysis after each round.

After round j the estimator runs on every row of rounds 0…j (by index, so a
resumed run that already holds part of round j+1 looks at the same data as
the first session did), each pair's verdict is taken under look j's
boundary (:mod:`orthod.estimate.decisions`), and a ``look`` event records
each pair's angle, U and verdict then. A look already in events.jsonl (a
resumed run) is recomputed, identically, but not logged again.
"""

from __future__ import annotations

from typing import Any

from orthod.campaign.plan import PlannedTrajectory
from orthod.campaign.rounds import points_per_round, round_of
from orthod.config import CampaignConfig
from orthod.documents.events import Look
from orthod.errors import EstimationError
from orthod.estimate.analysis import analyze
from orthod.estimate.decisions import (
    PairLook,
    all_final,
    apply_decisions,
    information_fractions,
    look_verdicts,
    rule_text,
    sequential_boundaries,
)
from orthod.estimate.results import Results
from orthod.store import RunStore, read_run_events, read_samples, to_trajectories


def logged_looks(store: RunStore) -> set[int]:
    """The look numbers (1-based) events.jsonl already holds."""
    return {ev.look for ev in read_run_events(store.events_path) if isinstance(ev, Look)}


class SequentialLooks:
    """The ``on_round`` of a sequential run: analyse, decide, log; True when all are final."""

    def __init__(
        self,
        campaign: CampaignConfig,
        store: RunStore,
        rounds: list[list[PlannedTrajectory]],
        *,
        resolution_mm: float,
    ) -> None:
        self.campaign = campaign
        self.store = store
        self.looks = campaign.acquisition.looks_planned
        self.resolution_mm = resolution_mm
        self.fractions = information_fractions(points_per_round(rounds))
        self.k = float(campaign.analysis.uncertainty.k)
        self.ks = sequential_boundaries(self.fractions, self.k)
        self.rule = rule_text(self.ks, self.k)
        self.last: dict[str, PairLook] = {}
        self.looks_used = 0
        self._logged = logged_looks(store)

    def __call__(self, j: int) -> bool:
        """Look j (0-based) after round j; True when every pair is final."""
        look = j + 1
        rows = [
            s for s in read_samples(self.store.samples_path) if round_of(s.index, self.looks) <= j
        ]
        fields: dict[str, Any] = {
            "look": look,
            "of": self.looks,
            "points": len(rows),
            "fraction": self.fractions[j],
            "k_look": self.ks[j],
        }
        try:
            results = analyze(
                to_trajectories(rows), self.campaign.analysis, resolution_mm=self.resolution_mm
            )
        except EstimationError as exc:
            # a look that cannot be analysed decides nothing; the rounds go on
            if look not in self._logged:
                self.store.event(
                    Look.model_validate(
                        {**fields, "error": str(exc), "pairs": {}, "all_final": False}
                    )
                )
            self.looks_used = look
            return False
        self.last = look_verdicts(
            results.angles, look, self.ks[j], float(results.threshold_deg or 0.0), self.last
        )
        self.looks_used = look
        done = all_final(self.last)
        if look not in self._logged:
            pairs = {name: p.as_dict() for name, p in self.last.items()}
            self.store.event(Look.model_validate({**fields, "pairs": pairs, "all_final": done}))
        return done

    def final_results(self, results: Results) -> Results:
        """The run's results.json with the sequential verdicts and the decision block."""
        if set(self.last) != set(results.angles):
            # the last look could not be analysed but the whole run can: decide it now
            self.last = look_verdicts(
                results.angles,
                self.looks_used,
                self.ks[self.looks_used - 1],
                float(results.threshold_deg or 0.0),
                self.last,
            )
        return apply_decisions(
            results,
            self.last,
            looks_planned=self.looks,
            looks_used=self.looks_used,
            rule=self.rule,
        )
