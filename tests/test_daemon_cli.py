"""orthod submit / status / abort against a daemon serving on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import yaml
from benchfiles import sim_bench
from serve_process import free_port, wait_until


def _slow_bench(workdir: Path) -> Path:
    return sim_bench(
        workdir, "bench-slow.yaml", time_scale=0.5, **{"stage.home_mm": [21.0, 25.0, 25.0]}
    )


def test_submit_wait_prints_the_run_and_its_summary_and_exits_0(workdir, cli, serve, monkeypatch):
    monkeypatch.delenv("ORTHOD_TOKEN", raising=False)
    d = serve()
    code, out, err = cli("submit", "campaign-demo.yaml", "--server", d.url, "--wait")
    assert code == 0, err
    lines = out.splitlines()
    rid = lines[0]
    assert (workdir / "d-runs" / rid / "results.json").exists()
    assert any(line.startswith("xy") for line in lines)  # the summary table
    results = json.loads((workdir / "d-runs" / rid / "results.json").read_text())
    assert f"{results['angles']['xy']['angle_deg']:.5f}" in out
    assert "75/75 points" in err  # the progress bar
    code, out, _ = cli("status", "--server", d.url, "--json")
    assert code == 0
    assert json.loads(out) == {"state": "idle", "run": None, "progress": {"done": 0, "total": 0}}
    code, out, _ = cli("status", "--server", d.url)
    assert code == 0 and out.strip() == "idle"
    code, _, err = cli("abort", "--server", d.url)
    assert code == 1 and "no run is active" in err
    # without --wait: the id only, at once
    code, out, _ = cli("submit", "campaign-demo.yaml", "--server", d.url)
    assert code == 0 and len(out.split()) == 1


def test_abort_from_the_cli_ends_a_waiting_submit_with_130(workdir, cli, serve):
    d = serve(_slow_bench(workdir))
    waiter = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orthod.cli.main",
            "submit",
            "campaign-demo.yaml",
            "--server",
            d.url,
            "--wait",
        ],
        cwd=workdir,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    c = httpx.Client(base_url=d.url)
    status = wait_until(
        lambda: (s := c.get("/v1/status").json())["progress"]["done"] >= 2 and s, what="2 points"
    )
    code, out, _ = cli("status", "--server", d.url)
    assert code == 0 and out.startswith(f"running  run {status['run']}")
    code, out, err = cli("abort", "--server", d.url)
    assert code == 0, err
    assert out.strip() == f"{status['run']} aborted"
    out, err = waiter.communicate(timeout=60)
    assert waiter.returncode == 130, err
    assert out.strip() == status["run"] and "aborted" in err
    assert c.get(f"/v1/runs/{status['run']}").json()["state"] == "aborted"


def test_client_errors_have_their_exit_codes(workdir, cli, serve, monkeypatch):
    monkeypatch.delenv("ORTHOD_TOKEN", raising=False)
    d = serve(token="tok-123")
    code, _, err = cli("status", "--server", d.url)
    assert code == 2 and "401" in err and "token" in err
    monkeypatch.setenv("ORTHOD_TOKEN", "tok-123")
    code, out, _ = cli("status", "--server", d.url)
    assert code == 0 and out.strip() == "idle"
    monkeypatch.delenv("ORTHOD_TOKEN")
    (workdir / "tok").write_text("tok-123\n")
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    data["trajectories"][1]["points"] = 2
    (workdir / "bad.yaml").write_text(yaml.safe_dump(data))
    code, _, err = cli("submit", "bad.yaml", "--server", d.url, "--token-file", "tok")
    assert code == 2 and "trajectories[1].points" in err
    code, _, err = cli("submit", "missing.yaml", "--server", d.url, "--token-file", "tok")
    assert code == 2 and "missing.yaml" in err
    nobody = f"http://127.0.0.1:{free_port()}"
    code, _, err = cli("status", "--server", nobody)
    assert code == 1 and "no orthod daemon answered" in err
