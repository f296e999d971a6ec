"""Re-analysis of recorded runs: a run directory (or a bare samples.csv) in,
a results document out, with the run's own settings.

A run directory holds ``campaign.yaml`` (the campaign and bench as run),
``samples.csv`` and, for a verification run, ``compensation_applied.json``.
Analysing it again uses the campaign's own ``analysis`` block (unless one is
given) and its bench's sensor resolution, exactly as the run itself did. A
``campaign.yaml`` that cannot be read or no longer validates is bad input:
a :class:`ConfigError` naming the file, field and line (exit 2).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel

from orthod.config import AnalysisConfig, BenchConfig, read_yaml
from orthod.errors import ConfigError, UserInputError
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.lines import MIN_POINTS
from orthod.estimate.results import RESULTS_SCHEMA, CompensationApplied, Results
from orthod.settings_files import validate_section
from orthod.store import campaign_text, read_samples, to_trajectories

CAMPAIGN_FILE = "campaign.yaml"
APPLIED_FILE = "compensation_applied.json"


def same_campaign(resolved: dict[str, Any], stored: Any) -> bool:
    """Whether ``stored`` (a run's campaign.yaml, parsed) is what ``resolved`` writes.

    Compared as data after the same YAML round trip, so that the order of
    keys and tuples-as-lists do not matter; everything else does.
    """
    return bool(yaml.safe_load(campaign_text(resolved)) == stored)


def read_run_campaign(run_dir: Path) -> tuple[dict[str, Any], dict[tuple[Any, ...], int]]:
    """A run directory's campaign.yaml: (data, line map); ({}, {}) when it has none.

    Bad YAML, or a document that is not a mapping, is a ConfigError naming it.
    """
    path = Path(run_dir) / CAMPAIGN_FILE
    if not path.exists():
        return {}, {}
    data, lines = read_yaml(path)
    if data is None:
        return {}, lines
    if not isinstance(data, dict):
        raise ConfigError(str(path), [("", 1, "expected a mapping of keys at the top level")])
    return data, lines


def _section(
    model: type[BaseModel], key: str, data: dict[str, Any], lines: dict[Any, int], path: Path
) -> Any:
    """``data[key]`` validated as ``model`` (None if absent); errors name ``key.field``."""
    if data.get(key) is None:
        return None
    return validate_section(model, data[key], path, lines, prefix=(key,))


def read_applied(run_dir: Path) -> dict[str, Any] | None:
    """The compensation a verification run applied, from its run directory."""
    path = Path(run_dir) / APPLIED_FILE
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(doc, dict) and "firmware" in doc:
            # a verification run through the controller's own skew correction
            fw = {p: float(doc["firmware"][p]) for p in ("xy", "xz", "yz")}
            return {k: v for k, v in doc.items() if k in ("profile", "run")} | {"firmware": fw}
        np.asarray(doc["matrix"], dtype=float).reshape(3, 3)
        return {"run": str(doc["run"]), "matrix": doc["matrix"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserInputError(f"{path}: not a compensation record: {exc}") from None


def analyze_run_dir(run_dir: Path, analysis: AnalysisConfig | None = None) -> Results:
    """Analyse a run directory's samples.csv with its own (or the given) analysis."""
    run_dir = Path(run_dir)
    data, lines = read_run_campaign(run_dir)
    path = run_dir / CAMPAIGN_FILE
    if analysis is None:
        analysis = _section(AnalysisConfig, "analysis", data, lines, path)
    bench = _section(BenchConfig, "bench", data, lines, path)
    resolution = bench.sensor_resolution_mm() if bench is not None else 0.0
    # a reading outside the sensor's range (a hand edit, a unit mix-up) is left to
    # the estimator's gross-error rule: it becomes a rejected point, reported as such
    order = campaign_order(data)
    trajs = to_trajectories(read_samples(run_dir / "samples.csv"), order)
    results = analyze_partial(trajs, analysis, resolution)
    applied = read_applied(run_dir)
    if applied is not None:
        results.compensation_applied = CompensationApplied.model_validate(applied)
    return results


def campaign_order(data: dict[str, Any]) -> list[str] | None:
    """The trajectory names of a stored campaign, in its order (None if it lists none)."""
    trajs = data.get("trajectories")
    if not isinstance(trajs, list):
        return None
    names = [t.get("name") for t in trajs if isinstance(t, dict)]
    if not names or not all(isinstance(n, str) for n in names):
        return None
    return [str(n) for n in names]


def analyze_partial(
    trajs: list[TrajectorySamples], analysis: AnalysisConfig | None, resolution_mm: float = 0.0
) -> Results:
    """Analyse what there is: a run cut short still yields the lines and angles it has.

    Trajectories with fewer than 3 points are listed under ``incomplete``; with
    fewer than two lines there is no angle, and the document says why.
    """
    usable = [t for t in trajs if len(t.index) >= MIN_POINTS]
    short = {t.name: len(t.index) for t in trajs if len(t.index) < MIN_POINTS}
    if len(usable) >= 2:
        results = analyze(usable, analysis, resolution_mm=resolution_mm)
    else:
        results = Results(
            schema=RESULTS_SCHEMA,
            lines={},
            angles={},
            orthogonal=False,
            verdict="undecided",
            reason=f"{len(usable)} trajectory with 3 or more points; angles need 2",
        )
    if short:
        results.incomplete = short
    return results


def analyze_samples_file(path: Path, analysis: AnalysisConfig | None = None) -> Results:
    """A bare samples.csv: its run directory's settings apply if it sits in one."""
    path = Path(path)
    if (path.parent / CAMPAIGN_FILE).exists() and path.name == "samples.csv":
        return analyze_run_dir(path.parent, analysis)
    return analyze_partial(to_trajectories(read_samples(path)), analysis)
