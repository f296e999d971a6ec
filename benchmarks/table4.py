"""The paper's Table 4 bench, shared by benchmarks/accuracy.py and benchmarks/drift.py.

Six groups of three virtual trajectories whose mutual angles are 90° …
82.728° (stage coordinates), 25 points × 0.3 mm each, sensors of 10 µm,
beams tilted within ±10° and the gauge block within ±1° afresh in every
campaign, straight guides. The benchmarks differ only in what they add to
the sensors and the acquisition, so one function builds the study.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from orthod.study.sensitivity import MonteCarloStudy

GROUPS = (90.0, 88.578, 87.137, 85.682, 84.213, 82.728)


def symmetric_directions(angle_deg: float) -> list[list[float]]:
    """Three unit vectors with every pairwise angle equal to angle_deg (stage coordinates)."""
    c = math.cos(math.radians(angle_deg))
    a = math.sqrt(1 - c)
    b = (math.sqrt(1 + 2 * c) - a) / 3
    return [[a * (i == j) + b for j in range(3)] for i in range(3)]


def table4_study(
    angle_deg: float,
    seeds: int,
    *,
    sensors: dict[str, Any] | None = None,
    acquisition: dict[str, Any] | None = None,
) -> MonteCarloStudy:
    """One Table 4 group as a Monte Carlo study of ``seeds`` campaigns.

    ``sensors`` adds keys to the sensors' sim block (HG-C1030, 10 µm noise);
    ``acquisition`` is the study's acquisition block as given.
    """
    dirs = symmetric_directions(angle_deg)
    return MonteCarloStudy.model_validate(
        {
            "study": "monte-carlo",
            "campaigns": seeds,
            "sim": {
                # straight guides and a fine step grid (0.01 µm): the default 1 µm grid
                # bends a virtual trajectory into a staircase whose closed-loop landings
                # tilt it by up to 0.015° at 82.7° — the stage's error, not the estimator's
                "stage": {"straightness_um": 0.0, "steps_per_mm": 100000},
                "sensors": {"model": "HG-C1030", "noise_sd_mm": 0.01, **(sensors or {})},
            },
            "acquisition": acquisition or {},
            "vary": {
                "sensor_tilt_deg": {"distribution": "uniform", "value": 10},
                "block_rotation_deg": {"distribution": "uniform", "value": 1},
            },
            "trajectories": [
                {"name": n, "direction": d, "step_mm": 0.3, "points": 25}
                for n, d in zip("xyz", dirs, strict=True)
            ],
        }
    )


def seeds_option(default: int = 2000) -> int:
    """The benchmarks' one option, ``--seeds``: simulated campaigns per group."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=default)
    return int(ap.parse_args().seeds)
