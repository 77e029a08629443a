"""Field types the backends' configs share: TCP ports, host names, timeouts."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

Port = Annotated[int, Field(ge=0, le=65535)]
Timeout = Annotated[float, Field(gt=0, le=3600, description="seconds")]
Host = Annotated[str, Field(min_length=1, max_length=253)]
