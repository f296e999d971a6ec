"""The daemon's audience never slows its run: 409 before parsing, parsing off the
event loop, one encoding and one wake-up per batch of events, bounded backlogs."""

from __future__ import annotations

import asyncio

import httpx
import pytest
from serve_process import wait_until

import orthod.daemon.app as app_mod
import orthod.daemon.core as core_mod
import orthod.daemon.feed as feed_mod
from orthod.daemon.feed import END, OVERFLOW, EventFeed
from orthod.daemon.server import RunningDaemon

YAML = {"content-type": "application/yaml"}


class CountingLoop:
    """An event loop whose cross-thread wake-ups are counted."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.wakeups = 0
        real = self.loop.call_soon_threadsafe

        def counted(*args: object) -> object:
            self.wakeups += 1
            return real(*args)  # type: ignore[arg-type]

        self.loop.call_soon_threadsafe = counted  # type: ignore[method-assign]

    def run(self, coro: object) -> object:
        return self.loop.run_until_complete(coro)  # type: ignore[arg-type]


def test_200_subscribers_cost_one_wakeup_per_batch_and_one_encoding_per_event(monkeypatch):
    encoded: list[object] = []
    real_dumps = feed_mod.dumps_json
    monkeypatch.setattr(feed_mod, "dumps_json", lambda d: encoded.append(d) or real_dumps(d))
    cl = CountingLoop()
    try:
        feed = EventFeed()
        subs = [feed.subscribe(cl.loop)[0] for _ in range(200)]
        for i in range(10):
            feed.publish("sample", {"index": i})
        assert cl.wakeups == 1  # ten events, two hundred subscribers: one wake-up
        batches = [cl.run(s.batch(0.0)) for s in subs]
        assert [len(b) for b in batches] == [10] * 200
        assert len(encoded) == 10  # each event encoded once, for everyone
        first = batches[0]
        assert all(b[k] is first[k] for b in batches for k in range(10))
        assert first[3].wire == 'id: 4\nevent: sample\ndata: {"index": 3}\n\n'
        feed.publish("progress", {"done": 1})
        assert cl.wakeups == 2
        feed.close()
        last = [cl.run(s.batch(0.0)) for s in subs]
        assert all([i.kind for i in b] == ["progress", "end"] for b in last)
    finally:
        cl.loop.close()


def test_a_subscriber_that_falls_behind_is_cut_off_and_the_others_get_everything():
    cl = CountingLoop()
    try:
        feed = EventFeed(queue_limit=5)
        slow, _, _ = feed.subscribe(cl.loop)
        fast, _, _ = feed.subscribe(cl.loop)
        got: list[str] = []
        for i in range(12):
            feed.publish("sample", {"index": i})
            cl.run(asyncio.sleep(0))  # the loop delivers
            got += [item.kind for item in cl.run(fast.batch(0.0))]
        feed.close()
        cl.run(asyncio.sleep(0))
        got += [item.kind for item in cl.run(fast.batch(0.0))]
        assert got == ["sample"] * 12 + ["end"]
        backlog = cl.run(slow.batch(0.0))
        assert backlog == [OVERFLOW]  # never read: dropped, bounded, told why
        assert slow.overflowed and END not in backlog
    finally:
        cl.loop.close()


@pytest.fixture
def daemon(serve) -> RunningDaemon:
    return serve()


def test_a_busy_daemon_answers_409_without_parsing_or_validating(workdir, daemon, monkeypatch):
    calls: list[str] = []
    real_parse, real_validate = app_mod.parse_campaign_body, core_mod.validate_submission

    def parse(*a: object) -> object:
        calls.append("parse")
        return real_parse(*a)  # type: ignore[arg-type]

    def validate(*a: object, **kw: object) -> object:
        calls.append("validate")
        return real_validate(*a, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(app_mod, "parse_campaign_body", parse)
    monkeypatch.setattr(core_mod, "validate_submission", validate)
    c = httpx.Client(base_url=daemon.url, timeout=30)
    body = (workdir / "campaign-demo.yaml").read_bytes()
    rid = c.post("/v1/runs", content=body, headers=YAML).json()["id"]
    assert c.post(f"/v1/runs/{rid}/pause").status_code == 200
    assert calls == ["parse", "validate"]
    for junk in (body, b"name: [unclosed", b"a: &a [1]\n" + b"b: *a\n" * 5000):
        r = c.post("/v1/runs", content=junk, headers=YAML)
        assert r.status_code == 409 and rid in r.json()["detail"]
    assert calls == ["parse", "validate"]  # no 409 cost any parsing
    assert c.post(f"/v1/runs/{rid}/abort").status_code == 200


def test_bodies_are_parsed_and_validated_off_the_event_loop(workdir, daemon, monkeypatch):
    on_loop: list[bool] = []

    def running_loop() -> bool:
        try:
            asyncio.get_running_loop()
            return True
        except RuntimeError:
            return False

    real_parse, real_validate = app_mod.parse_campaign_body, core_mod.validate_submission
    monkeypatch.setattr(
        app_mod, "parse_campaign_body", lambda *a: on_loop.append(running_loop()) or real_parse(*a)
    )
    monkeypatch.setattr(
        core_mod,
        "validate_submission",
        lambda *a, **k: on_loop.append(running_loop()) or real_validate(*a, **k),
    )
    c = httpx.Client(base_url=daemon.url, timeout=30)
    body = (workdir / "campaign-demo.yaml").read_bytes()
    assert c.post("/v1/runs", content=body, headers=YAML).status_code == 202
    assert on_loop == [False, False]
    wait_until(lambda: c.get("/v1/status").json()["state"] == "idle", what="idle")


def test_an_alias_bomb_body_is_a_400_and_the_daemon_keeps_serving(workdir, daemon):
    c = httpx.Client(base_url=daemon.url, timeout=30)
    bomb = "a: &a [" + ",".join(["x"] * 10) + "]\n"
    prev = "a"
    for i in range(8):
        bomb += f"b{i}: &b{i} [" + ",".join([f"*{prev}"] * 9) + "]\n"
        prev = f"b{i}"
    r = c.post("/v1/runs", content=bomb.encode(), headers=YAML)
    assert r.status_code == 400 and "aliases" in r.json()["detail"]
    r = c.post("/v1/runs", content=b"name: a\nname: b\n", headers=YAML)
    assert r.status_code == 400 and "duplicate key 'name'" in r.json()["detail"]
    assert c.get("/v1/status").json()["state"] == "idle"
