"""File settings in a bench file are relative to the file that states them (SPEC §5)."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.klipper.stage import read_api_key
from orthod.config import load_bench, load_campaign

KLIPPER_BENCH = """\
name: bench-klipper
buses:
  rs485: {{port: /dev/ttyUSB0}}
sensors:
  driver: hgc-modbus-ai
  bus: rs485
  channels:
    a: {{channel: 0, model: HG-C1050}}
    b: {{channel: 1, model: HG-C1050}}
    c: {{channel: 2, model: HG-C1050}}
stage:
  driver: klipper
  url: http://127.0.0.1:7125
  api_key_file: {key}
  feed_mm_min: 300
"""


def _write_key(directory: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "moonraker.key").write_text("k3y-from-the-bench-dir\n", encoding="utf-8")


def test_api_key_file_is_relative_to_the_bench_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bench_dir = tmp_path / "benches"
    _write_key(bench_dir)
    (bench_dir / "bench.yaml").write_text(KLIPPER_BENCH.format(key="moonraker.key"))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # orthod run from another directory

    cfg = load_bench(bench_dir / "bench.yaml")
    assert cfg.stage is not None
    assert cfg.stage.api_key_file == bench_dir / "moonraker.key"
    assert read_api_key(cfg.stage.api_key_file) == "k3y-from-the-bench-dir"


def test_an_absolute_api_key_file_is_kept(tmp_path: Path) -> None:
    _write_key(tmp_path / "keys")
    absolute = tmp_path / "keys" / "moonraker.key"
    (tmp_path / "bench.yaml").write_text(KLIPPER_BENCH.format(key=absolute))
    cfg = load_bench(tmp_path / "bench.yaml")
    assert cfg.stage is not None and cfg.stage.api_key_file == absolute


def test_an_inline_bench_is_relative_to_the_campaign_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    campaign_dir = tmp_path / "campaigns"
    _write_key(campaign_dir / "keys")
    bench = KLIPPER_BENCH.format(key="keys/moonraker.key")
    inline = "\n".join("  " + line for line in bench.splitlines())
    (campaign_dir / "c.yaml").write_text(
        "name: c\nbench:\n" + inline + "\n"
        "trajectories:\n"
        "  - {name: x, direction: x, start_mm: [5, 5, 5], step_mm: 0.5, points: 5}\n"
        "  - {name: y, direction: y, step_mm: 0.5, points: 5}\n"
    )
    monkeypatch.chdir(tmp_path)
    loaded = load_campaign(campaign_dir / "c.yaml")
    assert loaded.bench.stage is not None
    assert loaded.bench.stage.api_key_file == campaign_dir / "keys" / "moonraker.key"
    assert read_api_key(loaded.bench.stage.api_key_file) == "k3y-from-the-bench-dir"
