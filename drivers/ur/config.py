"""The UR arm backend's section of a cell config (``arm: {type: ur, ...}``)."""

from __future__ import annotations

from typing import Annotated, Literal, Self

from pydantic import Field, model_validator

from drivers.fields import Host, Port, Timeout
from eif_exec.core.loading import StrictModel


class UrArmConfig(StrictModel):
    """A Universal Robots controller (e-Series subset; ``docs/protocols/ur.md``)."""

    type: Literal["ur"]
    host: Host = "127.0.0.1"
    dashboard_port: Port = 29999
    primary_port: Port = Field(
        default=30001,
        description="the primary interface: URScript out, runtime exceptions in (a controller "
        "sends its messages on the primary interface only; the secondary sends state only)",
    )
    rtde_port: Port = 30004
    timeout_s: Timeout = 2.0
    motion_timeout_s: Timeout = 60.0
    speed_mm_s: Annotated[float, Field(gt=0, le=1000)] = 100.0
    accel_mm_s2: Annotated[float, Field(gt=0, le=5000)] = 500.0
    rtde_frequency_hz: Annotated[float, Field(gt=0, le=500)] = 125.0
    # Every register defaults to the upper range (24-47, ur_rtde's use_upper_range_registers):
    # a real controller leaves 0-23 to the fieldbuses (EtherNet/IP, PROFINET, Modbus) and
    # PLCs, which may write them at any time.
    done_register: Annotated[int, Field(ge=0, le=47)] = Field(
        default=24, description="output_int_register the motion scripts write on completion"
    )
    result_register: Annotated[int, Field(ge=0, le=47)] = Field(
        default=25,
        description="output_int_register where a guarded program says why it stopped",
    )
    watchdog_register: Annotated[int, Field(ge=0, le=47)] = Field(
        default=24,
        description="input_int_register the driver increments on every RTDE package while "
        "its caller is alive (see liveness_s)",
    )
    epoch_register: Annotated[int, Field(ge=0, le=47)] = Field(
        default=25,
        description="input_int_register holding the id of the program the driver wants run "
        "(0: none); a motion program whose id it is not does not move",
    )
    watchdog_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        default=0.1,
        description="controller seconds a motion program runs without a new watchdog value "
        "before it stops (counted in control cycles of get_steptime())",
    )
    liveness_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        default=1.0,
        description="wall seconds the executor may go without a heartbeat (a motion wait, a "
        "move, a press, a poll of is_moving, Arm.heartbeat) before the driver stops changing "
        "the watchdog register, so that a hung step loop stops the arm within this plus "
        "watchdog_s",
    )
    payload_kg: Annotated[float, Field(ge=0, le=5)] | None = Field(
        default=None,
        description="the tool's mass (kg): set on the controller (set_target_payload) and read "
        "back over RTDE before every job; None: not checked",
    )
    payload_cog_mm: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0),
        description="the tool's centre of gravity (mm, flange frame), set with payload_kg",
    )
    press_backoff_mm: Annotated[float, Field(gt=0, le=10)] = Field(
        default=2.0, description="how far a press lifts when its watchdog stops it"
    )
    power_on_on_connect: bool = Field(
        default=True,
        description="connect() powers the arm on and releases the brakes if it is not running",
    )
    recovery_timeout_s: Timeout = Field(
        default=30.0,
        description="power on, brake release, protective-stop unlock (refused for 5 s)",
    )

    @model_validator(mode="after")
    def _distinct_registers(self) -> Self:
        if self.done_register == self.result_register:
            raise ValueError("done_register and result_register must differ")
        if self.watchdog_register == self.epoch_register:
            raise ValueError("watchdog_register and epoch_register must differ")
        return self
