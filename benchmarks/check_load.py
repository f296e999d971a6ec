"""Looping ``POST /v1/check`` clients against an active run (issue 23, point 6).

Starts ``orthod serve`` (a subprocess) on the simulated demo bench in real
time (``sim.time_scale: 1``), runs the same campaign on fresh daemons three
times — alone, alone again (the run-to-run noise), and while ``--clients``
clients each post the largest campaign a campaign file may hold (32
trajectories × 3125 points, ~3 kB of YAML: 7 s of planning CPU before the
bound) to ``/v1/check`` in a loop, each sending its next request as soon
as the previous one is answered — and prints each run's wall time (submit
to completed), the ratio loaded / alone, and what the check clients were
answered (the daemon refuses a check with 409 while a run is active, and
with 422 above ``MAX_CHECK_POINTS`` planned points). Loopback only.

    python benchmarks/check_load.py [--clients 8] [--points 8]

The bound of the issue: the ratio is at most 1.2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from daemon import demo_configs  # noqa: E402
from serve_process import ServeProcess  # noqa: E402


def big_check_body() -> bytes:
    """The largest campaign a campaign file may hold: 32 lines of 3125 points."""
    campaign = {
        "name": "big",
        "trajectories": [
            {
                "name": f"t{i}",
                "direction": "xyz"[i % 3],
                "start_mm": [21.4, 21.4, 21.4],
                "step_mm": 0.001,
                "points": 3125,
            }
            for i in range(32)
        ],
        "acquisition": {"settle_s": 0.2, "samples_per_point": 8},
    }
    return yaml.safe_dump(campaign, sort_keys=False).encode()


async def _looping_client(port: int, body: bytes, stop: threading.Event, codes: Counter) -> None:
    """One client: POST /v1/check, read the answer, again, until ``stop``."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    head = (
        f"POST /v1/check HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Content-Type: application/yaml\r\nContent-Length: {len(body)}\r\n\r\n"
    ).encode()
    try:
        while not stop.is_set():
            writer.write(head + body)
            await writer.drain()
            status = await reader.readuntil(b"\r\n\r\n")
            lines = status.decode("latin-1").split("\r\n")
            codes[int(lines[0].split(" ", 2)[1])] += 1
            length = next(
                int(v)
                for k, _, v in (ln.partition(":") for ln in lines[1:])
                if k.strip().lower() == "content-length"
            )
            await reader.readexactly(length)
    finally:
        writer.close()
        with contextlib.suppress(Exception):
            await writer.wait_closed()


def _clients(port: int, n: int, body: bytes, stop: threading.Event, codes: Counter) -> None:
    async def main() -> None:
        await asyncio.gather(*(_looping_client(port, body, stop, codes) for _ in range(n)))

    asyncio.run(main())


def run_wall_time_s(
    bench: Path, runs: Path, campaign: bytes, clients: int
) -> tuple[float, Counter]:
    """Wall time (submit → completed) of one campaign on a fresh daemon, with
    ``clients`` looping /v1/check clients started just before the submission."""
    codes: Counter = Counter()
    with ServeProcess(bench, runs) as proc:
        c = proc.client
        stop = threading.Event()
        loader = None
        if clients:
            loader = threading.Thread(
                target=_clients, args=(proc.port, clients, big_check_body(), stop, codes)
            )
            loader.start()
            time.sleep(0.5)
        try:
            t0 = time.perf_counter()
            code, doc = c.request(
                "POST", "/v1/runs", body=campaign, content_type="application/yaml"
            )
            if code != 202:
                raise RuntimeError(f"submit: HTTP {code}: {doc}")
            rid = doc["id"]
            while True:
                code, rec = c.get(f"/v1/runs/{rid}")
                if rec["state"] in ("completed", "failed", "aborted"):
                    break
                time.sleep(0.02)
            wall = time.perf_counter() - t0
        finally:
            stop.set()
            if loader is not None:
                loader.join(timeout=60)
        if rec["state"] != "completed":
            raise RuntimeError(f"run {rid} {rec['state']}: {rec.get('reason')}")
    return wall, codes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--points", type=int, default=8, help="points per line of the run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        bench, campaign = demo_configs(tmp, args.points, time_scale=1)
        alone, _ = run_wall_time_s(bench, tmp / "runs-a", campaign, 0)
        again, _ = run_wall_time_s(bench, tmp / "runs-b", campaign, 0)
        loaded, codes = run_wall_time_s(bench, tmp / "runs-c", campaign, args.clients)
    print(f"campaign of {3 * args.points} points on the simulated bench in real time")
    print(f"wall time alone:       {alone:7.3f} s")
    print(f"wall time alone again: {again:7.3f} s  (ratio {again / alone:.3f}: run-to-run noise)")
    print(f"wall time with {args.clients} looping /v1/check clients: {loaded:7.3f} s")
    print(f"ratio with / without: {loaded / alone:.3f}  (bound 1.2)")
    print(f"check answers during the run: {dict(sorted(codes.items()))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
