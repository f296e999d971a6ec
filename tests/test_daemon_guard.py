"""The daemon answers only its own clients: Host, Origin, Sec-Fetch-Site, Content-Type.

A web page the operator visits can send requests to 127.0.0.1 (and, by DNS
rebinding, read answers): every such request must be refused before it can
start, pause or abort anything — and the stage must not have moved.
"""

from __future__ import annotations

import socket
from pathlib import Path

import httpx
import pytest
from serve_process import wait_until

from orthod.daemon.server import RunningDaemon

YAML = {"content-type": "application/yaml"}
EVIL = "https://evil.example"


def campaign(workdir: Path) -> bytes:
    return (workdir / "campaign-demo.yaml").read_bytes()


def nothing_started(c: httpx.Client, d: RunningDaemon) -> None:
    assert c.get("/v1/runs").json() == []
    assert c.get("/v1/status").json()["state"] == "idle"
    assert d.daemon.bench.model.moves == 0


def test_the_issues_cross_site_text_plain_submission_is_refused_and_starts_nothing(workdir, serve):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    # the issue's curl: a page on evil.example posting a campaign as text/plain
    r = c.post(
        "/v1/runs",
        content=campaign(workdir),
        headers={"content-type": "text/plain", "origin": EVIL},
    )
    assert r.status_code in (403, 415)
    assert r.status_code == 403 and "evil.example" in r.json()["detail"]
    # the same without Origin (a no-cors fetch still sends Sec-Fetch-Site)
    r = c.post(
        "/v1/runs",
        content=campaign(workdir),
        headers={"content-type": "text/plain", "sec-fetch-site": "cross-site"},
    )
    assert r.status_code == 403
    nothing_started(c, d)


@pytest.mark.parametrize(
    "ctype",
    [
        "text/plain",
        "text/yaml",
        "application/x-www-form-urlencoded",
        "multipart/form-data; boundary=x",
        "application/octet-stream",
        None,
    ],
)
def test_bodies_that_are_not_yaml_or_json_get_415_before_parsing(workdir, serve, ctype):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    headers = {} if ctype is None else {"content-type": ctype}
    r = c.post("/v1/runs", content=campaign(workdir), headers=headers)
    assert r.status_code == 415, r.text
    assert "application/yaml" in r.json()["detail"]
    nothing_started(c, d)


def test_yaml_x_yaml_and_json_bodies_are_accepted(workdir, serve):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    for ctype in ("application/yaml", "application/x-yaml; charset=utf-8"):
        r = c.post("/v1/runs", content=campaign(workdir), headers={"content-type": ctype})
        assert r.status_code == 202, r.text
        wait_until(lambda: c.get("/v1/status").json()["state"] == "idle", what="idle")
    assert [r["state"] for r in c.get("/v1/runs").json()] == ["completed", "completed"]


def test_a_foreign_origin_can_neither_pause_nor_abort_a_run(workdir, serve):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    rid = c.post("/v1/runs", content=campaign(workdir), headers=YAML).json()["id"]
    for action in ("pause", "abort", "resume"):
        for headers in ({"origin": EVIL}, {"origin": "null"}, {"sec-fetch-site": "same-site"}):
            r = c.post(f"/v1/runs/{rid}/{action}", headers=headers)
            assert r.status_code == 403, (action, headers, r.text)
    final = wait_until(
        lambda: (
            (rec := c.get(f"/v1/runs/{rid}").json())["state"] != "running"
            and rec["state"] != "queued"
            and rec
        ),
        what="end",
    )
    assert final["state"] == "completed"


def test_the_daemons_own_page_origin_and_same_origin_fetches_work(workdir, serve):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    page = {"origin": d.url, "sec-fetch-site": "same-origin", "sec-fetch-mode": "cors"}
    r = c.post("/v1/runs", content=campaign(workdir), headers={**YAML, **page})
    assert r.status_code == 202, r.text
    rid = r.json()["id"]
    r = c.post(f"/v1/runs/{rid}/abort", headers=page)
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    assert c.get("/v1/status", headers=page).status_code == 200
    # typing the URL (none) and following a link (a cross-site top-level navigation) open pages
    nav = {
        "sec-fetch-site": "cross-site",
        "sec-fetch-mode": "navigate",
        "sec-fetch-dest": "document",
    }
    assert c.get("/v1/status", headers={"sec-fetch-site": "none"}).status_code == 200
    assert c.get("/v1/status", headers=nav).status_code == 200
    # but not a framed one, nor a script or fetch of another site reading data
    assert c.get("/v1/status", headers={**nav, "sec-fetch-dest": "iframe"}).status_code == 403
    r = c.get("/v1/runs", headers={"sec-fetch-site": "cross-site", "sec-fetch-mode": "no-cors"})
    assert r.status_code == 403
    assert c.get("/v1/runs", headers={"origin": EVIL}).status_code == 403
    assert c.get("/v1/status").headers["x-frame-options"] == "DENY"


