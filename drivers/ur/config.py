"""The UR arm backend's section of a cell config (``arm: {type: ur, ...}``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from drivers.fields import Host, Port, Timeout
from eif_exec.core.loading import StrictModel


class UrArmConfig(StrictModel):
    """A Universal Robots controller (e-Series subset; ``docs/protocols/ur.md``)."""

    type: Literal["ur"]
    host: Host = "127.0.0.1"
    dashboard_port: Port = 29999
    secondary_port: Port = 30002
    rtde_port: Port = 30004
    timeout_s: Timeout = 2.0
    motion_timeout_s: Timeout = 60.0
    speed_mm_s: Annotated[float, Field(gt=0, le=1000)] = 100.0
    accel_mm_s2: Annotated[float, Field(gt=0, le=5000)] = 500.0
    rtde_frequency_hz: Annotated[float, Field(gt=0, le=500)] = 125.0
    done_register: Annotated[int, Field(ge=0, le=47)] = Field(
        default=0, description="output_int_register the motion scripts write on completion"
    )
    power_on_on_connect: bool = Field(
        default=True,
        description="connect() powers the arm on and releases the brakes if it is not running",
    )
    recovery_timeout_s: Timeout = Field(
        default=30.0,
        description="power on, brake release, protective-stop unlock (refused for 5 s)",
    )
