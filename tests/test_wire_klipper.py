"""The Moonraker + Klipper emulator, through its HTTP API (as Moonraker's and Klipper's docs say).

Model time runs 20× faster than the wall (``ScaledWallClock(0.05)``), so a
move of about a second of motion takes 50 ms of test time (real time where a
test looks at a move on its way).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.wire.bench import ScaledWallClock
from sim_backends.wire.faults import KlipperFaults
from sim_backends.wire.klipper import MoonrakerEmulator, klipper_config, skew_factor


def _emulator(
    *, homed: bool = True, api_key: str | None = None, time_scale: float = 0.05
) -> MoonrakerEmulator:
    sim = SimConfig.model_validate(
        {"time_scale": time_scale, "stage": {"max_rate_mm_min": 1200, "accel_mm_s2": 100}}
    )
    clock = ScaledWallClock(time_scale)
    model = BenchModel(sim, clock)
    return MoonrakerEmulator(
        model, klipper_config(sim), clock=clock, homed=homed, api_key=api_key, restart_s=0.3
    ).start()


@pytest.fixture
def emu() -> Iterator[MoonrakerEmulator]:
    e = _emulator()
    yield e
    e.stop()


@pytest.fixture
def http(emu: MoonrakerEmulator) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=emu.url, timeout=5.0) as client:
        yield client


def script(http: httpx.Client, text: str) -> httpx.Response:
    return http.post("/printer/gcode/script", json={"script": text})


def wait_ready(http: httpx.Client) -> None:
    for _ in range(500):
        if http.get("/printer/info").json()["result"]["state"] == "ready":
            return
        time.sleep(0.01)
    raise AssertionError("the emulated Klipper did not come back from its restart")


def status(http: httpx.Client, query: str) -> dict:
    reply = http.get(f"/printer/objects/query?{query}")
    assert reply.status_code == 200
    return reply.json()["result"]["status"]


def test_skew_factor_of_the_guide_example() -> None:
    # Klipper's Skew Correction guide: AC 140.4, BD 142.8, AD 99.8 → cot of the angle at A
    ab = math.sqrt((140.4**2 + 142.8**2) / 2 - 99.8**2)
    cos_a = (140.4**2 - ab**2 - 99.8**2) / (2 * ab * 99.8)
    assert skew_factor(140.4, 142.8, 99.8) == pytest.approx(cos_a / math.sqrt(1 - cos_a**2))
    assert skew_factor(140.4, 142.8, 99.8) == pytest.approx(-0.016950, abs=5e-6)
    assert skew_factor(100 * math.sqrt(2), 100 * math.sqrt(2), 100) == pytest.approx(0, abs=1e-12)


def test_info_and_envelope(http: httpx.Client) -> None:
    info = http.get("/printer/info").json()["result"]
    assert (info["state"], info["state_message"]) == ("ready", "Printer is ready")
    reply = http.get("/printer/nothing")
    assert reply.status_code == 404 and reply.json()["error"]["code"] == 404


def test_a_move_is_answered_when_queued_and_m400_when_done() -> None:
    # real time: 10 mm at 20 mm/s, 100 mm/s² is 0.7 s of motion, time to look at it
    emu = _emulator(time_scale=1.0)
    http = httpx.Client(base_url=emu.url, timeout=5.0)
    try:
        _queued_then_done(emu, http)
    finally:
        http.close()
        emu.stop()


def _queued_then_done(emu: MoonrakerEmulator, http: httpx.Client) -> None:
    assert script(http, "G1 X10 F1200").json() == {"result": "ok"}
    moving = status(http, "toolhead=position&motion_report=live_position")
    # toolhead.position is the end of the queued move; live_position is still on the way
    assert moving["toolhead"]["position"][:3] == [10.0, 0.0, 0.0]
    assert moving["motion_report"]["live_position"][0] < 10.0
    assert emu.host_state.model.commanded[0] == 0.0  # the carriage has not arrived
    assert script(http, "M400").json() == {"result": "ok"}
    done = status(http, "motion_report=live_position")
    assert done["motion_report"]["live_position"][0] == pytest.approx(10.0)
    assert emu.host_state.model.commanded[0] == pytest.approx(10.0)  # 1/5000 mm steps


def test_klipper_errors_before_motion(http: httpx.Client) -> None:
    reply = script(http, "G1 X60")
    assert reply.status_code == 400
    assert reply.json()["error"]["message"] == "Move out of range: 60.000 0.000 0.000 [0.000]"
    assert status(http, "toolhead=position")["toolhead"]["position"][0] == 0.0


def test_unhomed_axis_must_be_homed_first() -> None:
    e = _emulator(homed=False)
    try:
        with httpx.Client(base_url=e.url, timeout=5.0) as http:
            reply = script(http, "G1 Y5")
            assert reply.status_code == 400
            assert reply.json()["error"]["message"].startswith("Must home axis first:")
            assert status(http, "toolhead=homed_axes")["toolhead"]["homed_axes"] == ""
            assert script(http, "G28\nG1 Y5\nM400").status_code == 200
            assert status(http, "toolhead=homed_axes,position")["toolhead"] == {
                "homed_axes": "xyz",
                "position": [0.0, 5.0, 0.0, 0.0],
            }
    finally:
        e.stop()


def test_skew_moves_the_kinematics_and_gcode_move_stays_in_gcode_frame(
    emu: MoonrakerEmulator, http: httpx.Client
) -> None:
    s = 100.0
    f = 0.01  # cot A of the rhombus below
    cos_a = f / math.sqrt(1 + f * f)
    ac, bd = s * math.sqrt(2 * (1 + cos_a)), s * math.sqrt(2 * (1 - cos_a))
    assert script(http, f"SET_SKEW XY={ac!r},{bd!r},{s!r}").status_code == 200
    assert emu.host_state.skew["xy"] == pytest.approx(f, abs=1e-15)
    assert script(http, "G1 X10 Y20 F1200\nM400").status_code == 200
    st = status(http, "toolhead=position&gcode_move=gcode_position&motion_report=live_position")
    # Klipper's transform: x − y·xy; the G-code frame keeps what was commanded
    assert st["toolhead"]["position"][:2] == pytest.approx([10 - 20 * f, 20.0], abs=1e-12)
    assert st["motion_report"]["live_position"][:2] == pytest.approx([10 - 20 * f, 20.0])
    assert st["gcode_move"]["gcode_position"][:2] == pytest.approx([10.0, 20.0], abs=1e-12)
    assert emu.host_state.model.commanded[0] == pytest.approx(10 - 20 * f, abs=1e-3)
    script(http, "GET_CURRENT_SKEW")
    store = http.get("/server/gcode_store?count=1").json()["result"]["gcode_store"]
    assert "XY Skew: 0.010000 radians" in store[-1]["message"]


def test_profiles_save_load_remove_and_save_config(
    emu: MoonrakerEmulator, http: httpx.Client
) -> None:
    script(http, "SET_SKEW XY=141.7,141.1,100 XZ=141.2,141.6,100")
    in_force = dict(emu.host_state.skew)
    assert script(http, "SKEW_PROFILE SAVE=square").status_code == 200
    st = status(http, "skew_correction&configfile=save_config_pending,save_config_pending_items")
    assert st["skew_correction"] == {"current_profile_name": "square"}
    items = st["configfile"]["save_config_pending_items"]["skew_correction square"]
    assert float(items["xy_skew"]) == in_force["xy"]  # full precision in the pending items
    assert st["configfile"]["save_config_pending"] is True
    script(http, "SET_SKEW CLEAR=1")
    assert emu.host_state.skew == {"xy": 0.0, "xz": 0.0, "yz": 0.0}
    script(http, "SKEW_PROFILE LOAD=square")
    assert emu.host_state.skew == in_force
    # SAVE_CONFIG persists and restarts: startup, then ready, unhomed, no skew in force
    assert script(http, "SAVE_CONFIG").status_code == 200
    assert http.get("/printer/info").json()["result"]["state"] == "startup"
    assert script(http, "G28").status_code == 503
    wait_ready(http)
    st = status(http, "toolhead=homed_axes&configfile=settings")
    assert st["toolhead"]["homed_axes"] == ""
    assert st["configfile"]["settings"]["skew_correction square"]["xy_skew"] == in_force["xy"]
    assert emu.host_state.skew == {"xy": 0.0, "xz": 0.0, "yz": 0.0}
    script(http, "SKEW_PROFILE REMOVE=square")
    pending = status(http, "configfile=save_config_pending")["configfile"]
    assert pending["save_config_pending"] is True


def test_emergency_stop_shuts_down_until_firmware_restart(
    emu: MoonrakerEmulator, http: httpx.Client
) -> None:
    script(http, "G1 X40 F1200")  # about 2.2 s of motion: stopped on the way
    assert http.post("/printer/emergency_stop").json() == {"result": "ok"}
    info = http.get("/printer/info").json()["result"]
    assert info["state"] == "shutdown"
    assert info["state_message"].startswith("Shutdown due to webhooks request")
    assert '"FIRMWARE_RESTART"' in info["state_message"]
    where = float(emu.host_state.model.commanded[0])
    assert 0.0 <= where < 40.0  # halted where it was, not at the target
    reply = script(http, "G1 X1")
    assert reply.status_code == 400
    assert reply.json()["error"]["message"].startswith("Shutdown due to webhooks request")
    assert script(http, "FIRMWARE_RESTART").status_code == 200
    wait_ready(http)
    assert status(http, "toolhead=homed_axes")["toolhead"]["homed_axes"] == ""


def test_a_fault_shuts_the_mcu_down_mid_move(emu: MoonrakerEmulator, http: httpx.Client) -> None:
    emu.faults = KlipperFaults(shutdown_at_move=1)
    script(http, "G1 X20 F1200")
    reply = script(http, "M400")
    assert reply.status_code == 400
    assert reply.json()["error"]["message"].startswith("MCU 'mcu' shutdown: Timer too close")
    assert 0 < float(emu.host_state.model.commanded[0]) < 20.0


def test_api_key_is_required_when_configured() -> None:
    e = _emulator(api_key="s3cret")
    try:
        with httpx.Client(base_url=e.url, timeout=5.0) as http:
            reply = http.get("/printer/info")
            assert reply.status_code == 401
            assert reply.json() == {"error": {"code": 401, "message": "Unauthorized"}}
            ok = http.get("/printer/info", headers={"X-Api-Key": "s3cret"})
            assert ok.json()["result"]["state"] == "ready"
    finally:
        e.stop()


def test_status_leaves_out_what_does_not_exist(http: httpx.Client) -> None:
    st = status(http, "toolhead=position,nonsense&extruder&configfile=settings")
    assert set(st) == {"toolhead", "configfile"}
    assert set(st["toolhead"]) == {"position"}
    stepper = st["configfile"]["settings"]["stepper_x"]
    step = stepper["rotation_distance"] / (
        stepper["full_steps_per_rotation"] * stepper["microsteps"]
    )
    assert step == pytest.approx(1 / 1000)
    assert np.isclose(st["toolhead"]["position"][0], 0.0)
