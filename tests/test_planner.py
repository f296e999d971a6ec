"""``orthod plan``: the planned campaign decides, as predicted, in the time predicted."""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path

import pytest
import yaml

from orthod.campaign.check import check_campaign
from orthod.config import load_campaign

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from planner import bench_kind, planned, run_campaign  # noqa: E402

SUMMARY_KEYS = {
    "reachable",
    "threshold_deg",
    "tur",
    "target_U_deg",
    "pairs",
    "duration_s",
    "breakdown_s",
    "passes",
    "limiting",
    "inputs",
    "campaign",
}


@pytest.mark.parametrize(
    ("kind", "seeds"),
    [("shipped", (7, 8)), ("10hz-drift", (9,)), ("long-range", (7,)), ("slow-stage", (8,))],
)
def test_planned_campaign_reaches_the_target_as_predicted(tmp_path: Path, kind: str, seeds):
    """Run with seeds other than the bench's: U ≤ T/4 on every pair, within ±20 % of the
    prediction, the run's bench time within ±10 % of the predicted (virtual clock)."""
    campaign, doc = planned(bench_kind(kind))
    assert doc["reachable"] is True
    target = doc["target_U_deg"]
    assert target == pytest.approx(0.0125)
    for seed in seeds:
        run = run_campaign(campaign, seed, tmp_path)
        for pair, u in run["U_deg"].items():
            assert u <= target, (kind, seed, pair, u)
            assert u == pytest.approx(doc["pairs"][pair]["U_deg"], rel=0.2), (kind, seed, pair)
        assert run["duration_s"] == pytest.approx(doc["duration_s"], rel=0.1), (kind, seed)
    b = doc["breakdown_s"]
    assert sum(b.values()) == pytest.approx(doc["duration_s"])
    if kind == "10hz-drift":
        # 1 µm/min over ~5 min a line would bias one pass by more than U/4: two passes
        assert doc["passes"] == 2
        assert b["reads"] > b["moves"]  # 10 conversions a second dominate
    if kind == "slow-stage":
        assert b["moves"] > 0.3 * doc["duration_s"]


