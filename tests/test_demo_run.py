"""The demo campaign end to end on the in-process simulated bench."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from spec_examples import MINIMAL_SIM_BENCH, SPEC_CAMPAIGN

from orthod.store import SAMPLES_HEADER


def _run_dir(workdir: Path) -> Path:
    dirs = sorted((workdir / "runs").iterdir())
    assert len(dirs) == 1
    return dirs[0]


def test_demo_measures_the_true_angles_within_uncertainty(workdir, cli):
    code, out, err = cli("run", "campaign-demo.yaml")
    assert code == 0, err
    run = _run_dir(workdir)
    for name in ("campaign.yaml", "samples.csv", "events.jsonl", "results.json", "report.html"):
        assert (run / name).exists(), name
    assert (run / "samples.csv").read_text().splitlines()[0] == SAMPLES_HEADER
    assert len((run / "samples.csv").read_text().splitlines()) == 1 + 75
    results = json.loads((run / "results.json").read_text())
    truth = yaml.safe_load((workdir / "bench-sim.yaml").read_text())["sim"]["stage"]["angles_deg"]
    for pair in ("xy", "xz", "yz"):
        a = results["angles"][pair]
        # within 3 standard uncertainties of the simulated truth, and U is a few 0.01°
        assert abs(a["angle_deg"] - truth[pair]) < 3 * a["u_deg"], (pair, a, truth[pair])
        assert 0.005 < a["U_deg"] < 0.1
    assert "xy" in out and "non-orthogonal" in out
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    assert events[0]["event"] == "start"
    assert events[-1] == {**events[-1], "event": "stop", "status": "completed"}


def test_same_seed_gives_identical_results(workdir, cli):
    assert cli("run", "campaign-demo.yaml")[0] == 0
    assert cli("run", "campaign-demo.yaml")[0] == 0
    a, b = sorted((workdir / "runs").iterdir())
    ra = json.loads((a / "results.json").read_text())
    rb = json.loads((b / "results.json").read_text())
    # "run" and "meta" (traceability: start and end times) belong to each run
    ra.pop("run"), rb.pop("run"), ra.pop("meta"), rb.pop("meta")
    assert ra == rb
    assert (a / "samples.csv").read_text() == (b / "samples.csv").read_text()


def test_analyze_reproduces_the_runs_results(workdir, cli):
    assert cli("run", "campaign-demo.yaml")[0] == 0
    run = _run_dir(workdir)
    stored = json.loads((run / "results.json").read_text())
    stored.pop("run"), stored.pop("meta")  # a re-analysis is not a run: no traceability
    stored.pop("to_decide", None)  # nor the planner's answer from the run's own timing
    code, out, _ = cli("analyze", str(run), str(run / "samples.csv"), "--json")
    assert code == 0
    docs = [json.loads(line) for line in out.strip().splitlines()]
    assert len(docs) == 2
    for doc in docs:
        assert doc == stored


def test_analyze_with_paper_method_differs_and_says_so(workdir, cli):
    assert cli("run", "campaign-demo.yaml")[0] == 0
    run = _run_dir(workdir)
    (workdir / "paper.yaml").write_text("method: paper\n")
    code, out, _ = cli("analyze", str(run), "--analysis", "paper.yaml", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["method"]["analysis"] == "paper"
    assert doc["method"]["outliers"]["method"] == "fixed"
    assert doc["method"]["outliers"]["threshold_mm"] == 0.02


def test_check_prints_the_plan_and_moves_nothing(workdir, cli):
    code, out, _ = cli("check", "campaign-demo.yaml")
    assert code == 0
    assert "75 points" in out
    assert "x: 25 points from (21.400, 25.000, 25.000) to (28.600, 25.000, 25.000)" in out
    assert not (workdir / "runs").exists()


def test_run_files_are_readable_by_the_group_and_others(workdir, cli):
    import os
    import stat

    old = os.umask(0o022)
    try:
        assert cli("run", "campaign-demo.yaml")[0] == 0
    finally:
        os.umask(old)
    run = _run_dir(workdir)
    for f in run.iterdir():
        mode = stat.S_IMODE(f.stat().st_mode)
        assert mode == 0o644, (f.name, oct(mode))


def test_the_spec_example_runs_on_a_bench_with_only_the_required_sim_keys(workdir, cli):
    """The simulated operator centres the sensors on the volume the campaign visits."""
    import math

    import numpy as np

    (workdir / "bench-min.yaml").write_text(MINIMAL_SIM_BENCH)
    (workdir / "stage-a.yaml").write_text(SPEC_CAMPAIGN)
    assert cli("check", "stage-a.yaml")[0] == 0
    code, _, err = cli("run", "stage-a.yaml", "--json")
    assert code == 0, err
    results = json.loads(_run_dir(workdir).joinpath("results.json").read_text())
    # x and y are stage axes; z is virtual: [0, 0.05, 1] in stage coordinates
    from sim_backends.bench import axes_from_angles

    axes = axes_from_angles(89.9, 90.1, 90.0)
    z = axes @ (np.array([0.0, 0.05, 1.0]) / math.hypot(0.05, 1.0))
    truth = {
        "xy": 89.9,
        "xz": math.degrees(math.acos(axes[:, 0] @ z)),
        "yz": math.degrees(math.acos(axes[:, 1] @ z)),
    }
    for pair, angle in truth.items():
        a = results["angles"][pair]
        assert abs(a["angle_deg"] - angle) < 3 * a["u_deg"], (pair, a["angle_deg"], angle)
