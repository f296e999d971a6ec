"""A compensation the controller itself holds: the firmware's skew correction.

Frames (docs/reference.md §9, §12): a Klipper with a skew profile in force
maps every G-code position r (the orthogonal frame O-XGH, mm) to the machine
position ``skew_transform(factors, r)``. A verification run through it
(``orthod run CAMPAIGN --compensation firmware``) plans each target t in
O-XGH; the machine is to stand at ``skew_transform(factors, t)`` (machine
coordinates, what the rulers and the travel check see), and the stage
driver sends the G-code position whose transform that is — t itself — so
the firmware's own correction is what is measured.

``orthod apply`` leaves a record in the measured run's directory
(:data:`APPLIED_TO_CONTROLLER`: the factors, the profile, when), so that a
verification run finds the run its factors came from and its report can
show before and after.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import FirmwareCompensation, Stage
from drivers.errors import CompensationNotHeld
from orthod.errors import RunFailed, UserInputError
from orthod.machine.transform import PAIRS, RunCompensation, skew_transform
from orthod.store import atomic_write_text, dumps_json

#: written into the measured run's directory by ``orthod apply``
APPLIED_TO_CONTROLLER = "applied_to_controller.json"
#: factors that agree this well are the same compensation (printed and read back)
SAME_FACTORS = 1e-9


@dataclass(frozen=True)
class FirmwareSkew:
    """The skew factors a controller applies to every move (xy, xz, yz, dimensionless).

    ``profile``: the name the controller keeps them under ("" when none);
    ``run``: the run directory's name they were measured in, when known.
    """

    factors: dict[str, float]
    profile: str = ""
    run: str | None = None
    #: how to take them out of force, in the controller's words
    clear_hint: str = field(default="", compare=False)

    def command_for(self, target_mm: np.ndarray, origin_mm: np.ndarray | None = None) -> np.ndarray:
        """Where the machine stands (machine coordinates, mm) for target(s) t in O-XGH:
        the firmware's transform of t (``origin_mm`` is the machine zero, as the firmware's)."""
        return skew_transform(self.factors, np.asarray(target_mm, dtype=float))

    def applied(self) -> dict[str, Any]:
        """results.json's ``compensation_applied`` of a verification run through it."""
        out: dict[str, Any] = {"firmware": {p: float(self.factors[p]) for p in PAIRS}}
        if self.profile:
            out["profile"] = self.profile
        if self.run:
            out["run"] = self.run
        return out

    def same_as(self, other: dict[str, float]) -> bool:
        return all(abs(float(other[p]) - float(self.factors[p])) <= SAME_FACTORS for p in PAIRS)

    def describe(self) -> str:
        words = ", ".join(f"{p}={self.factors[p]:+.9f}" for p in PAIRS)
        return words + (f" (profile {self.profile!r})" if self.profile else "")


def record_applied(
    run_dir: Path, factors: dict[str, float], *, profile: str, controller: str, saved: bool
) -> None:
    """Note in the measured run's directory that its factors went into a controller."""
    doc = {
        "controller": controller,
        "profile": profile,
        "factors": {p: float(factors[p]) for p in PAIRS},
        "saved": saved,
        "t": datetime.now(UTC).isoformat(timespec="milliseconds"),
    }
    atomic_write_text(Path(run_dir) / APPLIED_TO_CONTROLLER, dumps_json(doc) + "\n")


def measured_run_of(skew: FirmwareSkew, runs_dir: Path) -> str | None:
    """The run in ``runs_dir`` whose factors were applied and are now in force, if any
    (the newest of them); None when none is found."""
    found: list[tuple[str, str]] = []
    try:
        children = list(Path(runs_dir).iterdir())
    except OSError:
        return None
    for child in children:
        path = child / APPLIED_TO_CONTROLLER
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            if skew.same_as(doc["factors"]):
                found.append((str(doc.get("t", "")), child.name))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return max(found)[1] if found else None


