"""orthod serve as a process: refusing to start, SIGTERM, dying, restarting, resuming."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml
from serve_process import ServeProcess, free_port, wait_until

from orthod.daemon.server import RunningDaemon, ServeOptions, check_bind, is_loopback
from orthod.errors import UserInputError
from orthod.store import read_events, read_samples

YAML = {"content-type": "application/yaml"}
SERVE = [sys.executable, "-m", "orthod.cli.main", "serve"]


def _bench(workdir: Path, time_scale: float) -> Path:
    data = yaml.safe_load((workdir / "bench-sim.yaml").read_text())
    data["sim"]["time_scale"] = time_scale
    data["sim"]["stage"]["home_mm"] = [21.0, 25.0, 25.0]  # no long first move in real time
    path = workdir / "bench-rt.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _campaign(workdir: Path, points: int = 25) -> bytes:
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    data.pop("bench")
    for t in data["trajectories"]:
        t["points"] = points
    return yaml.safe_dump(data, sort_keys=False).encode()


def _env_without_token() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "ORTHOD_TOKEN"}


def test_loopback_is_told_from_other_addresses():
    assert is_loopback("127.0.0.1") and is_loopback("127.1.2.3") and is_loopback("::1")
    assert is_loopback("localhost")
    for host in ("0.0.0.0", "::", "", "192.0.2.10", "10.0.0.1"):
        assert not is_loopback(host)
    check_bind("127.0.0.1", None)
    check_bind("0.0.0.0", "a-token")
    with pytest.raises(UserInputError, match="needs a token"):
        check_bind("0.0.0.0", None)


@pytest.mark.parametrize("host", ["0.0.0.0", "::"])
def test_non_loopback_bind_without_token_refuses_to_start(workdir, host):
    port = free_port()
    proc = subprocess.run(
        [*SERVE, "bench-sim.yaml", "--host", host, "--port", str(port)],
        cwd=workdir,
        env=_env_without_token(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert f"--host {host}" in proc.stderr and "needs a token" in proc.stderr
    with pytest.raises(httpx.ConnectError):
        httpx.get(f"http://127.0.0.1:{port}/v1/status", timeout=2)
    # an empty token file is no token either
    (workdir / "x.tok").write_text("\n")
    proc = subprocess.run(
        [*SERVE, "bench-sim.yaml", "--host", host, "--port", str(port), "--token-file", "x.tok"],
        cwd=workdir,
        env=_env_without_token(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "empty" in proc.stderr


def test_sigterm_aborts_the_active_run_keeps_its_data_and_exits_0(workdir):
    bench = _bench(workdir, time_scale=0.5)
    runs = workdir / "d-runs"
    daemon = ServeProcess(bench, runs, cwd=workdir).wait_ready()
    try:
        code, doc = daemon.client.request(
            "POST", "/v1/runs", body=_campaign(workdir), content_type="application/yaml"
        )
        assert code == 202
        rid = doc["id"]
        wait_until(lambda: daemon.client.get(f"/v1/runs/{rid}")[1]["progress"]["done"] >= 2)
        daemon.proc.send_signal(signal.SIGTERM)
        assert daemon.proc.wait(60) == 0
    finally:
        daemon.kill()
    events = read_events(runs / rid / "events.jsonl")
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "aborted"
    assert "SIGTERM" in events[-1]["reason"]
    assert "stage_stopped" in [e["event"] for e in events]
    rows = read_samples(runs / rid / "samples.csv")
    assert 2 <= len(rows) < 75
    # a new daemon lists it, aborted, with its points
    with RunningDaemon(
        ServeOptions(bench_file=bench, port=0, runs_dir=runs, log_level="warning")
    ) as d:
        (rec,) = httpx.get(d.url + "/v1/runs").json()
        assert rec["id"] == rid and rec["state"] == "aborted"
        assert rec["progress"] == {"done": len(rows), "total": 75}


def test_a_run_active_when_the_daemon_died_is_failed_on_restart_and_resumes(workdir):
    bench = _bench(workdir, time_scale=0.3)
    runs = workdir / "d-runs"
    campaign = _campaign(workdir, points=8)
    daemon = ServeProcess(bench, runs, cwd=workdir).wait_ready()
    try:
        code, doc = daemon.client.request(
            "POST", "/v1/runs", body=campaign, content_type="application/yaml"
        )
        assert code == 202
        rid = doc["id"]
        wait_until(lambda: daemon.client.get(f"/v1/runs/{rid}")[1]["progress"]["done"] >= 3)
    finally:
        daemon.proc.kill()  # SIGKILL: no chance to write anything
        daemon.kill()
    kept = read_samples(runs / rid / "samples.csv")
    assert 3 <= len(kept) < 24
    with RunningDaemon(
        ServeOptions(bench_file=bench, port=0, runs_dir=runs, log_level="warning")
    ) as d:
        c = httpx.Client(base_url=d.url, timeout=30)
        (rec,) = c.get("/v1/runs").json()
        assert rec["id"] == rid and rec["state"] == "failed"
        assert "interrupted" in rec["reason"]
        assert rec["progress"] == {"done": len(kept), "total": 24}
        assert c.get("/v1/status").json()["state"] == "idle"
        r = c.post(f"/v1/runs/{rid}/resume")
        assert r.status_code == 200 and r.json()["state"] in ("queued", "running")
        assert c.post("/v1/runs", content=campaign, headers=YAML).status_code == 409
        rec = wait_until(
            lambda: (
                (x := c.get(f"/v1/runs/{rid}").json())["state"]
                in ("completed", "failed", "aborted")
                and x
            ),
            timeout_s=60,
        )
        assert rec["state"] == "completed" and rec["progress"] == {"done": 24, "total": 24}
        rows = read_samples(runs / rid / "samples.csv")
        assert rows[: len(kept)] == kept  # the points taken before the crash are kept
        assert sorted((s.trajectory, s.index) for s in rows) == sorted(
            (t, i) for t in "xyz" for i in range(8)
        )
        results = c.get(f"/v1/runs/{rid}/results").json()
        assert set(results["angles"]) == {"xy", "xz", "yz"}
        kinds = [e["event"] for e in read_events(runs / rid / "events.jsonl")]
        assert kinds.count("start") == 1 and kinds.count("resume_run") == 1
        assert c.post(f"/v1/runs/{rid}/resume").status_code == 409  # completed stays so


def test_a_token_file_others_can_read_is_warned_about(tmp_path, capsys):
    from orthod.daemon.server import read_token

    token = tmp_path / "token"
    token.write_text("s3cret\n")
    token.chmod(0o600)
    assert read_token(token, env={}) == "s3cret"
    assert "readable by others" not in capsys.readouterr().err
    token.chmod(0o644)
    assert read_token(token, env={}) == "s3cret"
    assert "chmod 600" in capsys.readouterr().err
    assert read_token(None, env={"ORTHOD_TOKEN": " t "}) == "t"
    assert read_token(None, env={}) is None
