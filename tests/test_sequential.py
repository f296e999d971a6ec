"""Campaigns that stop when decided (SPEC §11): the rule, the rounds, the looks, resume."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
import yaml
from benchfiles import demo_campaign, sim_bench

from orthod.campaign.check import check_campaign
from orthod.campaign.plan import build_plan
from orthod.campaign.rounds import in_rounds, points_per_round
from orthod.campaign.runner import execute
from orthod.campaign.sequencer import Progress, RunControl
from orthod.config import load_campaign
from orthod.errors import ConfigError
from orthod.estimate.decisions import (
    fixed_wrong_probability,
    information_fractions,
    sequential_boundaries,
    wrong_crossing_probability,
)
from orthod.estimate.results import Results
from orthod.store import read_events, read_samples


@pytest.mark.parametrize("looks", [2, 3, 4, 5, 6])
def test_the_boundary_errs_no_more_than_the_fixed_design_from_the_threshold_to_u_half(
    looks: int,
) -> None:
    ts = information_fractions([1] * looks)
    ks = sequential_boundaries(ts)
    assert len(ks) == looks
    assert all(a > b for a, b in itertools.pairwise(ks))  # widest at the first look
    assert 2.0 < ks[-1] < 2.3  # the last look costs a little width, not much
    for theta in (0.0, 0.25, 0.5, 0.75, 1.0):
        seq = wrong_crossing_probability(ks, ts, theta)
        assert seq <= fixed_wrong_probability(2.0, theta) * (1 + 1e-3), (theta, seq)
    # at the threshold itself (the worst case) clearly below the fixed design's 2.28 %
    assert wrong_crossing_probability(ks, ts, 0.0) < 0.0200


def test_one_look_is_the_fixed_design() -> None:
    # one look at the end: the fixed rule's probability Φ(−2 − θ)
    assert wrong_crossing_probability([2.0], [1.0], 1.0) == pytest.approx(0.0013499, rel=1e-4)
    assert sequential_boundaries([1.0]) == (2.0,)


def _campaign(workdir: Path, name: str, **acq: object) -> Path:
    path = demo_campaign(workdir, workdir / "bench-sim.yaml", name, points=20)
    data = yaml.safe_load(path.read_text())
    data["acquisition"].update({"samples_per_point": 2, **acq})
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_looks_need_until_decided_and_enough_points_per_round(workdir: Path) -> None:
    with pytest.raises(ConfigError, match=r"acquisition.*looks: only with until: decided"):
        load_campaign(_campaign(workdir, "a", looks=3))
    with pytest.raises(ConfigError, match=r"acquisition.looks"):
        load_campaign(_campaign(workdir, "b", until="decided", looks=1))
    with pytest.raises(ConfigError, match=r"trajectories\[0\] \('x'\) has 20 points.*5 rounds"):
        load_campaign(_campaign(workdir, "c", until="decided", looks=5))
    with pytest.raises(ConfigError, match=r"acquisition.until"):
        load_campaign(_campaign(workdir, "d", until="soon"))


def test_each_round_spans_every_trajectory_and_the_rounds_hold_each_point_once(
    workdir: Path,
) -> None:
    loaded = load_campaign(_campaign(workdir, "r", until="decided", looks=3, passes=2))
    plan = build_plan(loaded.campaign)
    rounds = in_rounds(plan, 3, loaded.campaign.acquisition.approach_mm)
    keys = [p.key for r in rounds for t in r for p in t.points + t.returns]
    assert sorted(keys) == sorted(p.key for t in plan.trajectories for p in t.points + t.returns)
    assert points_per_round(rounds) == [42, 42, 36]  # 7, 7, 6 of each line's 20, out and back
    for j, r in enumerate(rounds):
        assert [t.name for t in r] == ["x", "y", "z"]
        for t in r:
            idx = [p.index for p in t.points]
            assert idx[0] == j and idx[-1] >= 20 - 3  # from the start to the end of the line
            assert [p.index for p in t.returns] == idx[::-1]  # and back
            assert {p.pass_ for p in t.returns} == {1}
    # the planned maximum counts every round's traversals
    timed = check_campaign(loaded.campaign, loaded.bench).duration_s
    plain = yaml.safe_load(_campaign(workdir, "p", passes=2).read_text())
    assert (
        timed > check_campaign(load_campaign(workdir / "p.yaml").campaign, loaded.bench).duration_s
    )
    assert plain["acquisition"]["passes"] == 2


FAR = {"xy": 89.85, "xz": 90.0, "yz": 90.16}  # 0.10°, 0.05° and 0.11° from T = 0.05°
FAR_VERDICTS = {"xy": "non-orthogonal", "xz": "orthogonal", "yz": "non-orthogonal"}


def _far_bench(workdir: Path, seed: int) -> None:
    sim_bench(
        workdir,
        "bench-sim.yaml",
        seed=seed,
        **{"stage.angles_deg": FAR, "sensors.noise_sd_mm": 0.0005},
    )


def test_a_stage_far_from_the_threshold_is_decided_in_well_under_the_planned_time(
    workdir: Path,
) -> None:
    early = 0
    for seed in range(5):
        _far_bench(workdir, 100 + seed)
        loaded = load_campaign(_campaign(workdir, f"far{seed}", until="decided", looks=4))
        planned = check_campaign(loaded.campaign, loaded.bench).duration_s
        out = execute(loaded)
        assert out.status == "completed"
        res = json.loads((out.run_dir / "results.json").read_text())
        assert {p: a["verdict"] for p, a in res["angles"].items()} == FAR_VERDICTS
        ended = max(s.time_s for s in read_samples(out.run_dir / "samples.csv"))
        dec = res["decision"]
        assert dec["until"] == "decided" and dec["looks_planned"] == 4
        assert "Wang-Tsiatis" in dec["rule"]
        if dec["stopped"] == "decided":
            assert dec["looks_used"] < 4
        if ended <= 0.6 * planned:
            early += 1
            assert dec["stopped"] == "decided" and dec["looks_used"] <= 2
    assert early >= 4


def _looks(run: Path) -> list[dict]:
    return [e for e in read_events(run / "events.jsonl") if e["event"] == "look"]


def test_look_events_give_each_pairs_angle_u_and_verdict_at_each_round(workdir: Path) -> None:
    _far_bench(workdir, 7)
    out = execute(load_campaign(_campaign(workdir, "looks", until="decided", looks=4)))
    res = json.loads((out.run_dir / "results.json").read_text())
    looks = _looks(out.run_dir)
    assert [e["look"] for e in looks] == list(range(1, res["decision"]["looks_used"] + 1))
    assert [e["points"] for e in looks] == [15, 30, 45, 60][: len(looks)]
    ks = [e["k_look"] for e in looks]
    assert ks == sorted(ks, reverse=True) and ks[0] > 2.5
    for e in looks:
        assert e["of"] == 4
        for pair, p in e["pairs"].items():
            assert p["U_look_deg"] == pytest.approx(p["k_look"] * p["u_deg"])
            assert p["U_deg"] == pytest.approx(2 * p["u_deg"])
            assert p["verdict"] in {"orthogonal", "non-orthogonal", "undecided"}
            assert abs(p["angle_deg"] - 90 - p["deviation_deg"]) < 1e-12, pair
    assert looks[-1]["all_final"] is True
    for pair, a in res["angles"].items():
        decided = next(e for e in looks if e["pairs"][pair]["final"])
        assert a["decision"]["look"] == decided["look"]
        assert a["verdict"] == decided["pairs"][pair]["verdict"]


def _stop_after(n: int, control: RunControl):
    def progress(p: Progress) -> None:
        if p.done == n:
            control.abort("interrupted by the test")

    return progress


@pytest.mark.parametrize(("stop_at", "what"), [(15, "between rounds"), (22, "mid-round")])
def test_resume_continues_the_rounds_without_losing_or_repeating_a_row(
    workdir: Path, stop_at: int, what: str
) -> None:
    # a stage near the threshold on one pair: every look is needed
    sim_bench(
        workdir,
        "bench-sim.yaml",
        seed=3,
        **{
            "stage.angles_deg": {"xy": 89.85, "xz": 90.05, "yz": 90.16},
            "sensors.noise_sd_mm": 0.0005,
        },
    )
    path = _campaign(workdir, "resume", until="decided", looks=4)
    control = RunControl()
    first = execute(load_campaign(path), control=control, progress=_stop_after(stop_at, control))
    assert first.status == "interrupted", what
    assert len(read_samples(first.run_dir / "samples.csv")) == stop_at
    logged = [e["look"] for e in _looks(first.run_dir)]
    assert logged == [1]  # round 1 was complete both times; round 2 not
    out = execute(load_campaign(path), resume_dir=first.run_dir)
    assert out.status == "completed"
    rows = read_samples(out.run_dir / "samples.csv")
    keys = [r.key for r in rows]
    assert len(keys) == len(set(keys)), "a row repeated"
    res = json.loads((out.run_dir / "results.json").read_text())
    used = res["decision"]["looks_used"]
    assert len(rows) == 15 * used, "a row lost"
    looks = _looks(out.run_dir)
    assert [e["look"] for e in looks] == list(range(1, used + 1))  # each look once
    assert [e["points"] for e in looks] == [15 * j for j in range(1, used + 1)]
    times = [r.time_s for r in rows]
    assert times == sorted(times)
    assert res["angles"]["xz"]["verdict"] in {"orthogonal", "undecided", "non-orthogonal"}
    assert res["decision"]["looks_planned"] == 4


def _doc(verdicts: dict[str, tuple[float, float, str]]) -> Results:
    angles = {
        p: {
            "angle_deg": 90 + dev,
            "deviation_deg": dev,
            "deviation_urad": 0.0,
            "deviation_arcsec": 0.0,
            "u_deg": big_u / 2,
            "U_deg": big_u,
            "k": 2,
            "verdict": v,
        }
        for p, (dev, big_u, v) in verdicts.items()
    }
    return Results.model_validate(
        {"angles": angles, "threshold_deg": 0.05, "orthogonal": False, "lines": {}}
    )


def test_the_summary_states_the_tur_and_the_campaign_that_would_decide_an_undecided_pair() -> None:
    from orthod.cli.main import format_summary

    doc = _doc(
        {
            "xy": (-0.137, 0.054, "non-orthogonal"),
            "xz": (0.0361, 0.0587, "undecided"),
            "yz": (0.0, 0.0125, "orthogonal"),
        }
    )
    text = format_summary(doc, run_dir=Path("runs/r1"), bench_file=Path("bench-sim.yaml"))
    assert "TUR = T/U: xy 0.9, xz 0.9, yz 4.0" in text
    advice = [line for line in text.splitlines() if line.startswith("xz: undecided")]
    assert len(advice) == 1
    # |T − |dev|| = 0.0139°: U must fall below it; T/0.0139 = 3.6 < 4, so the planner's default
    assert "U < 0.0139°" in advice[0] and "U ≥ T" in advice[0]
    assert advice[0].endswith("orthod plan bench-sim.yaml --from runs/r1")
    assert not any(
        line.startswith(("xy: undecided", "yz: undecided")) for line in text.splitlines()
    )
    # nearer the threshold the planner is asked for the TUR that separates it
    near = format_summary(_doc({"xy": (0.046, 0.02, "undecided")}), run_dir=Path("r"))
    assert "(TUR ≥ 12.5)" in near and "orthod plan BENCH.yaml --from r --tur 12.5" in near


def test_the_report_shows_the_looks_and_the_tur(workdir: Path) -> None:
    from orthod import report

    _far_bench(workdir, 11)
    out = execute(load_campaign(_campaign(workdir, "rep", until="decided", looks=4)))
    res = json.loads((out.run_dir / "results.json").read_text())
    report.build_report(out.run_dir)
    page = (out.run_dir / "report.html").read_text()
    assert "<h2>Looks</h2>" in page and '<p id="tur">TUR = T/U: xy ' in page
    looks_table = page.split('<table class="looks">', 1)[1].split("</table>", 1)[0]
    assert looks_table.count("<tr>") == 1 + res["decision"]["looks_used"]  # head + one per look
    assert "until decided: " in page and "Wang-Tsiatis" in page


def test_the_daemon_says_a_decided_run_may_end_early_and_counts_the_planned_maximum(
    tmp_path: Path,
) -> None:
    from orthod.daemon.app import RunOut
    from orthod.daemon.runs import RunRecord

    def rec(early: bool) -> dict:
        r = RunRecord("r", "n", "2026-12-18T00:00:00.000Z", tmp_path, "running", 5, 60, "", early)
        return RunOut.model_validate(r.to_json()).model_dump(mode="json")["progress"]

    assert rec(True) == {"done": 5, "total": 60, "may_end_early": True}
    assert rec(False) == {"done": 5, "total": 60}  # the SPEC §8 shape, unchanged
    app_js = (Path(__file__).resolve().parents[1] / "orthod/daemon/static/app.js").read_text()
    assert "the run may end early" in app_js and "may_end_early" in app_js


def test_check_gives_the_planned_maximum_of_a_decided_campaign(workdir: Path, cli) -> None:
    path = _campaign(workdir, "chk", until="decided", looks=4)
    code, out, _ = cli("check", str(path))
    assert code == 0
    assert "until decided: 4 rounds, each over every trajectory; at most 60 points" in out


def test_a_run_left_undecided_by_its_u_carries_the_planners_answer_from_it(workdir: Path) -> None:
    from orthod.cli.main import format_summary

    out = execute(load_campaign(_campaign(workdir, "pilot")))  # the demo's noise: U ≈ T
    res = json.loads((out.run_dir / "results.json").read_text())
    undecided = [p for p, a in res["angles"].items() if a["verdict"] == "undecided"]
    assert undecided, "the demo's U leaves pairs undecided"
    ans = res["to_decide"]
    assert ans["pairs"] == undecided
    assert "error" not in ans, ans
    assert ans["reachable"] is True and ans["duration_s"] > 0
    for pair in undecided:
        assert ans["U_deg"][pair] <= res["threshold_deg"] / ans["tur"] * 1.0001
    from orthod.estimate.results import parse_results

    text = format_summary(
        parse_results(res), run_dir=out.run_dir, bench_file=Path("bench-sim.yaml")
    )
    line = next(t for t in text.splitlines() if t.startswith("the planner's answer"))
    assert f"orthod plan bench-sim.yaml --from {out.run_dir}" in line
    if len(undecided) < 3:
        assert f"--pairs {','.join(undecided)}" in line
