"""``orthod serve`` and its client commands ``submit``, ``status``, ``abort``.

Registered into ``orthod``'s Typer app by :mod:`orthod.cli.main`. Client exit
codes: 0 success (``submit --wait``: the run completed); 1 the run failed, or
no daemon answered, or it refused (409: a run is active); 2 bad input (the
campaign file, a 4xx naming the field, a missing or wrong token); 130 the
run was aborted, or Ctrl-C while waiting (the run goes on on the daemon).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from orthod.daemon.client import DaemonClient, default_server, error_text
from orthod.daemon.server import DEFAULT_HOST, DEFAULT_PORT, ServeOptions, read_token
from orthod.daemon.server import serve as serve_daemon

ServerOpt = Annotated[
    str | None,
    typer.Option("--server", help="daemon URL (default $ORTHOD_SERVER or http://127.0.0.1:8750)"),
]
TokenFileOpt = Annotated[
    Path | None,
    typer.Option("--token-file", help="file holding the bearer token (default $ORTHOD_TOKEN)"),
]
FINAL_EXIT = {"completed": 0, "failed": 1, "aborted": 130}


def _err(msg: str) -> None:
    typer.echo(msg, err=True)


def _client(server: str | None, token_file: Path | None) -> DaemonClient:
    return DaemonClient(server or default_server(), read_token(token_file))


def _refused(code: int, doc: Any, what: str) -> typer.Exit:
    """Report a refusal on stderr; the exit code for it."""
    _err(f"error: {what}: HTTP {code}: {error_text(doc)}")
    if isinstance(doc, dict):
        for p in doc.get("problems") or ():
            where = p.get("path") or "campaign"
            _err(f"  {where}: {p.get('reason', '')}")
    if code == 401:
        _err("  (pass the daemon's token with --token-file FILE or ORTHOD_TOKEN)")
    return typer.Exit(2 if code in (400, 401, 403, 404, 408, 413, 415, 422) else 1)


def serve(
    bench: Annotated[Path, typer.Argument(help="bench YAML file (the hardware this daemon owns)")],
    host: Annotated[str, typer.Option("--host", help="address to bind")] = DEFAULT_HOST,
    port: Annotated[int, typer.Option("--port", help="TCP port")] = DEFAULT_PORT,
    token_file: TokenFileOpt = None,
    runs_dir: Annotated[Path, typer.Option("--runs-dir", help="run directories live here")] = Path(
        "runs"
    ),
    public_read: Annotated[
        bool, typer.Option("--public-read", help="with a token: read calls need none")
    ] = False,
    campaigns_dir: Annotated[
        Path | None,
        typer.Option("--campaigns-dir", help="campaign files the operator's page offers"),
    ] = None,
    allowed_host: Annotated[
        list[str] | None,
        typer.Option(
            "--allowed-host",
            help="a Host name (or name:port) to answer besides 127.0.0.1, localhost and [::1] "
            "(DNS-rebinding guard); repeatable",
        ),
    ] = None,
) -> None:
    """Own a bench and serve its HTTP JSON API (docs/reference.md §8; docs at /docs)."""
    from orthod.errors import UserInputError

    if not 0 <= port <= 65535:
        raise UserInputError(f"--port {port}: a TCP port is 0 to 65535")
    options = ServeOptions(
        bench_file=bench,
        host=host,
        port=port,
        token=read_token(token_file),
        runs_dir=runs_dir,
        public_read=public_read,
        campaigns_dir=campaigns_dir,
        allowed_hosts=tuple(allowed_host or ()),
    )
    code = serve_daemon(options)
    if code:
        raise typer.Exit(code)


def submit(
    campaign: Annotated[Path, typer.Argument(help="campaign YAML (or .json) file")],
    server: ServerOpt = None,
    wait: Annotated[
        bool, typer.Option("--wait", help="follow the run to its end (progress on stderr)")
    ] = False,
    token_file: TokenFileOpt = None,
) -> None:
    """Submit a campaign to the daemon; prints the run id."""

    from orthod.safe_read import read_bytes

    body = read_bytes(campaign, "settings")  # bounded: a FIFO is refused, not waited on
    ctype = "application/json" if campaign.suffix.lower() == ".json" else "application/yaml"
    client = _client(server, token_file)
    code, doc = client.request("POST", "/v1/runs", body=body, content_type=ctype)
    if code != 202:
        raise _refused(code, doc, f"submit {campaign}")
    run_id = doc["id"]
    typer.echo(run_id)
    if not wait:
        return
    try:
        state = _follow(client, run_id)
    except KeyboardInterrupt:
        _err(f"detached: run {run_id} goes on on the daemon (orthod abort to stop it)")
        raise typer.Exit(130) from None
    if state == "completed":
        code, results = client.get(f"/v1/runs/{run_id}/results")
        if code == 200:
            from orthod.cli.main import format_summary
            from orthod.estimate.results import parse_results

            try:
                doc = parse_results(results, f"the daemon's results of run {run_id}")
            except ValueError as exc:
                _err(str(exc))
                raise typer.Exit(1) from None
            typer.echo(format_summary(doc))
    else:
        _, rec = client.get(f"/v1/runs/{run_id}")
        reason = rec.get("reason", "") if isinstance(rec, dict) else ""
        _err(f"run {run_id} {state}" + (f": {reason}" if reason else ""))
    raise typer.Exit(FINAL_EXIT.get(state, 1))


def _follow(client: DaemonClient, run_id: str) -> str:
    """Show the run's progress on stderr until it ends; its final state."""
    from orthod.campaign.sequencer import Progress
    from orthod.cli.main import ProgressBar
    from orthod.errors import OrthodError

    bar = ProgressBar()
    try:
        for kind, data in client.events(f"/v1/runs/{run_id}/events"):
            if kind == "progress" and isinstance(data, dict):
                bar(Progress(data["done"], data["total"], data["trajectory"], data["eta_s"]))
            elif kind == "end":
                break
    except OrthodError as exc:
        _err(f"warning: event stream lost ({exc}); polling instead")
    while True:  # the final state (and the fallback when the stream broke)
        code, rec = client.get(f"/v1/runs/{run_id}")
        if code != 200:
            raise _refused(code, rec, f"run {run_id}")
        if rec["state"] in FINAL_EXIT:
            return str(rec["state"])
        time.sleep(0.5)


