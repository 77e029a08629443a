"""The cell config: which backend plays each role, where it is, and the cell's calibration.

Written by a person (or by ``eif-exec sim serve`` for the simulated cell) as YAML and
validated strictly: an unknown key or a value out of range is a ``ConfigError`` naming its
file, line and column and, for a key, the keys that section takes. ``type`` chooses each
device's backend (``eif_exec.cell.devices``); every backend's own section is defined beside
the backend (``drivers/ur/config.py``, ``drivers/tool/config.py``,
``drivers/camera/config.py``). This module is the composition tier: it puts the devices'
sections, the perception's camera config and the executor's settings into one file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import Field, ValidationInfo, field_validator, model_validator

from drivers.camera.config import HttpCameraConfig, OpenCvCameraConfig
from drivers.tool.config import CanopenToolConfig, ModbusToolConfig
from drivers.ur.config import UrArmConfig
from eif_exec.core.geometry import Pose
from eif_exec.core.loading import StrictModel, load_model, load_model_file
from eif_exec.executor.config import ExecutorConfig
from eif_exec.executor.support import SupportConfig
from perception.camera import CameraConfig

ArmConfig = Annotated[UrArmConfig, Field(discriminator="type")]
ToolConfig = Annotated[ModbusToolConfig | CanopenToolConfig, Field(discriminator="type")]
CameraSourceConfig = Annotated[OpenCvCameraConfig | HttpCameraConfig, Field(discriminator="type")]


class PlateCalibration(StrictModel):
    pose: Pose = Field(
        default_factory=Pose, description="the plate's board frame in the robot frame (mm, deg)"
    )


class SupportArmConfig(SupportConfig):
    """A second arm with a plain pusher that holds from below where a press needs it
    (``eif_exec.executor.support``): its driver and address like the main arm's, where it
    stands and how it holds."""

    arm: ArmConfig


class CellConfig(StrictModel):
    """One cell: its devices, its plates' calibration and the camera/tool calibration."""

    version: Literal[1] = 1
    name: str = "cell"
    arm: ArmConfig
    tool: ToolConfig
    camera: CameraSourceConfig
    board: PlateCalibration = Field(default_factory=PlateCalibration)
    stock: PlateCalibration = Field(default_factory=PlateCalibration)
    perception: CameraConfig = Field(default_factory=CameraConfig, validate_default=True)
    executor: ExecutorConfig = Field(
        default_factory=ExecutorConfig,
        description="servo thresholds, moves, presses, defect rules and their policies",
    )
    support_arm: SupportArmConfig | None = Field(
        default=None,
        description="a second arm that holds the structure from below while a press needs it "
        "(none: a plan whose press needs a hold is refused)",
    )

    @model_validator(mode="after")
    def _hold_takes_the_press(self) -> CellConfig:
        """The pusher under a held press may take the whole press, and holds on (after a
        lapsed watchdog) until the tool has lifted off."""
        support, motion = self.support_arm, self.executor.motion
        if support is not None and support.hold_force_n < motion.press_force_n:
            raise ValueError(
                f"support_arm.hold_force_n ({support.hold_force_n:g} N) is below "
                f"executor.motion.press_force_n ({motion.press_force_n:g} N): the pusher under "
                "a held press may take the whole press"
            )
        # should the executor go mid-hold, both controllers' watchdogs lapse together: the
        # tool's press program lifts it press_backoff_mm at the press speed, and the pusher's
        # watching hold lowers it retract_after_s later, which must not be sooner
        lift_s = self.arm.press_backoff_mm / motion.press_speed_mm_s
        if support is not None and support.retract_after_s < lift_s:
            raise ValueError(
                f"support_arm.retract_after_s ({support.retract_after_s:g} s) is shorter than "
                f"the tool's lift off after a lapsed watchdog (arm.press_backoff_mm, "
                f"{self.arm.press_backoff_mm:g} mm, at executor.motion.press_speed_mm_s, "
                f"{motion.press_speed_mm_s:g} mm/s: {lift_s:.2f} s): the pusher could leave "
                "the brick under a tool still on it"
            )
        return self

    @field_validator("perception")
    @classmethod
    def _frame_size(cls, perception: CameraConfig, info: ValidationInfo) -> CameraConfig:
        """A camera asked for frames of one size measured with intrinsics of another would
        resize (or refuse) every frame: say so when the config is read, not at the peek."""
        camera = info.data.get("camera")
        if not isinstance(camera, OpenCvCameraConfig) or None in (camera.width, camera.height):
            return perception
        intr = perception.intrinsics
        if (camera.width, camera.height) != (intr.width, intr.height):
            raise ValueError(
                f"perception.intrinsics are {intr.width}x{intr.height} px but camera asks for "
                f"{camera.width}x{camera.height} px frames (camera.width, camera.height): "
                "make them the same size"
            )
        return perception


def load_cell_config(path: str | Path) -> CellConfig:
    """Read a cell config file; ``ConfigError`` with file:line:col on bad input."""
    return load_model_file(path, CellConfig)


def parse_cell_config(text: str, file: str = "<cell>") -> CellConfig:
    return load_model(text, file, CellConfig)


def dump_cell_config(config: CellConfig, path: str | Path) -> None:
    """Write ``config`` as YAML, atomically (a reader never sees half a file)."""
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp")
    text = "# eif-exec cell config\n" + yaml.safe_dump(
        config.model_dump(mode="json"), sort_keys=False
    )
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, target)