def test_out_of_reach_gives_the_best_campaign_within_the_time_and_says_why(workdir, cli):
    (workdir / "b1400.yaml").write_text(yaml.safe_dump(bench_kind("hgc1400-10hz")))
    code, out, err = cli("plan", "b1400.yaml", "--max-time-min", "20", "-o", "c.yaml", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert set(doc) == SUMMARY_KEYS
    assert doc["reachable"] is False
    assert doc["duration_s"] <= 20 * 60
    assert min(p["U_deg"] for p in doc["pairs"].values()) > doc["target_U_deg"]
    words = doc["limiting"]
    assert "sensor noise" in words and "min of bench time" in words and "less noise" in words
    # the campaign written is one check accepts, within the 20 minutes
    code, out, err = cli("check", "c.yaml")
    assert code == 0, err
    loaded = load_campaign(workdir / "c.yaml")
    plan = check_campaign(loaded.campaign, loaded.bench)
    assert plan.problems == [] and plan.duration_s == pytest.approx(doc["duration_s"])


def test_summary_keys_inputs_and_angles_only(workdir, cli):
    code, out, err = cli("plan", "bench-sim.yaml", "--json", "--pairs", "xy")
    assert code == 0, err
    doc = json.loads(out)  # --json: only JSON on stdout
    assert set(doc) == SUMMARY_KEYS
    assert list(doc["pairs"]) == ["xy"]
    assert set(doc["breakdown_s"]) == {"moves", "settle", "reads", "other"}
    assert [t["name"] for t in doc["campaign"]["trajectories"]] == ["x", "y"]
    for entry in doc["inputs"].values():
        assert set(entry) == {"value", "source"}
    assert doc["inputs"]["noise_sd_mm"]["value"] == 0.01
    assert "sim.sensors.noise_sd_mm" in doc["inputs"]["noise_sd_mm"]["source"]
    # uniform spacing on the step grid, centred on the sensors' zero
    t = doc["campaign"]["trajectories"][0]
    assert round(t["step_mm"] * 1000) == pytest.approx(t["step_mm"] * 1000, abs=1e-6)
    assert t["start_mm"][0] + 0.5 * t["step_mm"] * (t["points"] - 1) == pytest.approx(25, abs=1e-3)

    code, out, err = cli("plan", "bench-sim.yaml", "--json", "--angles-only")
    assert code == 0, err
    ends = json.loads(out)
    pos = ends["campaign"]["trajectories"][0]["positions_mm"]
    assert pos == sorted(pos) and len(set(pos)) == len(pos)
    gaps = [b - a for a, b in itertools.pairwise(pos)]
    assert max(gaps) > 20 * min(gaps)  # end-weighted: clusters at both ends
    uniform = json.loads(cli("plan", "bench-sim.yaml", "--json")[1])
    assert ends["duration_s"] < 0.8 * uniform["duration_s"]
    assert max(p["U_deg"] for p in ends["pairs"].values()) <= ends["target_U_deg"]


def test_plan_from_a_pilot_run_uses_its_measured_noise_and_says_so(workdir, cli):
    bench = yaml.safe_load((workdir / "bench-sim.yaml").read_text())
    bench["sim"]["sensors"]["noise_sd_mm"] = 0.02  # the truth; the bench file will say 0.01
    (workdir / "truth.yaml").write_text(yaml.safe_dump(bench))
    demo = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    demo["bench"] = "truth.yaml"
    for t in demo["trajectories"]:
        t["points"] = 12
        t["step_mm"] = 0.6
    (workdir / "pilot.yaml").write_text(yaml.safe_dump(demo))
    assert cli("run", "pilot.yaml")[0] == 0
    (run,) = list((workdir / "runs").iterdir())
    code, out, err = cli("plan", "bench-sim.yaml", "--from", str(run), "--json")
    assert code == 0, err
    doc = json.loads(out)
    noise = doc["inputs"]["noise_sd_mm"]
    assert str(run) in noise["source"] and "√8" in noise["source"]
    assert noise["value"] == pytest.approx(0.02, rel=0.25)
    assert str(run) in doc["inputs"]["time_per_point_extra_s"]["source"]
    nominal = json.loads(cli("plan", "bench-sim.yaml", "--json")[1])
    # twice the noise: about four times the reads for the same U
    assert doc["duration_s"] > 1.5 * nominal["duration_s"]


@pytest.mark.parametrize(
    ("args", "must"),
    [
        (["plan", "nope.yaml"], "nope.yaml"),
        (["plan", "bench-sim.yaml", "--pairs", "xw"], "--pairs"),
        (["plan", "bench-sim.yaml", "--from", "no-run"], "--from no-run"),
        (["plan", "bench-sim.yaml", "--tur", "0.5"], "--tur"),
        (["plan", "campaign-demo.yaml"], "campaign-demo.yaml"),
    ],
)
def test_bad_input_exits_2(workdir, cli, args, must):
    code, out, err = cli(*args)
    assert code == 2, (out, err)
    assert must in err and "Traceback" not in err


def test_shipped_decide_campaign_is_the_planners_and_decides_before_and_after(workdir, cli):
    """configs/campaign-decide.yaml: as the planner makes it, three decided verdicts on the
    shipped bench, and a verification run after compensation with it finds all orthogonal."""
    shipped = yaml.safe_load((ROOT / "configs" / "campaign-decide.yaml").read_text())
    code, out, err = cli("plan", "bench-sim.yaml", "--json")
    assert code == 0, err
    made = json.loads(out)["campaign"]
    for key in ("trajectories", "acquisition", "analysis"):
        assert shipped[key] == made[key], key
    code, out, err = cli("run", "campaign-decide.yaml")
    assert code == 0, err
    (run,) = list((workdir / "runs").iterdir())
    results = json.loads((run / "results.json").read_text())
    verdicts = {p: a["verdict"] for p, a in results["angles"].items()}
    assert verdicts == dict.fromkeys(("xy", "xz", "yz"), "non-orthogonal")
    assert all(a["U_deg"] <= 0.0125 for a in results["angles"].values())
    code, out, err = cli("run", "campaign-decide.yaml", "--compensation", str(run))
    assert code == 0, err
    (after,) = [d for d in (workdir / "runs").iterdir() if d != run]
    results = json.loads((after / "results.json").read_text())
    assert {p: a["verdict"] for p, a in results["angles"].items()} == dict.fromkeys(
        ("xy", "xz", "yz"), "orthogonal"
    )
