"""The simulated cell: every peer around one world, driven through the real drivers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from eif_exec.cell.config import dump_cell_config, load_cell_config
from eif_exec.cell.devices import build_cell
from eif_exec.core.geometry import Pose
from sim.cell import SimCell
from sim.config import SimCanopen, SimConfig, load_sim_config
from tests.conftest import REPO

FAST = SimConfig(time_scale=50.0)


def test_the_drivers_see_one_world() -> None:
    with SimCell(FAST) as sim, build_cell(sim.cell_config()) as cell:
        cell.tool.set_led(True, 80)
        assert sim.world.tool.led_on
        assert sim.world.tool.led_brightness_pct == 80
        target = Pose(x_mm=320.0, y_mm=20.0, z_mm=40.0, yaw_deg=30.0)
        cell.arm.move_linear(target)
        truth = sim.world.tcp()
        assert (truth.x_mm, truth.y_mm, truth.z_mm) == pytest.approx((320.0, 20.0, 40.0), abs=1e-3)
        assert cell.arm.tcp_pose().yaw_deg == pytest.approx(30.0, abs=1e-6)
        frame = cell.camera.capture()
        assert frame.image.shape == (480, 640, 3)
        # pressing onto the bare plate's knobs: the load cell reads it
        cell.arm.move_linear(target.model_copy(update={"z_mm": 1.2}))
        assert cell.tool.force_n() == pytest.approx(sim.world.force_n(), abs=0.01)
        assert cell.tool.force_n() > 10.0


def test_canopen_tool_on_the_virtual_bus() -> None:
    config = SimConfig(time_scale=50.0, tool="canopen", canopen=SimCanopen(enabled=True))
    with SimCell(config) as sim, build_cell(sim.cell_config()) as cell:
        assert sim.cell_config().tool.type == "canopen"
        cell.tool.set_camera_power(False)
        assert not sim.world.tool.camera_on
        assert not cell.tool.status().camera_on


def test_the_cell_config_carries_the_executor_section(tmp_path: Path) -> None:
    path = tmp_path / "cell.yaml"
    with SimCell(FAST) as sim:
        dump_cell_config(sim.cell_config(), path)
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    data["executor"] = {"defects": {"loose_tilt_deg": 2.5, "on_misplaced": "continue"}}
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    config = load_cell_config(path)
    assert config.executor.defects.loose_tilt_deg == 2.5
    assert config.executor.defects.on_misplaced == "continue"
    data["executor"]["defects"]["on_misplaced"] = "ignore"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    with pytest.raises(Exception, match=r"cell.yaml:\d+:\d+: .*on_misplaced"):
        load_cell_config(path)


def test_sim_config_file_errors_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "sim.yaml"
    path.write_text("version: 1\ntime_scale: 50\nports: {rtde: -1}\n", encoding="utf-8")
    with pytest.raises(Exception, match=r"sim.yaml:3:"):
        load_sim_config(path)


def test_sim_serve_prints_its_ports_writes_a_cell_config_and_stops_on_sigterm(
    tmp_path: Path,
) -> None:
    cell_file = tmp_path / "cell.yaml"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "eif_exec", "sim", "serve", "--time-scale", "50",
         "--cell-out", str(cell_file)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        first = json.loads(proc.stdout.readline())
        assert set(first) >= {"dashboard", "secondary", "rtde", "modbus", "camera_http"}
        assert first["cell_config"] == str(cell_file)
        config = load_cell_config(cell_file)
        assert config.arm.type == "ur"
        assert config.arm.rtde_port == first["rtde"]
        with build_cell(config) as cell:
            cell.arm.move_linear(Pose(x_mm=300.0, y_mm=10.0, z_mm=60.0))
            assert cell.camera.capture().image.size > 0
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def test_a_sim_configs_look_is_the_worlds() -> None:
    from sim.cell import world_for
    from sim.config import SimConfig
    from sim.eif_look import OTHER_CELL_LOOK

    assert world_for(SimConfig()).look is None
    assert world_for(SimConfig(look="other-cell")).look == OTHER_CELL_LOOK
