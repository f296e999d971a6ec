"""``POST /v1/runs`` bodies: parsed, validated and planned, off the event loop.

Everything here is CPU work on untrusted input, so the application calls it
in a worker thread (never on the event loop) and only after the daemon said
it is free to take a run (a 409 costs no parsing). Bodies are bounded YAML
(:mod:`orthod.yamlio`) or JSON.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orthod.campaign.check import check_campaign
from orthod.campaign.plan import Plan, check_resolvable
from orthod.campaign.problems import problem_bodies
from orthod.config import (
    BenchConfig,
    LoadedCampaign,
    campaign_from_data,
)
from orthod.daemon.errors import BadRequest, Invalid, UnsupportedMediaType
from orthod.errors import ConfigError
from orthod.yamlio import load_yaml

#: request bodies the API reads (anything else is refused with 415 before parsing)
JSON_TYPES = frozenset({"application/json"})
YAML_TYPES = frozenset({"application/yaml", "application/x-yaml"})
BODY_TYPES = JSON_TYPES | YAML_TYPES


def media_type(content_type: str) -> str:
    """``application/yaml; charset=utf-8`` → ``application/yaml``."""
    return content_type.split(";")[0].strip().lower()


def parse_campaign_body(body: bytes, content_type: str) -> Any:
    """The body as data: JSON or bounded YAML by its content type (400 when unparsable)."""
    ctype = media_type(content_type)
    if ctype not in BODY_TYPES:
        raise UnsupportedMediaType(
            f"unsupported content type {ctype or '(none)'!r}: send application/yaml, "
            "application/x-yaml or application/json"
        )
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BadRequest(f"body is not UTF-8: {exc}") from None
    if ctype in JSON_TYPES:
        try:
            return json.loads(text)
        except (json.JSONDecodeError, RecursionError) as exc:
            raise BadRequest(f"invalid JSON: {exc}") from None
    try:
        return load_yaml(text)[0]
    except yaml.YAMLError as exc:
        raise BadRequest(f"invalid YAML: {exc}") from None


@dataclass(frozen=True)
class Submission:
    """A campaign checked for the daemon's bench, ready to be given a run directory."""

    loaded: LoadedCampaign
    plan: Plan
    ignored_bench: bool


def config_problems(exc: ConfigError) -> list[dict[str, Any]]:
    return [{"path": p, "line": line, "reason": r} for p, line, r in exc.problems]


def plan_submission(
    data: Any,
    bench_cfg: BenchConfig,
    command_for: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Submission:
    """Validate a submitted campaign and plan it on the daemon's bench (422 naming
    fields for a campaign that does not validate). The plan may carry problems:
    ``POST /v1/check`` shows them, ``POST /v1/runs`` refuses them.

    ``command_for``: a verification run's transform (target → stage command),
    applied before the travel check as ``orthod run --compensation`` does.
    """
    ignored_bench = isinstance(data, dict) and "bench" in data
    if ignored_bench:
        # The daemon's own bench runs every campaign; whatever this names is ignored.
        data = {k: v for k, v in data.items() if k != "bench"}
    try:
        campaign = campaign_from_data(data, source="campaign")
    except ConfigError as exc:
        raise Invalid(f"invalid campaign: {exc}", problems=config_problems(exc)) from None
    loaded = LoadedCampaign(campaign=campaign, bench=bench_cfg, path=Path("<request>"))
    plan = check_campaign(campaign, bench_cfg, command_for)
    plan.problems.extend(check_resolvable(campaign, bench_cfg))
    return Submission(loaded, plan, ignored_bench)


def validate_submission(
    data: Any,
    bench_cfg: BenchConfig,
    command_for: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Submission:
    """A submission that validates and can run as planned (422 naming each field otherwise)."""
    sub = plan_submission(data, bench_cfg, command_for)
    if sub.plan.problems:
        problems = problem_bodies(sub.plan.problems)
        raise Invalid(
            "the campaign cannot run as planned on this bench; nothing was moved:\n  "
            + "\n  ".join(f"{p['path']}: {p['reason']}" for p in problems),
            problems=problems,
        )
    return sub
