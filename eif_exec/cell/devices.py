"""Backends by ``type``: the cell config's ``type`` key names the class that plays a role,
and ``build_cell`` assembles the executor's ``Cell`` from a config.

Modules are imported only when their type is used, so a cell without CANopen never
imports ``canopen``. Simulated devices are not special: the simulated cell serves the real
protocols, and the same backends drive it.
"""

from __future__ import annotations

import importlib
from typing import Any

from drivers.base import Arm, Camera, Tool
from eif_exec.cell.config import ArmConfig, CameraSourceConfig, CellConfig, ToolConfig
from eif_exec.executor.cell import Cell
from eif_exec.executor.support import ROLE as SUPPORT_ROLE
from eif_exec.executor.support import SupportArm
from perception.pipeline import Perception

ARMS = {"ur": "drivers.ur.arm:UrArm"}
TOOLS = {"modbus": "drivers.tool.modbus:ModbusTool", "canopen": "drivers.tool.canopen:CanopenTool"}
CAMERAS = {"opencv": "drivers.camera.opencv:OpenCvCamera", "http": "drivers.camera.http:HttpCamera"}


def _build(table: dict[str, str], config: Any) -> object:
    module, _, cls = table[config.type].partition(":")
    return getattr(importlib.import_module(module), cls)(config)


def make_arm(config: ArmConfig, name: str | None = None) -> Arm:
    """The arm ``config`` describes; ``name``: the role its errors name (default ``arm``)."""
    module, _, cls = ARMS[config.type].partition(":")
    arm = getattr(importlib.import_module(module), cls)(config, name=name)
    assert isinstance(arm, Arm)
    return arm


def make_tool(config: ToolConfig) -> Tool:
    tool = _build(TOOLS, config)
    assert isinstance(tool, Tool)
    return tool


def make_camera(config: CameraSourceConfig) -> Camera:
    camera = _build(CAMERAS, config)
    assert isinstance(camera, Camera)
    return camera


def make_devices(cell: CellConfig) -> tuple[Arm, Tool, Camera]:
    """The three devices of ``cell``, not yet connected."""
    return make_arm(cell.arm), make_tool(cell.tool), make_camera(cell.camera)


def build_cell(config: CellConfig) -> Cell:
    """The executor's cell for ``config``: its devices (not yet connected), a perception
    for its camera, its plates' calibration and executor settings."""
    arm, tool, camera = make_devices(config)
    support = None
    if config.support_arm is not None:
        # the section is a SupportConfig with its driver's arm beside
        support = SupportArm(make_arm(config.support_arm.arm, SUPPORT_ROLE), config.support_arm)
    return Cell(
        name=config.name,
        arm=arm,
        tool=tool,
        camera=camera,
        perception=Perception(config.perception),
        board=config.board.pose,
        stock=config.stock.pose,
        executor=config.executor,
        device_types={
            "arm": config.arm.type,
            "tool": config.tool.type,
            "camera": config.camera.type,
            **({SUPPORT_ROLE: config.support_arm.arm.type} if config.support_arm else {}),
        },
        support=support,
    )
