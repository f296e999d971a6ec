"""Re-analysing recorded runs: partial runs, and a run directory's own settings
that no longer read — each a clear answer or an exit-2 message, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from orthod.campaign.reanalysis import analyze_run_dir, same_campaign
from orthod.errors import ConfigError


@pytest.fixture
def demo_run(workdir: Path, cli) -> Path:
    code, _, err = cli("run", "campaign-demo.yaml")
    assert code == 0, err
    (run,) = sorted((workdir / "runs").iterdir())
    return run


def _keep_rows(run: Path, keep) -> None:
    lines = (run / "samples.csv").read_text().splitlines()
    header, rows = lines[0], lines[1:]
    traj = header.split(",").index("trajectory")
    kept = [r for r in rows if keep(r.split(",")[traj], rows.index(r))]
    (run / "samples.csv").write_text("\n".join([header, *kept]) + "\n")


@pytest.mark.parametrize("as_file", [False, True])
def test_partial_run_with_one_usable_line_says_why_instead_of_crashing(demo_run, cli, as_file):
    # the run was cut during y: all of x, two points of y, nothing of z
    seen: dict[str, int] = {}

    def keep(name: str, _i: int) -> bool:
        seen[name] = seen.get(name, 0) + 1
        return name == "x" or (name == "y" and seen[name] <= 2)

    _keep_rows(demo_run, keep)
    target = str(demo_run / "samples.csv") if as_file else str(demo_run)
    code, out, err = cli("analyze", target)
    assert code == 0, err
    assert "Traceback" not in err
    assert "no angles" in out and "angles need 2" in out
    assert "y: 2 point(s)" in out
    code, out, _ = cli("analyze", target, "--json")
    doc = json.loads(out)
    assert doc["angles"] == {} and doc["verdict"] == "undecided"
    assert doc["incomplete"] == {"y": 2}


def test_bad_analysis_block_in_the_runs_campaign_exits_2_naming_the_field(demo_run, cli):
    path = demo_run / "campaign.yaml"
    data = yaml.safe_load(path.read_text())
    data["analysis"] = {"outliers": {"k": -1}}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    code, _, err = cli("analyze", str(demo_run))
    assert code == 2
    assert "Traceback" not in err
    assert "campaign.yaml" in err and "analysis.outliers.k" in err


def test_bad_yaml_in_the_runs_campaign_exits_2_naming_the_line(demo_run, cli):
    path = demo_run / "campaign.yaml"
    path.write_text(path.read_text() + "analysis: {threshold_deg: 0.05\n")
    code, _, err = cli("analyze", str(demo_run / "samples.csv"))
    assert code == 2
    assert "Traceback" not in err
    assert "campaign.yaml:" in err and "YAML syntax error" in err


def test_a_bench_that_no_longer_validates_is_named_not_read_as_zero_resolution(demo_run):
    path = demo_run / "campaign.yaml"
    data = yaml.safe_load(path.read_text())
    data["bench"]["sim"]["sensors"]["encoding"] = "gray-code"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match=r"bench\.sim\.sensors\.encoding"):
        analyze_run_dir(demo_run).to_json()


def test_reanalysis_uses_the_benchs_sensor_resolution(demo_run):
    stored = json.loads((demo_run / "results.json").read_text())
    again = analyze_run_dir(demo_run).to_json()
    assert again["method"]["resolution_mm"] == stored["method"]["resolution_mm"] > 0


def test_same_campaign_ignores_key_order_and_tuples_but_not_values():
    resolved = {"name": "c", "trajectories": [{"start_mm": (1.0, 2.0, 3.0)}], "bench": {"a": 1}}
    stored = {"bench": {"a": 1}, "name": "c", "trajectories": [{"start_mm": [1.0, 2.0, 3.0]}]}
    assert same_campaign(resolved, stored)
    stored["bench"]["a"] = 2
    assert not same_campaign(resolved, stored)