def status(
    server: ServerOpt = None,
    token_file: TokenFileOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="print the status document")] = False,
) -> None:
    """The daemon's state and its active run's progress."""
    client = _client(server, token_file)
    code, doc = client.get("/v1/status")
    if code != 200:
        raise _refused(code, doc, "status")
    if json_out:
        typer.echo(json.dumps(doc))
        return
    line = doc["state"]
    if doc.get("run"):
        p = doc["progress"]
        line += f"  run {doc['run']}  {p['done']}/{p['total']} points"
    if doc.get("error"):
        line += f"  ({doc['error']})"
    typer.echo(line)


def abort(
    run_id: Annotated[str | None, typer.Argument(help="run id (default: the active run)")] = None,
    server: ServerOpt = None,
    token_file: TokenFileOpt = None,
) -> None:
    """Abort the active run (the stage stops at once; its data is kept)."""
    client = _client(server, token_file)
    if run_id is None:
        code, doc = client.get("/v1/status")
        if code != 200:
            raise _refused(code, doc, "status")
        run_id = doc.get("run")
        if not run_id:
            _err("error: no run is active on the daemon")
            raise typer.Exit(1)
    code, doc = client.post(f"/v1/runs/{run_id}/abort")
    if code != 200:
        raise _refused(code, doc, f"abort {run_id}")
    typer.echo(f"{run_id} {doc['state']}")
    sys.stdout.flush()
