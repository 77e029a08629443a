"""The EiF tool backends' sections of a cell config (``tool: {type: modbus | canopen, ...}``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from drivers.fields import Host, Port, Timeout
from eif_exec.core.loading import StrictModel


class ModbusToolConfig(StrictModel):
    """The EiF tool over Modbus (``docs/protocols/tool-modbus.md``): TCP, or RTU framing
    over a TCP byte stream (a serial gateway), or RTU on a serial port."""

    type: Literal["modbus"]
    transport: Literal["tcp", "rtu-over-tcp", "serial"] = "tcp"
    host: Host = "127.0.0.1"
    port: Port = 502
    serial_port: str | None = Field(default=None, description="e.g. /dev/ttyUSB0 (serial)")
    baudrate: Annotated[int, Field(gt=0)] = 115200
    device_id: Annotated[int, Field(ge=0, le=247)] = 9
    timeout_s: Timeout = 1.0
    retries: Annotated[int, Field(ge=0, le=10)] = 1


class CanopenToolConfig(StrictModel):
    """The EiF tool as a CANopen node (object dictionary: the shipped EDS file)."""

    type: Literal["canopen"]
    interface: str = Field(default="virtual", description="python-can interface")
    channel: str = "eif"
    bitrate: Annotated[int, Field(gt=0)] = 500_000
    node_id: Annotated[int, Field(ge=1, le=127)] = 9
    eds: str | None = Field(default=None, description="EDS file; default: the shipped one")
    timeout_s: Timeout = 1.0
    pdo_max_age_s: Timeout = Field(
        default=0.1, description="a TPDO older than this is stale: status/force wait for the next"
    )
