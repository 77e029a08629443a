"""The camera backends' sections of a cell config (``camera: {type: opencv | http, ...}``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from drivers.fields import Timeout
from eif_exec.core.loading import StrictModel


class OpenCvCameraConfig(StrictModel):
    """An OpenCV ``VideoCapture`` source: a UVC device index, a URL or a video/image file."""

    type: Literal["opencv"]
    source: int | str = 0
    width: Annotated[int, Field(ge=16, le=8192)] | None = Field(
        default=None, description="pixels: asked of a device; other frame sizes are resized"
    )
    height: Annotated[int, Field(ge=16, le=8192)] | None = Field(
        default=None, description="pixels: asked of a device; other frame sizes are resized"
    )
    timeout_s: Timeout = 2.0
    loop: bool = Field(
        default=False, description="a video file starts again at its end instead of failing"
    )
    latency_s: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.0,
        description="seconds from exposure to the driver handing the frame over (live sources);"
        " subtracted from the frame's timestamp",
    )


class HttpCameraConfig(StrictModel):
    """A camera that serves one JPEG per GET (the simulated cell's ``/snapshot.jpg``)."""

    type: Literal["http"]
    url: Annotated[str, Field(pattern=r"^https?://")] = "http://127.0.0.1:8080/snapshot.jpg"
    timeout_s: Timeout = 2.0
    connect_timeout_s: Timeout = Field(
        default=1.0, description="seconds to open the TCP connection (capped at the call's)"
    )
