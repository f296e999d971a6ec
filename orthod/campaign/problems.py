"""What a check finds wrong, with the field it is about as data.

A :class:`Problem` is one finding of a check (:mod:`orthod.campaign.plan`,
:mod:`orthod.campaign.stage_limits`, :mod:`orthod.campaign.check`): its
message, written for the operator, and the key path of the field in the
campaign it comes from — ``("trajectories", 2, "start_mm")`` — so that a
reader (``orthod check``'s error, ``POST /v1/check`` and ``POST /v1/runs``'s
422 bodies) names the field and its line without reading the message. The
path is into the campaign as loaded: a bench finding is under ``("bench", …)``,
the campaign's ``bench`` key (inline, its own field; a file, the line naming it).

A dataclass, not a pydantic model: problems are made in the plan's inner
loops and never parsed back from a file or the wire (documents read back —
results.json, events.jsonl — are pydantic models, validated on reading).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from orthod.config import BenchConfig, LoadedCampaign
from orthod.errors import ConfigError
from orthod.settings_files import line_of, path_text

#: a key path into a settings document: mapping keys and sequence indices
FieldPath = tuple[str | int, ...]


@dataclass(frozen=True)
class Problem:
    """One finding: ``message`` for the operator, ``path`` the field it is about."""

    message: str
    path: FieldPath = ("trajectories",)

    @property
    def field(self) -> str:
        """The path as the error texts write it: ``trajectories[2].start_mm``."""
        return path_text(self.path)

    def line(self, lines: Mapping[FieldPath, int]) -> int | None:
        """The line of the field in the file (or of the nearest enclosing one)."""
        return line_of(lines, self.path)

    def __str__(self) -> str:
        return self.message


def stage_field(bench: BenchConfig, key: str) -> FieldPath:
    """A stage setting of the campaign's bench: ``bench.stage.KEY`` (``bench.sim.stage.KEY``
    on a simulated bench)."""
    return ("bench", "sim", "stage", key) if bench.sim is not None else ("bench", "stage", key)


def sensors_field(bench: BenchConfig, key: str) -> FieldPath:
    """A sensor setting of the campaign's bench (``bench.sensors.KEY``)."""
    return ("bench", "sensors", key)


def messages(problems: Sequence[Problem]) -> list[str]:
    """The problems' messages, in order."""
    return [p.message for p in problems]


def problems_error(loaded: LoadedCampaign, problems: Sequence[Problem], what: str) -> ConfigError:
    """Problems as a ConfigError naming, for each, the field it comes from and its line."""
    located = [(p.field, p.line(loaded.lines), p.message) for p in problems]
    err = ConfigError(str(loaded.path), located)
    err.args = (f"{loaded.path}: {what}:\n" + str(err),)
    return err


def problem_bodies(problems: Sequence[Problem], with_line: bool = True) -> list[dict[str, object]]:
    """The daemon's problem documents: ``{"path", "line", "reason"}`` (``line`` only
    ``with_line``: a submitted body has no file lines, so it is null)."""
    if with_line:
        return [{"path": p.field, "line": None, "reason": p.message} for p in problems]
    return [{"path": p.field, "reason": p.message} for p in problems]