def test_host_names_other_than_the_served_address_are_refused(workdir, serve):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    port = d.port
    for host in ("evil.example", f"evil.example:{port}", "127.0.0.1:1", "localhost", "", "a:b:c"):
        r = c.get("/v1/status", headers={"host": host})
        assert r.status_code == 400, (host, r.text)
        assert "Host" in r.json()["detail"]
    r = c.post("/v1/runs", content=campaign(workdir), headers={**YAML, "host": "evil.example"})
    assert r.status_code == 400
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}"):
        assert c.get("/v1/status", headers={"host": host}).status_code == 200, host
    nothing_started(c, d)


def test_allowed_host_adds_a_name(workdir, serve):
    d = serve(allowed_hosts=("bench.lab", "proxy.lab:443"))
    c = httpx.Client(base_url=d.url, timeout=30)
    assert c.get("/v1/status", headers={"host": f"bench.lab:{d.port}"}).status_code == 200
    assert c.get("/v1/status", headers={"host": "proxy.lab:443"}).status_code == 200
    assert c.get("/v1/status", headers={"host": "proxy.lab"}).status_code == 400
    assert c.get("/v1/status", headers={"host": "other.lab"}).status_code == 400
    r = c.post(
        "/v1/runs",
        content=campaign(workdir),
        headers={**YAML, "host": f"bench.lab:{d.port}", "origin": f"http://bench.lab:{d.port}"},
    )
    assert r.status_code == 202, r.text


def test_a_bad_allowed_host_refuses_to_start(workdir, cli):
    code, _, err = cli("serve", "bench-sim.yaml", "--port", "0", "--allowed-host", "a:b:c")
    assert code == 2 and "--allowed-host" in err


def test_a_body_that_trickles_in_is_cut_off_with_408(workdir, serve):
    d = serve(body_timeout_s=0.5)
    with socket.create_connection(("127.0.0.1", d.port), timeout=10) as s:
        s.sendall(
            b"POST /v1/runs HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n"
            b"Content-Type: application/yaml\r\nContent-Length: 1000\r\n\r\nname: x\n" % d.port
        )
        answer = b""  # the server answers on its own and closes; the client never finishes
        while chunk := s.recv(4096):
            answer += chunk
        assert answer.startswith(b"HTTP/1.1 408"), answer
        assert b"0.5 s" in answer
    c = httpx.Client(base_url=d.url, timeout=30)
    nothing_started(c, d)


@pytest.mark.parametrize(
    "head",
    [b"", b"GET /v1/status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "],
    ids=["silent", "trickling-headers"],
)
def test_a_request_head_that_never_completes_is_cut_off_with_408(workdir, serve, head):
    d = serve(body_timeout_s=0.5)
    with socket.create_connection(("127.0.0.1", d.port), timeout=10) as s:
        s.sendall(head)
        answer = b""  # the server answers on its own and closes
        while chunk := s.recv(4096):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 408"), answer
    assert b"0.5 s" in answer
    # a keep-alive connection's next request is held to the same deadline
    with socket.create_connection(("127.0.0.1", d.port), timeout=10) as s:
        s.sendall(b"GET /v1/status HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n\r\n" % d.port)
        first = s.recv(65536)
        assert first.startswith(b"HTTP/1.1 200"), first
        s.sendall(b"GET /v1/status HTTP/1.1\r\nHost: 1")
        answer = b""
        while chunk := s.recv(4096):
            answer += chunk
        assert b"HTTP/1.1 408" in answer, answer
    c = httpx.Client(base_url=d.url, timeout=30)
    nothing_started(c, d)


def test_move_refuses_unknown_keys_and_404_hides_the_runs_directory(workdir, serve):
    d = serve()
    c = httpx.Client(base_url=d.url, timeout=30)
    r = c.post("/v1/stage/move", json={"to_mm": [25, 25, 25], "speed": 9000})
    assert r.status_code == 422 and "speed" in r.text
    for path in ("/v1/runs/nope", "/v1/runs/nope/results", "/v1/runs/nope/events"):
        r = c.get(path)
        assert r.status_code == 404
        assert str(workdir) not in r.text and "d-runs" not in r.text, r.text
    assert d.daemon.bench.model.moves == 0
