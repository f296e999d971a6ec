"""Every bad input exits 2 with one readable message (file, field, line, reason)."""

from __future__ import annotations

import pytest

DEMO = """\
name: demo
bench: bench-sim.yaml
trajectories:
  - {name: x, direction: x, start_mm: [21.4, 25, 25], step_mm: 0.3, points: 25}
  - {name: y, direction: y, start_mm: [25, 21.4, 25], step_mm: 0.3, points: 25}
"""


def _expect_exit2(cli, workdir, *args, must: tuple[str, ...]):
    code, out, err = cli(*args)
    assert code == 2, (out, err)
    assert "Traceback" not in err
    for text in must:
        assert text in err, (text, err)
    assert not (workdir / "runs").exists(), "no run directory may be left behind"
    return err


def test_missing_campaign_file(workdir, cli):
    _expect_exit2(cli, workdir, "run", "nope.yaml", must=("nope.yaml", "file not found"))


def test_yaml_syntax_error_names_the_line(workdir, cli):
    (workdir / "c.yaml").write_text(DEMO + "acquisition: {settle_s: 0.2\n")
    _expect_exit2(cli, workdir, "run", "c.yaml", must=("c.yaml:", "YAML syntax error"))


def test_unknown_key_names_path_and_line(workdir, cli):
    (workdir / "c.yaml").write_text(DEMO + "acquisition:\n  settle_s: 0.2\n  setle: 1\n")
    err = _expect_exit2(cli, workdir, "run", "c.yaml", must=("acquisition.setle", "unknown key"))
    assert "c.yaml:8:" in err


def test_wrong_type(workdir, cli):
    (workdir / "c.yaml").write_text(DEMO + "acquisition: {samples_per_point: many}\n")
    _expect_exit2(cli, workdir, "run", "c.yaml", must=("acquisition.samples_per_point", "c.yaml:6"))


@pytest.mark.parametrize(
    ("field", "value", "path"),
    [
        ("step_mm", "0", "trajectories[1].step_mm"),
        ("step_mm", "-0.3", "trajectories[1].step_mm"),
        ("points", "0", "trajectories[1].points"),
    ],
)
def test_non_positive_step_or_points(workdir, cli, field, value, path):
    text = DEMO.replace(f"{field}: 0.3, points: 25}}\n", "XX", 1)  # keep the first line intact
    text = DEMO.rsplit("\n", 2)[0] + "\n"
    bad = "  - {name: y, direction: y, step_mm: 0.3, points: 25}".replace(
        f"{field}: {'0.3' if field == 'step_mm' else '25'}", f"{field}: {value}"
    )
    (workdir / "c.yaml").write_text(text + bad + "\n")
    _expect_exit2(cli, workdir, "run", "c.yaml", must=(path, "c.yaml:5"))


def test_fewer_than_two_trajectories(workdir, cli):
    text = DEMO.rsplit("\n", 2)[0] + "\n"
    (workdir / "c.yaml").write_text(text)
    _expect_exit2(cli, workdir, "run", "c.yaml", must=("trajectories", "at least 2"))


def test_zero_direction(workdir, cli):
    (workdir / "c.yaml").write_text(
        DEMO + "  - {name: z, direction: [0, 0, 0], step_mm: 0.3, points: 25}\n"
    )
    _expect_exit2(cli, workdir, "run", "c.yaml", must=("trajectories[2].direction", "non-zero"))


def test_missing_start_on_first_trajectory(workdir, cli):
    (workdir / "c.yaml").write_text(DEMO.replace("start_mm: [21.4, 25, 25], ", ""))
    _expect_exit2(cli, workdir, "run", "c.yaml", must=("start_mm", "first trajectory"))


def test_missing_bench(workdir, cli):
    (workdir / "c.yaml").write_text(DEMO.replace("bench: bench-sim.yaml\n", ""))
    _expect_exit2(cli, workdir, "run", "c.yaml", must=("bench", "required"))


def test_unknown_driver_names_the_bench_file(workdir, cli):
    (workdir / "b.yaml").write_text(
        "name: b\nbuses: {rs485: {port: /dev/null}}\n"
        "sensors: {driver: hgc-telepathy, bus: rs485, channels: {}}\n"
        "stage: {driver: grbl, bus: rs485, travel_mm: {x: [0, 1], y: [0, 1], z: [0, 1]}}\n"
    )
    (workdir / "c.yaml").write_text(DEMO.replace("bench-sim.yaml", "b.yaml"))
    _expect_exit2(
        cli, workdir, "run", "c.yaml", must=("b.yaml:3", "sensors.driver", "hgc-telepathy")
    )


def test_unknown_encoder_driver_lists_the_known_ones(workdir, cli):
    (workdir / "b.yaml").write_text(
        "name: b\nbuses: {rs485: {port: /dev/null}}\n"
        "sensors: {driver: hgc-modbus-ai, bus: rs485, channels: {a: {channel: 0, model: HG-C1030},"
        " b: {channel: 1, model: HG-C1030}, c: {channel: 2, model: HG-C1030}}}\n"
        "encoders: {driver: abacus, bus: rs485}\n"
        "stage: {driver: grbl, bus: rs485, travel_mm: {x: [0, 1], y: [0, 1], z: [0, 1]}}\n"
    )
    (workdir / "c.yaml").write_text(DEMO.replace("bench-sim.yaml", "b.yaml"))
    _expect_exit2(cli, workdir, "check", "c.yaml", must=("encoders", "abacus", "modbus-counter"))


def test_bad_sim_value_in_bench(workdir, cli):
    text = (workdir / "bench-sim.yaml").read_text().replace("noise_sd_mm: 0.01", "noise_sd_mm: -1")
    (workdir / "bench-sim.yaml").write_text(text)
    _expect_exit2(
        cli,
        workdir,
        "run",
        "campaign-demo.yaml",
        must=("bench-sim.yaml", "sim.sensors.noise_sd_mm"),
    )


def test_bad_analysis_file(workdir, cli):
    (workdir / "a.yaml").write_text("outliers: {method: magic}\n")
    _expect_exit2(
        cli, workdir, "analyze", "x", "--analysis", "a.yaml", must=("a.yaml:1", "outliers.method")
    )


def test_analyze_missing_path(workdir, cli):
    _expect_exit2(cli, workdir, "analyze", "missing-dir", must=("missing-dir",))


def test_schema_prints_json_schema(cli):
    import json

    code, out, _ = cli("schema", "campaign")
    assert code == 0
    doc = json.loads(out)
    assert "trajectories" in doc["properties"]
    code, _, err = cli("schema", "nonsense")
    assert code == 2 and "nonsense" in err


def test_ambiguous_pair_names_are_refused(workdir, cli):
    text = DEMO.replace("name: x,", "name: g1,").replace("name: y,", "name: xg2,")
    text += "  - {name: g1x, direction: z, step_mm: 0.3, points: 25}\n"
    text += "  - {name: g2, direction: z, step_mm: 0.3, points: 25}\n"
    (workdir / "c.yaml").write_text(text)
    _expect_exit2(cli, workdir, "check", "c.yaml", must=("g1xg2", "ambiguous"))


def test_version(cli):
    from orthod import __version__

    code, out, _ = cli("--version")
    assert code == 0 and out.strip() == f"orthod {__version__}"
