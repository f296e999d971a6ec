"""Issue 23's hostile inputs whose answer is not one refusal (tests/test_bad_inputs.py
holds those): bounded reads, rows in any order, events that are no events,
compensate with an explicit bench, the daemon's check bound and its event
replay to late subscribers."""

from __future__ import annotations

import asyncio
import json
import os
import random
import shutil
from pathlib import Path

import httpx
import pytest
import yaml
from demo_runs import completed_demo_run
from serve_process import wait_until
from test_daemon import sse

from orthod import safe_read
from orthod.daemon.feed import EventFeed
from orthod.daemon.page import MAX_CHECK_POINTS
from orthod.safe_read import UnreadableFile
from orthod.store import read_events

YAML = {"content-type": "application/yaml"}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One completed demo run (copied by each test that changes it)."""
    return completed_demo_run(tmp_path_factory.mktemp("hostile-run"))


# -- bounded reads -----------------------------------------------------------------
def test_a_file_over_its_kind_cap_is_refused_naming_size_and_limit(tmp_path, monkeypatch):
    path = tmp_path / "results.json"
    path.write_bytes(b"x" * 2048)
    monkeypatch.setitem(safe_read.CAPS, "results", 1024)
    with pytest.raises(UnreadableFile) as exc:
        safe_read.read_bytes(path, "results")
    assert "2048 bytes is larger than the limit of 1024 bytes" in str(exc.value)
    assert str(path) in str(exc.value)


def test_a_file_that_grows_past_the_cap_after_its_stat_is_cut_at_the_cap(tmp_path, monkeypatch):
    # /proc files report size 0 and then give more: the read itself is bounded
    monkeypatch.setitem(safe_read.CAPS, "events", 100)
    real_stat = safe_read.os.stat

    def small_stat(path, *a, **k):
        st = real_stat(path, *a, **k)
        return os.stat_result((st.st_mode, *st[1:6], 0, *st[7:]))

    path = tmp_path / "events.jsonl"
    path.write_bytes(b"y" * 500)
    monkeypatch.setattr(safe_read.os, "stat", small_stat)
    with pytest.raises(UnreadableFile, match="101 bytes is larger than the limit of 100"):
        safe_read.read_bytes(path, "events")


def test_a_fifo_is_refused_at_once_without_a_writer(tmp_path):
    os.mkfifo(tmp_path / "pipe")
    with pytest.raises(UnreadableFile, match="is a FIFO"):
        safe_read.read_text(tmp_path / "pipe", "settings")


# -- samples.csv rows in any order -------------------------------------------------
def test_shuffled_samples_keep_the_pair_names_and_angles(demo_run, tmp_path, cli):
    lines = (demo_run / "samples.csv").read_text().splitlines()
    body = lines[1:]
    random.Random(1).shuffle(body)
    (tmp_path / "shuffled.csv").write_text("\n".join([lines[0], *body]) + "\n")
    code, out, err = cli("analyze", str(demo_run / "samples.csv"), "--json")
    assert code == 0, err
    clean = json.loads(out)
    code, out, err = cli("analyze", str(tmp_path / "shuffled.csv"), "--json")
    assert code == 0, err
    shuffled = json.loads(out)
    assert list(shuffled["angles"]) == ["xy", "xz", "yz"]
    for pair in ("xy", "xz", "yz"):
        assert shuffled["angles"][pair]["angle_deg"] == pytest.approx(
            clean["angles"][pair]["angle_deg"], abs=1e-9
        )


def test_shuffled_rows_in_a_run_directory_follow_the_campaign(demo_run, tmp_path, cli):
    run = tmp_path / "run"
    shutil.copytree(demo_run, run)
    lines = (run / "samples.csv").read_text().splitlines()
    body = lines[1:]
    body.sort(key=lambda row: row.split(",")[0], reverse=True)  # z rows first
    (run / "samples.csv").write_text("\n".join([lines[0], *body]) + "\n")
    code, out, err = cli("analyze", str(run), "--json")
    assert code == 0, err
    assert list(json.loads(out)["angles"]) == ["xy", "xz", "yz"]


# -- events.jsonl lines that are no events -----------------------------------------
def test_lines_of_events_jsonl_that_are_not_objects_are_left_out_and_counted(tmp_path):
    path = tmp_path / "events.jsonl"
    path.write_text('{"event": "start"}\n[1, 2]\n"text"\n{"event": \n{"event": "stop"}\n')
    skipped: list[int] = []
    events = read_events(path, skipped)
    assert [e["event"] for e in events] == ["start", "stop"]
    assert skipped == [2, 3, 4]


def test_report_of_a_run_with_malformed_events_builds_and_says_so(demo_run, tmp_path, cli):
    run = tmp_path / "run"
    shutil.copytree(demo_run, run)
    with open(run / "events.jsonl", "a") as fh:
        fh.write('[1, 2]\n"str"\n{"event": \n')
    code, _, err = cli("report", str(run))
    assert code == 0, err
    html = (run / "report.html").read_text()
    assert "3 line(s) that are not events ignored" in html


# -- compensate keeps its travel check ---------------------------------------------
def test_compensate_without_campaign_checks_the_given_bench(demo_run, tmp_path, cli, workdir):
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(demo_run / "results.json", bare / "results.json")
    prog = tmp_path / "p.gcode"
    prog.write_text("G21 G90\nG0 X10 Y10 Z10\nG1 X11 F100\n")
    code, out, err = cli("compensate", str(bare), str(prog), "--bench", "bench-sim.yaml")
    assert code == 0, err
    assert "G1 X" in out
    prog.write_text("G21 G90\nG0 X10 Y10 Z10\nG1 X60 F100\n")  # the bench travels 0-50 mm
    code, out, err = cli("compensate", str(bare), str(prog), "--bench", "bench-sim.yaml")
    assert code == 2 and f"{prog}:3" in err, err


# -- the daemon --------------------------------------------------------------------
def _small_campaign(workdir: Path, points: int = 5) -> bytes:
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    data.pop("bench")
    for t in data["trajectories"]:
        t["points"] = points
    return yaml.safe_dump(data, sort_keys=False).encode()


def _big_campaign(points: int) -> bytes:
    n = 4
    return yaml.safe_dump(
        {
            "name": "big",
            "trajectories": [
                {
                    "name": f"t{i}",
                    "direction": "x",
                    "start_mm": [21.4, 25, 25],
                    "step_mm": 0.0001,
                    "points": points // n,
                }
                for i in range(n)
            ],
        }
    ).encode()


def test_check_is_capped_and_refused_during_a_run(serve, workdir):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    r = c.post("/v1/check", content=_big_campaign(MAX_CHECK_POINTS + 4), headers=YAML)
    assert r.status_code == 422
    assert f"at most {MAX_CHECK_POINTS}" in r.json()["detail"]
    small = _small_campaign(workdir)
    assert c.post("/v1/check", content=small, headers=YAML).json()["ok"] is True
    rid = c.post("/v1/runs", content=small, headers=YAML).json()["id"]
    c.post(f"/v1/runs/{rid}/pause")
    r = c.post("/v1/check", content=small, headers=YAML)
    assert r.status_code == 409, r.text
    assert "while no run is active" in r.json()["detail"]
    c.post(f"/v1/runs/{rid}/abort")
    wait_until(lambda: c.get("/v1/status").json()["state"] == "idle", what="idle")
    assert c.post("/v1/check", content=small, headers=YAML).status_code == 200


def test_a_late_subscriber_gets_every_sample_so_far_and_the_newest_progress():
    feed = EventFeed()
    feed.publish("start", {"event": "start"})
    for i in range(1, 76):
        feed.publish("sample", {"done": i})
        feed.publish("progress", {"done": i, "total": 75})

    async def subscribe() -> list[tuple[str, dict]]:
        _, history, _ = feed.subscribe(asyncio.get_running_loop())
        return [(item.kind, item.data) for item in history]

    history = asyncio.run(subscribe())
    samples = [d["done"] for kind, d in history if kind == "sample"]
    assert samples == list(range(1, 76))
    assert [d for kind, d in history if kind == "progress"] == [{"done": 75, "total": 75}]
    assert history[0][0] == "start"


def test_the_events_of_a_finished_run_replay_every_sample(serve, workdir):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    rid = c.post("/v1/runs", content=_small_campaign(workdir), headers=YAML).json()["id"]
    wait_until(lambda: c.get(f"/v1/runs/{rid}").json()["state"] == "completed", what="done")
    stream = list(sse(c, f"/v1/runs/{rid}/events"))
    samples = [data for kind, data in stream if kind == "sample"]
    assert [s["done"] for s in samples] == list(range(1, 16))
    assert {(s["sample"]["trajectory"], s["sample"]["index"]) for s in samples} == {
        (t, i) for t in "xyz" for i in range(5)
    }
    assert stream[-2][0] == "state" and stream[-1][0] == "end"
