"""Verification runs (docs/reference.md §4): the demo's compensation makes the simulated stage square.

The demo run measures a deliberately skewed stage (non-orthogonal); a second
run of the same campaign with ``--compensation`` commands every target t in
O-XGH as C·t, and the angles it measures — those of the compensated axes —
are within their U of 90°.
"""

from __future__ import annotations

import json
import shutil

import compensation_helpers
import numpy as np
import yaml
from compensation_helpers import run_campaign
from test_daemon import client, wait_final

from orthod.store import read_events, read_samples

# shared fixtures: the demo run (once per session) and the daemon starter
demo_dir = compensation_helpers.demo_dir
demo_run = compensation_helpers.demo_run


def test_the_compensated_demo_is_square_within_its_uncertainty(workdir, demo_run):
    # the earlier run beside the new one, as in one runs directory
    demo_run = shutil.copytree(demo_run, workdir / "runs" / demo_run.name)
    before = json.loads((demo_run / "results.json").read_text())
    assert before["verdict"] == "non-orthogonal"
    c = np.array(before["compensation"]["matrix"])

    verify = run_campaign(workdir, "campaign-demo.yaml", "--compensation", str(demo_run))
    after = json.loads((verify / "results.json").read_text())
    assert after["compensation_applied"] == {"run": demo_run.name, "matrix": c.tolist()}
    for pair, a in after["angles"].items():
        assert abs(a["angle_deg"] - 90.0) <= a["U_deg"], (pair, a)
        assert a["verdict"] != "non-orthogonal"
        # and the compensation made a difference far beyond the noise
        assert abs(before["angles"][pair]["deviation_deg"]) > abs(a["deviation_deg"])
    assert after["verdict"] != "non-orthogonal"

    # every point was commanded as C·t, t the planned target in O-XGH
    campaign = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    first = {t["name"]: t for t in campaign["trajectories"]}
    samples = read_samples(verify / "samples.csv")
    for s in samples:
        t = first[s.trajectory]
        target = (
            np.array(t["start_mm"])
            + s.index * t["step_mm"] * np.eye(3)["xyz".index(t["direction"])]
        )
        assert np.allclose(s.cmd, c @ target, atol=1e-12), s
    start = next(e for e in read_events(verify / "events.jsonl") if e["event"] == "start")
    assert start["compensation"] == demo_run.name
    # the report puts before and after side by side
    report = (verify / "report.html").read_text()
    section = report[report.index('id="verification"') :]
    for pair in ("xy", "xz", "yz"):
        b, a = before["angles"][pair], after["angles"][pair]
        row = section[section.index(f"<td>{pair}</td>") :].split("</tr>")[0]
        assert f"{b['angle_deg']:.5f} ± {b['U_deg']:.5f}" in row
        assert f"{a['angle_deg']:.5f} ± {a['U_deg']:.5f}" in row
    assert "non-orthogonal" in section


def test_the_travel_check_applies_to_the_compensated_commands(workdir, cli, demo_run):
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    # x at 5 µm from the edge at y = 40: C·t moves x by ≈ −40 mm × the measured xy
    # skew (tens of µm, whatever the demo's noise draws), outside
    data["trajectories"] = [
        {"name": "x", "direction": "x", "start_mm": [0.005, 40, 25], "step_mm": 0.3, "points": 5},
        {"name": "y", "direction": "y", "start_mm": [5, 40, 25], "step_mm": 0.3, "points": 5},
    ]
    data["acquisition"]["approach_mm"] = 0
    (workdir / "edge.yaml").write_text(yaml.safe_dump(data))
    code, _, err = cli("run", "edge.yaml", "--compensation", str(demo_run))
    assert code == 2, err
    assert "trajectory 'x' point 0" in err and "outside travel_mm.x [0, 50]" in err
    assert not (workdir / "runs").exists() or not any((workdir / "runs").iterdir())


def test_a_missing_compensation_run_is_exit_2_naming_it(workdir, cli):
    code, _, err = cli("run", "campaign-demo.yaml", "--compensation", "runs/nope")
    assert code == 2 and "runs/nope/results.json" in err


def test_resume_keeps_the_compensation_it_started_with(workdir, cli, demo_run):
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    for t in data["trajectories"]:
        t["points"] = 4
    (workdir / "short.yaml").write_text(yaml.safe_dump(data))
    plain = run_campaign(workdir, "short.yaml")
    code, _, err = cli("run", "short.yaml", "--resume", str(plain), "--compensation", str(demo_run))
    assert code == 2 and "not a verification run" in err
    verify = run_campaign(workdir, "short.yaml", "--compensation", str(demo_run))
    (verify / "results.json").unlink()
    code, _, err = cli("run", "short.yaml", "--resume", str(verify))
    assert code == 0, err
    resumed = json.loads((verify / "results.json").read_text())
    assert resumed["compensation_applied"]["run"] == demo_run.name
    code, _, err = cli("run", "short.yaml", "--resume", str(verify), "--compensation", str(plain))
    assert code == 2 and "differs" in err


def test_the_daemon_runs_a_submission_with_a_compensation_key(workdir, serve, demo_run):
    # the earlier run must be one of the daemon's own (under its --runs-dir)
    shutil.copytree(demo_run, workdir / "d-runs" / demo_run.name)
    d = serve(workdir / "bench-sim.yaml")
    c = client(d)
    campaign = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    for t in campaign["trajectories"]:
        t["points"] = 6
    r = c.post("/v1/runs", json={**campaign, "compensation": demo_run.name})
    assert r.status_code == 202, r.text
    rec = wait_final(c, r.json()["id"])
    assert rec["state"] == "completed"
    results = c.get(f"/v1/runs/{rec['id']}/results").json()
    want = json.loads((demo_run / "results.json").read_text())["compensation"]["matrix"]
    assert results["compensation_applied"] == {"run": demo_run.name, "matrix": want}

    for bad in ("nope", 7):
        r = c.post("/v1/runs", json={**campaign, "compensation": bad})
        assert r.status_code == 422 and r.json()["field"] == "compensation", r.text
    # other unknown keys stay errors
    r = c.post("/v1/runs", json={**campaign, "compensations": demo_run.name})
    assert r.status_code == 422, r.text
