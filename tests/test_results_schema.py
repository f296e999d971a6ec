"""results.json is a typed document: its JSON Schema (``orthod schema results``)
comes from the model, every results.json orthod writes validates against it,
and a document read back writes the same bytes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import compensation_helpers
import numpy as np
import pytest
from typer.testing import CliRunner

from orthod.cli.main import app
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.results import Results, parse_results, read_results, results_schema
from orthod.estimate.settings import AnalysisConfig
from orthod.store import dumps_json

demo_dir = compensation_helpers.demo_dir
demo_run = compensation_helpers.demo_run


def _check(schema: dict[str, Any], node: dict[str, Any], value: Any, path: str) -> list[str]:
    """The errors of ``value`` against a JSON Schema ``node`` — the subset of
    draft 2020-12 that pydantic emits ($ref, anyOf, type, properties,
    required, additionalProperties, items, enum, const)."""
    if "$ref" in node:
        name = node["$ref"].rsplit("/", 1)[-1]
        return _check(schema, schema["$defs"][name], value, path)
    if "anyOf" in node:
        for option in node["anyOf"]:
            if not _check(schema, option, value, path):
                return []
        return [f"{path}: matches none of anyOf"]
    errs: list[str] = []
    kinds = {
        "object": dict,
        "array": list,
        "string": str,
        "boolean": bool,
        "null": type(None),
    }
    t = node.get("type")
    if t == "integer":
        if not isinstance(value, int) or isinstance(value, bool):
            return [f"{path}: not an integer"]
    elif t == "number":
        if not isinstance(value, int | float) or isinstance(value, bool):
            return [f"{path}: not a number"]
    elif t is not None and not isinstance(value, kinds[t]):
        return [f"{path}: not {t}"]
    if "enum" in node and value not in node["enum"]:
        errs.append(f"{path}: {value!r} not in {node['enum']}")
    if "const" in node and value != node["const"]:
        errs.append(f"{path}: {value!r} is not {node['const']!r}")
    if isinstance(value, dict):
        props = node.get("properties", {})
        for key in node.get("required", []):
            if key not in value:
                errs.append(f"{path}.{key}: required")
        extra = node.get("additionalProperties", True)
        for key, v in value.items():
            if key in props:
                errs += _check(schema, props[key], v, f"{path}.{key}")
            elif isinstance(extra, dict):
                errs += _check(schema, extra, v, f"{path}.{key}")
            elif extra is False:
                errs.append(f"{path}.{key}: not allowed")
    if isinstance(value, list) and "items" in node:
        for i, v in enumerate(value):
            errs += _check(schema, node["items"], v, f"{path}[{i}]")
    return errs


def validate(doc: dict[str, Any]) -> list[str]:
    schema = results_schema()
    return _check(schema, schema, doc, "$")


def _campaign(seed: int = 0, two_pass: bool = False) -> list[TrajectorySamples]:
    rng = np.random.default_rng(seed)
    out = []
    for j, name in enumerate("xyz"):
        idx = np.arange(20)
        cmd = np.full((20, 3), 25.0)
        cmd[:, j] += 0.4 * idx
        s = (cmd - 25.0) @ np.eye(3) + rng.normal(0, 0.005, (20, 3))
        s[:, (j + 1) % 3] += 0.002 * idx  # a visibly non-square pair
        out.append(TrajectorySamples(name=name, index=idx, cmd=cmd, enc=cmd.copy(), s=s))
    return out


def test_schema_command_prints_the_models_schema() -> None:
    res = CliRunner().invoke(app, ["schema", "results"])
    assert res.exit_code == 0, res.output
    printed = json.loads(res.output)
    assert printed == json.loads(json.dumps(results_schema()))
    assert printed["$id"] == "orthod.results/1"
    assert {"lines", "angles", "verdict", "uncertainty_budget"} <= set(printed["properties"])
    # the records are typed, not free objects
    line = printed["$defs"]["LineRecord"]["properties"]
    assert line["rejected"]["items"] == {"type": "integer"}


@pytest.mark.parametrize(
    "cfg",
    [
        AnalysisConfig(),
        AnalysisConfig(scale_calibration="encoder", sensors={"linearity_mm": 0.001}),
        AnalysisConfig(uncertainty={"method": "monte-carlo", "trials": 200, "seed": 1}),
        AnalysisConfig(method="paper"),
    ],
    ids=["default", "calibrated", "monte-carlo", "paper"],
)
def test_every_analysis_validates_and_round_trips(cfg: AnalysisConfig) -> None:
    res = analyze(_campaign(), cfg)
    doc = res.to_json()
    assert validate(doc) == []
    assert res.unknown_keys() == []  # the estimator writes nothing the model does not name
    again = parse_results(json.loads(dumps_json(doc)))
    assert dumps_json(again.to_json()) == dumps_json(doc)
    assert again.angles["xy"].angle_deg == doc["angles"]["xy"]["angle_deg"]


def test_a_wrong_type_is_refused_with_its_field() -> None:
    doc = analyze(_campaign()).to_json()
    doc["angles"]["xy"]["angle_deg"] = "ninety"
    assert any(e.startswith("$.angles.xy.angle_deg") for e in validate(doc))
    with pytest.raises(ValueError, match=r"angles\.xy\.angle_deg"):
        parse_results(doc)


def test_an_older_minimal_document_still_reads(tmp_path: Path) -> None:
    """A results.json from before the budget, straightness and method blocks."""
    old = {
        "schema": "orthod.results/1",
        "lines": {"x": {"stage_direction": [1, 0, 0], "points": 25, "used": 25}},
        "angles": {"xy": {"angle_deg": 89.9, "u_deg": 0.01, "U_deg": 0.02, "k": 2}},
        "compensation": {"axes": np.eye(3).tolist(), "matrix": np.eye(3).tolist()},
        "some_future_key": {"kept": True},
    }
    (tmp_path / "results.json").write_text(json.dumps(old))
    res = read_results(tmp_path / "results.json")
    assert res.angles["xy"].U_deg == 0.02 and res.angles["xy"].k == 2
    assert res.uncertainty_budget is None and res.lines["x"].rejected == []
    assert res.unknown_keys() == ["some_future_key"]
    assert res.to_json() == old  # read and written back unchanged


def test_the_demo_run_validates(demo_run: Path) -> None:
    doc = json.loads((demo_run / "results.json").read_text())
    assert validate(doc) == []
    assert read_results(demo_run / "results.json").unknown_keys() == []
    assert isinstance(Results.model_validate(doc).lines["x"].rms_residual_mm, float)


def test_the_one_check_names_each_bad_field_in_the_readers_words() -> None:
    """results_problems (the Results models' check) is what the report and the
    export refuse a file with: each bad field once, with what it should be."""
    from orthod.estimate.results import results_problems

    assert results_problems([]) == ["not a JSON object"]
    assert results_problems({"lines": [1, 2]}) == ["lines: a mapping of line name to line expected"]
    bad_line = {"point_mm": [1, 2], "direction": [1, "a", 3], "rejected": [1, "a"]}
    assert results_problems({"lines": {"x": bad_line}}) == [
        "lines.x.point_mm: three numbers expected",
        "lines.x.direction: three numbers expected",
        "lines.x.rejected: a list of point indices expected",
    ]
    assert results_problems({"angles": {"xy": {"angle_deg": 90, "k": "two"}}}) == [
        "angles.xy.k: a number expected"  # one problem, not one per member of int | float
    ]
    assert results_problems({"compensation": {"matrix": [[1, 0], [0, 1]]}}) == [
        "compensation.matrix: a 3×3 matrix of numbers expected"
    ]
    assert results_problems({"run": {"name": 3}}) == ["run: a mapping with name and dir expected"]
    assert results_problems({"lines": {"x": {"stage_direction": None}}}) == []
