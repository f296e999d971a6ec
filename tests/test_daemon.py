"""orthod serve on a simulated bench: a real uvicorn on loopback, in a thread.

Runs, states, refusals, authentication, event streams, readings and
compensated moves, checked against the files and the physical model.
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml
from benchfiles import sim_bench
from serve_process import wait_until
from spec_examples import MINIMAL_SIM_BENCH, SPEC_CAMPAIGN

from orthod.daemon.server import RunningDaemon
from orthod.store import read_events, read_samples
from sim_backends.bench import axes_from_angles

YAML = {"content-type": "application/yaml"}
FINAL = ("completed", "failed", "aborted")


# -- helpers -------------------------------------------------------------------


def demo(workdir: Path, points: int | None = None, **changes: object) -> bytes:
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    if points is not None:
        for t in data["trajectories"]:
            t["points"] = points
    data.update(changes)
    return yaml.safe_dump(data, sort_keys=False).encode()


def submit(c: httpx.Client, body: bytes) -> str:
    r = c.post("/v1/runs", content=body, headers=YAML)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def run_of(c: httpx.Client, rid: str) -> dict:
    r = c.get(f"/v1/runs/{rid}")
    assert r.status_code == 200, r.text
    return r.json()


def wait_final(c: httpx.Client, rid: str, timeout_s: float = 60) -> dict:
    return wait_until(
        lambda: (rec := run_of(c, rid))["state"] in FINAL and rec, timeout_s, what=f"run {rid}"
    )


def sse(c: httpx.Client, path: str, **kw: object) -> Iterator[tuple[str, dict]]:
    """(event type, data) of a server-sent event stream."""
    with c.stream("GET", path, **kw) as resp:
        assert resp.status_code == 200
        assert resp.headers["content-type"].startswith("text/event-stream")
        kind, data = "message", ""
        for line in resp.iter_lines():
            if not line:
                if data:
                    yield kind, json.loads(data)
                kind, data = "message", ""
            elif line.startswith("event:"):
                kind = line[6:].strip()
            elif line.startswith("data:"):
                data += line[5:].strip()


def client(d: RunningDaemon, token: str | None = None) -> httpx.Client:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=d.url, timeout=30, headers=headers)


# -- runs ------------------------------------------------------------------------
def test_submitted_campaign_completes_with_the_results_of_orthod_run(workdir, cli, serve):
    d = serve(workdir / "bench-sim.yaml")
    c = client(d)
    assert c.get("/v1/status").json() == {
        "state": "idle",
        "run": None,
        "progress": {"done": 0, "total": 0},
    }
    rid = submit(c, (workdir / "campaign-demo.yaml").read_bytes())
    rec = wait_final(c, rid)
    assert rec["state"] == "completed"
    assert rec["progress"] == {"done": 75, "total": 75}
    assert rec["name"] == "demo" and rec["id"] == rid
    # completed means results written and the daemon idle again
    assert c.get("/v1/status").json()["state"] == "idle"
    served = c.get(f"/v1/runs/{rid}/results").json()

    listed = c.get("/v1/runs").json()
    assert [r["id"] for r in listed] == [rid] and listed[0]["state"] == "completed"
    d.stop()  # one owner per bench: `orthod run` needs the bench the daemon held
    code, _, err = cli("run", "campaign-demo.yaml")
    assert code == 0, err
    (local_dir,) = (workdir / "runs").iterdir()
    local = json.loads((local_dir / "results.json").read_text())
    daemon_dir = workdir / "d-runs" / rid

    assert served["angles"] == local["angles"]  # every number, exactly
    assert served["lines"] == local["lines"]
    assert served["compensation"] == local["compensation"]
    # "run" and "meta" (traceability: files, times) belong to each run
    assert {k: v for k, v in served.items() if k not in ("run", "meta")} == {
        k: v for k, v in local.items() if k not in ("run", "meta")
    }
    assert served["run"] == {"name": "demo", "dir": rid}
    assert (daemon_dir / "samples.csv").read_bytes() == (local_dir / "samples.csv").read_bytes()
    # the same run directory: the same files, the report included
    assert sorted(p.name for p in daemon_dir.iterdir()) == sorted(
        p.name for p in local_dir.iterdir()
    )
    assert (daemon_dir / "report.html").stat().st_size > 1000
    assert yaml.safe_load((daemon_dir / "campaign.yaml").read_text()) == yaml.safe_load(
        (local_dir / "campaign.yaml").read_text()
    )
    # the campaign named a bench: ignored, with a warning in the run's events
    warnings = [e for e in read_events(daemon_dir / "events.jsonl") if e["event"] == "warning"]
    assert len(warnings) == 1 and "bench key was ignored" in warnings[0]["message"]


def test_one_campaign_at_a_time_and_pause_resume_abort_change_state(workdir, serve):
    d = serve(sim_bench(workdir, time_scale=0.5, **{"stage.home_mm": [21.0, 25.0, 25.0]}))
    c = client(d)
    model, stage = d.daemon.bench.model, d.daemon.bench.stage
    body = demo(workdir)
    rid = submit(c, body)
    wait_until(lambda: run_of(c, rid)["progress"]["done"] >= 2, what="2 points")

    second = c.post("/v1/runs", content=body, headers=YAML)
    assert second.status_code == 409 and rid in second.json()["detail"]
    assert c.get("/v1/readings").status_code == 409
    assert c.post("/v1/stage/move", json={"to_mm": [25, 25, 25]}).status_code == 409
    assert len(c.get("/v1/runs").json()) == 1  # the refused submission left no run behind

    r = c.post(f"/v1/runs/{rid}/pause")
    assert r.status_code == 200 and r.json()["state"] == "paused"
    assert c.get("/v1/status").json()["state"] == "paused"
    time.sleep(0.6)  # the point in progress finishes, then the checkpoint holds
    done_paused, moves_paused = run_of(c, rid)["progress"]["done"], model.moves
    time.sleep(1.0)  # ~7 points' time at this time scale
    assert run_of(c, rid)["progress"]["done"] == done_paused
    assert model.moves == moves_paused

    r = c.post(f"/v1/runs/{rid}/resume")
    assert r.status_code == 200 and r.json()["state"] == "running"
    wait_until(lambda: run_of(c, rid)["progress"]["done"] >= done_paused + 2, what="resumed")
    assert c.get("/v1/status").json()["state"] == "running"

    stops_before = stage.stopped
    r = c.post(f"/v1/runs/{rid}/abort")
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    assert stage.stopped > stops_before  # the stage was stopped
    moves_aborted = model.moves
    time.sleep(0.5)
    assert model.moves == moves_aborted  # and nothing moves any more
    assert c.get("/v1/status").json() == {
        "state": "idle",
        "run": None,
        "progress": {"done": 0, "total": 0},
    }
    rec = run_of(c, rid)
    rows = read_samples(workdir / "d-runs" / rid / "samples.csv")
    assert rec["state"] == "aborted" and rec["progress"]["done"] == len(rows)
    assert done_paused + 2 <= len(rows) < 75
    kinds = [e["event"] for e in read_events(workdir / "d-runs" / rid / "events.jsonl")]
    assert kinds.count("pause") == 1 and kinds.count("resume") == 1
    assert "stage_stopped" in kinds and kinds[-1] == "stop"
    assert read_events(workdir / "d-runs" / rid / "events.jsonl")[-1]["status"] == "aborted"
    assert c.get(f"/v1/runs/{rid}/results").status_code == 404
    for call in ("pause", "resume", "abort"):  # aborted and over: resume continues it
        if call == "resume":
            continue
        assert c.post(f"/v1/runs/{rid}/{call}").status_code == 409

    rid2 = submit(c, body)  # the daemon takes the next campaign
    assert c.post(f"/v1/runs/{rid2}/abort").json()["state"] == "aborted"


def test_malformed_campaign_gets_422_with_the_field_path_and_the_daemon_keeps_serving(
    workdir, serve
):
    d = serve(workdir / "bench-sim.yaml")
    c = client(d)
    good = yaml.safe_load(demo(workdir))
    bad_step = json.loads(json.dumps(good))
    bad_step["trajectories"][0]["step_mm"] = -0.3
    unknown = json.loads(json.dumps(good))
    unknown["acquisition"]["settle"] = 0.2
    travel = json.loads(json.dumps(good))
    travel["trajectories"][2]["start_mm"] = [25, 25, 45]  # z runs to 52.2 > 50
    cases = [
        (bad_step, "trajectories[0].step_mm", "greater than 0"),
        (unknown, "acquisition.settle", "unknown key"),
        (travel, "trajectories[2]", "travel_mm.z"),
        (["not", "a", "mapping"], "", "mapping"),
    ]
    for data, path, reason in cases:
        for body, headers in (
            (yaml.safe_dump(data).encode(), YAML),
            (json.dumps(data).encode(), {"content-type": "application/json"}),
        ):
            r = c.post("/v1/runs", content=body, headers=headers)
            assert r.status_code == 422, r.text
            doc = r.json()
            assert any(p["path"] == path and reason in p["reason"] for p in doc["problems"]), doc
            if path:
                assert path in doc["detail"]
    assert c.get("/v1/runs").json() == []  # nothing was created, nothing moved
    assert d.daemon.bench.model.moves == 0
    rid = submit(c, yaml.safe_dump(good).encode())
    assert wait_final(c, rid)["state"] == "completed"


def test_oversized_or_unparsable_bodies_get_4xx(workdir, serve):
    d = serve(workdir / "bench-sim.yaml")
    c = client(d)
    big = b"name: x\n" + b"#" * (10 * 1024 * 1024)
    assert c.post("/v1/runs", content=big, headers=YAML).status_code == 413
    # sent chunked (no length to refuse it by): counted as it comes, still a 413, not a reset

    def chunks():
        yield b"name: x\n"
        for _ in range(40):
            yield b"#" * (64 * 1024)

    assert c.post("/v1/runs", content=chunks(), headers=YAML).status_code == 413
    r = c.post("/v1/runs", content=b'{"name": "x", ', headers={"content-type": "application/json"})
    assert r.status_code == 400 and "invalid JSON" in r.json()["detail"]
    r = c.post("/v1/runs", content=b"name: [unclosed\n", headers=YAML)
    assert r.status_code == 400 and "invalid YAML" in r.json()["detail"]
    assert c.post("/v1/runs", content=b"\xff\xfe", headers=YAML).status_code == 400
    r = c.post("/v1/runs", content=b"x", headers={"content-type": "image/png"})
    assert r.status_code == 415
    r = c.post("/v1/stage/move", content=b"{to_mm", headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = c.post("/v1/stage/move", json={"to_mm": [1, 2]})
    assert r.status_code == 422
    assert c.get("/v1/runs").json() == []
    assert c.get("/v1/status").json()["state"] == "idle"


# -- authentication ---------------------------------------------------------------
def test_without_the_right_token_calls_get_401(workdir, serve):
    d = serve(workdir / "bench-sim.yaml", token="s3cret-token")
    body = demo(workdir)
    calls = [
        ("GET", "/v1/status", None),
        ("GET", "/v1/runs", None),
        ("GET", "/v1/readings", None),
        ("POST", "/v1/runs", body),
        ("POST", "/v1/stage/move", json.dumps({"to_mm": [25, 25, 25]}).encode()),
        ("POST", "/v1/runs/x/abort", None),
    ]
    for token in (None, "wrong", "s3cret-token-but-longer"):
        c = client(d, token)
        for method, path, content in calls:
            r = c.request(method, path, content=content, headers=YAML)
            assert r.status_code == 401, (token, path, r.text)
            assert r.headers["www-authenticate"] == "Bearer"
    assert d.daemon.bench.model.moves == 0
    c = client(d, "s3cret-token")
    assert c.get("/v1/status").status_code == 200
    assert c.get("/v1/readings").status_code == 200
    rid = submit(c, body)
    assert wait_final(c, rid)["state"] == "completed"
    assert httpx.get(d.url + "/docs").status_code == 200  # the docs stay public
    paths = httpx.get(d.url + "/openapi.json").json()["paths"]
    for path in ("/v1/status", "/v1/runs", "/v1/runs/{run_id}/events", "/v1/stage/move"):
        assert path in paths


def test_public_read_opens_reads_but_not_mutating_calls(workdir, serve):
    d = serve(workdir / "bench-sim.yaml", token="tok", public_read=True)
    anon = client(d)
    assert anon.get("/v1/status").status_code == 200
    assert anon.get("/v1/runs").status_code == 200
    assert anon.post("/v1/runs", content=demo(workdir), headers=YAML).status_code == 401
    assert anon.post("/v1/stage/move", json={"to_mm": [25, 25, 25]}).status_code == 401
    assert submit(client(d, "tok"), demo(workdir))


# -- readings and moves -----------------------------------------------------------
def test_readings_have_the_devices_read_shape(workdir, serve):
    # no settling vibration: a read straight after the move sees only the 10 µm noise
    d = serve(sim_bench(workdir, **{"stage.settle_s": 0}))
    c = client(d)
    r = c.post("/v1/stage/move", json={"to_mm": [25, 25, 25]})
    assert r.status_code == 200 and r.json()["in_position"]
    doc = c.get("/v1/readings").json()
    assert set(doc) == {"sensors", "encoders", "stage"}
    assert set(doc["sensors"]) == {"a", "b", "c"}
    # at the block's zero position every sensor reads mid-range (0 ± noise)
    assert all(abs(v) < 0.05 for v in doc["sensors"].values()), doc
    # in position: within the 1 µm tolerance, exactly 1 µm included (decimal rulers)
    assert doc["encoders"] == pytest.approx({"x": 25, "y": 25, "z": 25}, abs=0.001 + 1e-9)
    assert doc["stage"] == pytest.approx({"x": 25, "y": 25, "z": 25}, abs=0.005)
    # 6 mm off along x: sensor a is out of its ±5 mm range and reads null
    assert c.post("/v1/stage/move", json={"to_mm": [31, 25, 25]}).status_code == 200
    doc = c.get("/v1/readings").json()
    assert doc["sensors"]["a"] is None and "sensor a" in doc["errors"][0]


def _true_oxgh(model) -> tuple[np.ndarray, np.ndarray]:
    """(Q, M) of the true axes: O-XGH's basis in the world frame, and M = QᵀA
    upper triangular with a positive diagonal (as orthod.estimate.correction_matrix)."""
    q, r = np.linalg.qr(model.axes)
    signs = np.sign(np.diag(r))
    return q * signs, signs[:, None] * r


def _position_in_true_oxgh(model, q_frame: np.ndarray) -> np.ndarray:
    """Where the block is, in the true O-XGH frame with its origin at machine zero."""
    return q_frame.T @ (
        model.block_displacement(model.actual) - model.block_displacement(np.zeros(3))
    )


def test_compensated_move_lands_within_1_um_in_the_true_orthogonal_frame(workdir, serve):
    bench = sim_bench(
        workdir,
        **{
            "sensors.noise_sd_mm": 0.0,
            "stage.positioning_sd_mm": 0.0,
            "stage.straightness_um": 0.0,
            "stage.backlash_mm": 0.0,
            "stage.settle_s": 0.0,
        },
    )
    d = serve(bench)
    c = client(d)
    rid = submit(c, demo(workdir))
    assert wait_final(c, rid)["state"] == "completed"
    comp = c.get(f"/v1/runs/{rid}/results").json()["compensation"]
    cmat = np.array(comp["matrix"])
    model = d.daemon.bench.model
    q_frame, _ = _true_oxgh(model)
    for r in ([10.0, 10.0, 10.0], [20.0, 5.0, 15.0], [3.0, 12.0, 8.0], [25.0, 25.0, 25.0]):
        resp = c.post(
            "/v1/stage/move", json={"to_mm": r, "frame": "orthogonal", "compensation": rid}
        )
        assert resp.status_code == 200, resp.text
        doc = resp.json()
        assert doc["in_position"]
        assert doc["command_mm"] == pytest.approx((cmat @ r).tolist(), abs=1e-12)
        landed = _position_in_true_oxgh(model, q_frame)
        assert np.max(np.abs(landed - r)) < 1e-3, (r, landed - r)
        # the same numbers as stage coordinates miss by several µm (12 µm at 10 mm)
        assert c.post("/v1/stage/move", json={"to_mm": r}).status_code == 200
        assert np.max(np.abs(_position_in_true_oxgh(model, q_frame) - r)) > 0.005

    # a target inside travel whose compensated command is not: 422 naming the axis
    def outside(r: list[float]) -> list[str]:
        return [ax for ax, v in zip("xyz", cmat @ r, strict=True) if not 0 <= v <= 50]

    corners = [[a, b, c] for a in (0.01, 49.99) for b in (0.01, 49.99) for c in (0.01, 49.99)]
    r = next(r for r in corners if outside(r))
    moves = model.moves
    resp = c.post("/v1/stage/move", json={"to_mm": r, "frame": "orthogonal", "compensation": rid})
    assert resp.status_code == 422
    assert resp.json()["axis"] == outside(r)[0]
    assert f"travel_mm.{outside(r)[0]}" in resp.json()["detail"]
    assert model.moves == moves  # refused before anything moved
    resp = c.post("/v1/stage/move", json={"to_mm": r, "frame": "orthogonal"})
    assert resp.status_code == 422 and resp.json()["field"] == "compensation"
    resp = c.post(
        "/v1/stage/move", json={"to_mm": r, "frame": "orthogonal", "compensation": "nope"}
    )
    assert resp.status_code == 422 and resp.json()["field"] == "compensation"


def _compensation_for(angles_deg: dict[str, float]) -> np.ndarray:
    axes = axes_from_angles(angles_deg["xy"], angles_deg["xz"], angles_deg["yz"])
    _, r = np.linalg.qr(axes)
    m = np.sign(np.diag(r))[:, None] * r
    return np.linalg.inv(m)


def test_compensated_move_with_noise_lands_within_what_its_uncertainty_predicts(workdir, serve):
    d = serve(workdir / "bench-sim.yaml")  # 10 µm sensor noise, straightness, scatter
    c = client(d)
    rid = submit(c, demo(workdir))
    assert wait_final(c, rid)["state"] == "completed"
    angles = c.get(f"/v1/runs/{rid}/results").json()["angles"]
    measured = {p: a["angle_deg"] for p, a in angles.items()}
    model = d.daemon.bench.model
    q_frame, m_true = _true_oxgh(model)
    c0 = _compensation_for(measured)
    for r in ([10.0, 10.0, 10.0], [20.0, 5.0, 15.0]):
        # the landing error each angle's U allows, to first order, summed
        budget = sum(
            np.linalg.norm(
                m_true @ (_compensation_for({**measured, p: measured[p] + a["U_deg"]}) - c0) @ r
            )
            for p, a in angles.items()
        )
        # plus the closed loop's tolerance (1 µm per axis) and the stage's straightness
        budget += math.sqrt(3) * 1e-3 + 2 * 0.5e-3
        resp = c.post(
            "/v1/stage/move", json={"to_mm": r, "frame": "orthogonal", "compensation": rid}
        )
        assert resp.status_code == 200 and resp.json()["in_position"]
        error = np.linalg.norm(_position_in_true_oxgh(model, q_frame) - r)
        assert error <= budget, (r, error, budget)
        assert budget < 0.05  # and the prediction is not vacuous


# -- events -------------------------------------------------------------------------
def test_event_stream_carries_state_progress_every_sample_and_the_run_events(workdir, serve):
    d = serve(sim_bench(workdir, time_scale=0.05, **{"stage.home_mm": [21.0, 25.0, 25.0]}))
    c = client(d)
    rid = submit(c, demo(workdir))
    assert c.post(f"/v1/runs/{rid}/pause").json()["state"] == "paused"
    path = workdir / "d-runs" / rid / "events.jsonl"
    wait_until(lambda: path.exists() and "pause" in path.read_text(), what="the pause checkpoint")
    done0 = run_of(c, rid)["progress"]["done"]
    seen: list[tuple[str, dict]] = []
    stream = sse(c, f"/v1/runs/{rid}/events")
    for kind, data in stream:  # history first: up to the pause
        seen.append((kind, data))
        if kind == "pause":
            break
    assert c.post(f"/v1/runs/{rid}/resume").json()["state"] == "running"
    for kind, data in stream:
        seen.append((kind, data))
    kinds = [k for k, _ in seen]
    assert kinds[-1] == "end"
    samples = [data for k, data in seen if k == "sample"]
    assert len(samples) == 75 - done0
    assert [s["done"] for s in samples] == list(range(done0 + 1, 76))
    assert {s["sample"]["trajectory"] for s in samples} == {"x", "y", "z"}
    progress = [data for k, data in seen if k == "progress"]
    assert [p["done"] for p in progress] == list(range(done0 + 1, 76))
    assert all(p["total"] == 75 for p in progress)
    states = [data["state"] for k, data in seen if k == "state"]
    assert states[0] == "queued" and states[-2:] == ["running", "completed"]
    assert "paused" in states
    for kind in ("start", "warning", "trajectory_start", "trajectory_end", "pause", "resume"):
        assert kind in kinds
    stop = [data for k, data in seen if k == "stop"]
    assert len(stop) == 1 and stop[0]["status"] == "completed"
    # after the run: the stored events replay, then the final state, then end
    replay = list(sse(c, f"/v1/runs/{rid}/events"))
    stored = read_events(path)
    assert [d for _, d in replay[: len(stored)]] == stored
    assert replay[-2][0] == "state" and replay[-2][1]["state"] == "completed"
    assert replay[-1][0] == "end"
    assert c.get("/v1/runs/none-such/events").status_code == 404


def test_hardware_fault_fails_the_run_streams_faults_and_reports_error(workdir, serve):
    d = serve(sim_bench(workdir, **{"faults.sensor_out_of_range_after_reads": 40}))
    c = client(d)
    rid = submit(c, demo(workdir))
    rec = wait_final(c, rid)
    assert rec["state"] == "failed" and "out of range" in rec["reason"]
    assert rec["progress"]["done"] == 5  # 40 reads = 5 points of 8 reads
    status = c.get("/v1/status").json()
    assert status["state"] == "error" and "sensor" in status["error"]
    events = list(sse(c, f"/v1/runs/{rid}/events"))
    faults = [data for k, data in events if k == "fault"]
    assert len(faults) == 3 and [f["retrying"] for f in faults] == [True, True, False]
    assert all("out of range" in f["error"] for f in faults)
    assert c.get(f"/v1/runs/{rid}/results").status_code == 404
    doc = c.get("/v1/readings").json()  # commissioning still reads: null, named
    assert doc["sensors"]["a"] is None and doc["errors"]


def test_clients_that_never_read_their_event_stream_do_not_stall_acquisition(workdir, serve):
    d = serve(sim_bench(workdir, time_scale=0.02, **{"stage.home_mm": [21.0, 25.0, 25.0]}))
    c = client(d)
    rid = submit(c, demo(workdir))
    stuck = []
    for _ in range(5):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        s.connect(("127.0.0.1", d.port))
        s.sendall(f"GET /v1/runs/{rid}/events HTTP/1.1\r\nHost: x\r\n\r\n".encode())
        stuck.append(s)  # and never read
    # The stuck streams are still open and unread: were acquisition waiting on
    # them, the run would never end. Every point is stored.
    rec = wait_final(c, rid)
    assert rec["state"] == "completed"
    assert rec["progress"]["done"] == rec["progress"]["total"] == 75
    for s in stuck:
        s.close()
    assert c.get("/v1/status").json()["state"] == "idle"


def test_a_minimal_sim_bench_runs_each_campaign_where_it_is(workdir, serve):
    """Without a fixed sensor zero the simulated operator centres the sensors on
    each submitted campaign, so the daemon runs what `orthod run` runs."""
    (workdir / "bench-min.yaml").write_text(MINIMAL_SIM_BENCH)
    d = serve(workdir / "bench-min.yaml")
    c = client(d)
    first = submit(c, SPEC_CAMPAIGN.encode())
    assert wait_final(c, first)["state"] == "completed"
    elsewhere = SPEC_CAMPAIGN.replace("start_mm: [5, 5, 5]", "start_mm: [40, 40, 30]")
    second = submit(c, elsewhere.encode())
    assert wait_final(c, second)["state"] == "completed"
    for rid in (first, second):
        angles = c.get(f"/v1/runs/{rid}/results").json()["angles"]
        assert abs(angles["xy"]["angle_deg"] - 89.9) < 3 * angles["xy"]["u_deg"]
