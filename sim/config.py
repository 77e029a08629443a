"""The simulated cell's config (``eif-exec sim serve --config sim.yaml``).

Validated like every file a person writes (``extra="forbid"``, FILE:LINE:COL errors).
Ports 0 are ephemeral: the chosen ones are printed when the cell starts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from eif_exec.core.geometry import Pose
from eif_exec.core.loading import StrictModel, load_model_file
from perception.camera import CameraConfig
from sim.physics import PhysicsConfig

Port = Annotated[int, Field(ge=0, le=65535)]


class SimPorts(StrictModel):
    dashboard: Port = 0
    primary: Port = Field(default=0, description="the primary interface (30001 on a controller)")
    secondary: Port = 0
    realtime: Port = Field(
        default=0, description="URScript in, as on secondary (no realtime state streamed)"
    )
    rtde: Port = 0
    modbus: Port = 0
    camera_http: Port = 0
    pendant: Port = Field(
        default=0, description="the simulator's pendant (eif-exec sim pendant): not a UR port"
    )


class SimArmPorts(StrictModel):
    """A second simulated UR controller's ports (the support arm's)."""

    dashboard: Port = 0
    primary: Port = 0
    secondary: Port = 0
    realtime: Port = 0
    rtde: Port = 0


class SimSupportArm(StrictModel):
    """A second simulated UR with a pusher (``sim.support_arm``) that holds from below where
    a press needs it: the cell config gets a ``support_arm`` section that drives it."""

    enabled: bool = False
    base: Pose | None = Field(
        default=None,
        description="its base in the main arm's robot frame (default: facing the board from "
        "300 mm beyond the middle of its +y edge, 100 mm below its top)",
    )
    park: Pose | None = Field(
        default=None,
        description="where the pusher waits, in its own frame (default: 60 mm beyond the "
        "middle of the board's +y edge, 3 mm over the plate's top)",
    )
    ports: SimArmPorts = Field(default_factory=SimArmPorts)
    host: str | None = Field(
        default=None,
        description="the address its controller binds (default: the cell's host): a second "
        "UR has an address of its own, so on 127.0.0.2, say, it can take the standard ports "
        "beside the main arm's (ur_rtde reaches RTDE on 30004 only)",
    )


class SimCanopen(StrictModel):
    """The tool's CANopen node on python-can's in-process virtual bus."""

    enabled: bool = False
    channel: str = "eif"
    node_id: Annotated[int, Field(ge=1, le=127)] = 9


class SimConfig(StrictModel):
    version: Literal[1] = 1
    host: str = Field(default="127.0.0.1", description="address every peer binds")
    ports: SimPorts = Field(default_factory=SimPorts)
    plan: str | None = Field(
        default=None, description="a plan whose stock and existing structure fill the world"
    )
    calibration_error_mm: Annotated[float, Field(ge=0, le=20)] = 0.0
    error_direction_deg: Annotated[float, Field(ge=-360, le=360)] | None = Field(
        default=None, description="direction of the error in the robot's xy plane; default: seeded"
    )
    calibration_z_mm: Annotated[float, Field(ge=-5, le=5)] = Field(
        default=0.0, description="the plates this much higher than calibrated (mm)"
    )
    calibration_yaw_deg: Annotated[float, Field(ge=-10, le=10)] = Field(
        default=0.0, description="the plates turned this much about their origins (deg)"
    )
    seed: int = 0
    time_scale: Annotated[float, Field(gt=0, le=1000)] = Field(
        default=1.0, description="simulated seconds of motion per wall-clock second"
    )
    watchdog_wall_s: Annotated[float, Field(gt=0, le=60)] = Field(
        default=2.0,
        description="the watchdog period the cell config asks for, in the client's (wall) "
        "seconds: 2 s for a simulator sharing its client's process (SimCell's default); a "
        "real cell's 0.1 s for 'sim serve' in a process of its own (--watchdog-s 0.1)",
    )
    rtde_frequency_hz: Annotated[float, Field(gt=0, le=500)] = Field(
        default=500.0,
        description="the highest RTDE output rate a client may ask for (an e-Series: 500 Hz, "
        "what ur_rtde asks for by default)",
    )
    force_limit_n: Annotated[float, Field(gt=0)] = Field(
        default=150.0, description="pressing harder than this raises a protective stop"
    )
    tool: Literal["modbus", "canopen"] = Field(
        default="modbus", description="which tool backend the written cell config uses"
    )
    canopen: SimCanopen = Field(default_factory=SimCanopen)
    support_arm: SimSupportArm = Field(default_factory=SimSupportArm)
    jpeg_quality: Annotated[int, Field(ge=10, le=100)] = 90
    mjpeg_fps: Annotated[float, Field(gt=0, le=60)] = 10.0
    camera: CameraConfig = Field(
        default_factory=CameraConfig, description="the simulated endoscope and tool calibration"
    )
    look: Literal["default", "other-cell"] = Field(
        default="default",
        description="how the camera's frames look (sim.eif_look.LOOKS): other-cell is a cell "
        "the shipped model was not trained on (a dark bore, saturated plastic, the LED dots "
        "standing out; give it camera.peek_height_mm 21, its nearer tool)",
    )
    physics: PhysicsConfig = Field(default_factory=PhysicsConfig)
    programs_dir: str | None = Field(
        default=None,
        description="a directory the dashboard's load finds programs in (PolyScope's "
        "/programs/); a .urp there holding URScript of the simulator's subset plays",
    )


def load_sim_config(path: str | Path) -> SimConfig:
    return load_model_file(path, SimConfig)
