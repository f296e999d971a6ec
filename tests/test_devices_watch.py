"""``orthod devices watch``: live readings in the terminal, and Ctrl-C leaves the stage alone."""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest
from browser import sim_bench_file

import orthod.cli.devices
import orthod.cli.watch


def test_watch_shows_each_reading_against_its_range(cli, tmp_path: Path) -> None:
    bench = sim_bench_file(tmp_path / "bench.yaml")  # stage at home, every sensor mid-range
    code, out, err = cli("devices", "watch", str(bench), "--count", "3", "--hz", "20")
    assert code == 0, err
    assert "reading 3" in out
    for name in ("sensor a", "sensor b", "sensor c", "encoders", "stage (MPos)"):
        assert name in out
    assert out.count("centred") == 3
    assert "+25.0000" in out and "OUT OF RANGE" not in out


def test_watch_marks_a_sensor_out_of_range(cli, tmp_path: Path) -> None:
    bench = sim_bench_file(tmp_path / "bench.yaml", **{"stage.home_mm": [31.0, 25.0, 25.0]})
    code, out, _ = cli("devices", "watch", str(bench), "--count", "1")
    assert code == 0
    # sensor a is 6 mm off the middle of its ±5 mm range; b and c are centred
    rows = {n: ln for ln in out.splitlines() for n in "abc" if ln.startswith(f"│ sensor {n} ")}
    assert "OUT OF RANGE" in rows["a"]
    assert "centred" in rows["b"] and "centred" in rows["c"]
    assert out.count("OUT OF RANGE") == 1


def test_ctrl_c_exits_130_and_sends_nothing_to_the_stage(
    cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bench_file = sim_bench_file(tmp_path / "bench.yaml")
    calls: list[str] = []
    opened = orthod.cli.devices._open

    @contextlib.contextmanager
    def spying_open(path: Path, wire_log: Path | None):
        with opened(path, wire_log) as bench:
            for name in ("stop", "move_to", "home", "connect"):
                monkeypatch.setattr(
                    bench.stage, name, lambda *a, _n=name, **k: calls.append(_n), raising=True
                )
            yield bench

    reads = 0
    real_read = orthod.cli.watch.read_bench

    def read_then_interrupt(bench):
        nonlocal reads
        reads += 1
        if reads == 3:
            raise KeyboardInterrupt
        return real_read(bench)

    monkeypatch.setattr(orthod.cli.devices, "_open", spying_open)
    monkeypatch.setattr(orthod.cli.watch, "read_bench", read_then_interrupt)
    code, out, err = cli("devices", "watch", str(bench_file), "--hz", "20")
    assert code == 130
    assert "stopped watching (the stage was not touched)" in err
    assert "Traceback" not in err + out
    assert calls == []
    assert reads == 3


@pytest.mark.parametrize("args", [("--hz", "0"), ("--hz", "25"), ("--count", "-1")])
def test_watch_refuses_bad_rates(cli, tmp_path: Path, args: tuple[str, str]) -> None:
    bench = sim_bench_file(tmp_path / "bench.yaml")
    code, _, err = cli("devices", "watch", str(bench), *args)
    assert code == 2
    assert args[0] in err


def test_watch_of_a_bad_bench_file_exits_2(cli, tmp_path: Path) -> None:
    bad = tmp_path / "bench.yaml"
    bad.write_text("name: x\nsim: {seed: 1, nonsense: 2}\n")
    code, _, err = cli("devices", "watch", str(bad), "--count", "1")
    assert code == 2
    assert "nonsense" in err