def verification_skew(held: FirmwareCompensation, runs_dir: Path) -> FirmwareSkew:
    """The compensation of a verification run through the skew ``held`` by the
    controller (``--compensation firmware``, or a daemon submission's
    ``compensation: firmware``), with the run in ``runs_dir`` it was measured in."""
    skew = FirmwareSkew(held.factors(), profile=held.profile, clear_hint=held.clear_hint)
    return FirmwareSkew(
        skew.factors,
        profile=skew.profile,
        run=measured_run_of(skew, runs_dir),
        clear_hint=skew.clear_hint,
    )


def from_applied(doc: dict[str, Any]) -> FirmwareSkew | None:
    """The firmware skew a run's ``compensation_applied`` records (None: not a firmware one)."""
    fw = doc.get("firmware")
    if not isinstance(fw, dict):
        return None
    return FirmwareSkew(
        factors={p: float(fw[p]) for p in PAIRS},
        profile=str(doc.get("profile", "")),
        run=str(doc["run"]) if doc.get("run") else None,
    )


# -- orthod apply: a run's factors into the controller -------------------------------
#: a Klipper profile name: what its SKEW_PROFILE takes as one word
_PROFILE_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class AppliedToController:
    """What ``orthod apply`` did: the run's factors, what was in force before and after."""

    controller: str  # the bench's driver tag ("klipper")
    run: str
    profile: str
    requested: dict[str, float]
    before: dict[str, float] | None  # None: no skew correction was in force
    in_force: dict[str, float]
    saved: bool

    def as_json(self) -> dict[str, Any]:
        """``apply --json`` and ``POST /v1/stage/compensation`` (docs/reference.md §12)."""
        return {
            "controller": self.controller,
            "profile": self.profile,
            "in_force": self.in_force,
            "saved": self.saved,
            "before": self.before,
            "run": self.run,
        }


def default_profile(comp: RunCompensation) -> str:
    """The profile name ``orthod apply`` uses without ``--profile``: orthod_<run id>."""
    return "orthod_" + re.sub(r"[^A-Za-z0-9]+", "_", comp.run).strip("_")


def apply_to_controller(
    stage: Stage,
    comp: RunCompensation,
    *,
    controller: str,
    profile: str | None = None,
    save: bool = False,
) -> AppliedToController:
    """Write the run's skew factors into the controller, read them back (docs/reference.md §12).

    The factors are the run's (:meth:`RunCompensation.factors`, §9). A
    controller that cannot hold them (GRBL, Zaber) is a UserInputError (exit
    2) pointing to ``orthod compensate``; factors read back different from
    those written are a RunFailed (exit 1). The run directory gets the
    record (:func:`record_applied`) a verification run finds.
    """
    name = profile or default_profile(comp)
    if not _PROFILE_NAME.match(name):
        raise UserInputError(
            f"--profile: {name!r} is not a profile name (letters, digits, _ . -; one word)"
        )
    factors = comp.factors().as_dict()
    try:
        before = stage.firmware_compensation()
        held = stage.hold_compensation(factors, profile=name, save=save)
    except CompensationNotHeld as exc:
        raise UserInputError(
            f"{exc.reason}: it cannot hold a skew correction. Rewrite the G-code instead: "
            f"orthod compensate {comp.source.parent} IN.gcode -o OUT.gcode"
        ) from None
    in_force = held.factors()
    if not all(abs(in_force[p] - factors[p]) <= SAME_FACTORS for p in PAIRS):
        raise RunFailed(
            f"the {stage.controller_name} reads back "
            + ", ".join(f"{p}={in_force[p]:+.12f}" for p in PAIRS)
            + " for "
            + ", ".join(f"{p}={factors[p]:+.12f}" for p in PAIRS)
        )
    record_applied(comp.source.parent, factors, profile=name, controller=controller, saved=save)
    return AppliedToController(
        controller=controller,
        run=comp.run,
        profile=name,
        requested=factors,
        before=None if before is None else before.factors(),
        in_force=in_force,
        saved=save,
    )
