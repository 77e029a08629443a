"""The cell config: checks across its sections."""

from __future__ import annotations

import pytest

from eif_exec.cell.config import parse_cell_config
from eif_exec.core.errors import ConfigError


def test_a_cell_whose_camera_and_intrinsics_differ_in_size_is_refused_on_reading() -> None:
    text = (
        "arm: {type: ur, host: 127.0.0.1}\n"
        "tool: {type: modbus, host: 127.0.0.1}\n"
        "camera: {type: opencv, source: 0, width: 640, height: 640}\n"
    )
    with pytest.raises(ConfigError) as info:
        parse_cell_config(text, "c.yaml")
    assert "perception.intrinsics are 640x480 px but camera asks for 640x640 px" in str(info.value)
    same = text.replace("height: 640", "height: 480")
    assert parse_cell_config(same, "c.yaml").camera.type == "opencv"


def test_a_support_arm_is_its_own_arm_and_its_hold_takes_the_press() -> None:
    from eif_exec.cell.devices import build_cell

    text = (
        "arm: {type: ur, host: 127.0.0.1}\n"
        "tool: {type: modbus, host: 127.0.0.1}\n"
        "camera: {type: http, url: 'http://127.0.0.1:1/snapshot.jpg'}\n"
        "support_arm:\n"
        "  arm: {type: ur, host: 127.0.0.2}\n"
        "  base: {x_mm: 400, y_mm: 500, yaw_deg: -90}\n"
        "  hold_force_n: 40\n"
    )
    config = parse_cell_config(text, "c.yaml")
    assert config.support_arm is not None
    cell = build_cell(config)
    assert cell.support is not None
    assert cell.support.arm.name == "support_arm"  # its errors name it, not the main arm
    assert cell.arm.name == "arm"
    assert cell.device_types["support_arm"] == "ur"
    with pytest.raises(ConfigError) as info:
        parse_cell_config(text.replace("hold_force_n: 40", "hold_force_n: 10"), "c.yaml")
    assert "support_arm.hold_force_n (10 N) is below executor.motion.press_force_n" in str(
        info.value
    )
    with pytest.raises(ConfigError, match="planar mount"):
        parse_cell_config(text.replace("yaw_deg: -90", "yaw_deg: -90, roll_deg: 5"), "c.yaml")
    # the pusher lowered by its own controller no sooner than the tool's lift off (2 mm at
    # the press's 8 mm/s: 0.25 s), should the executor go mid-hold
    assert config.support_arm.retract_after_s == 1.0
    late = text.replace("hold_force_n: 40", "hold_force_n: 40\n  retract_after_s: 0.25")
    assert parse_cell_config(late, "c.yaml").support_arm is not None
    with pytest.raises(ConfigError, match=r"retract_after_s \(0.2 s\) is shorter than"):
        parse_cell_config(late.replace("0.25", "0.2"), "c.yaml")
