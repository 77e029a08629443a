"""What one frame showed, as it travels out of perception: the executor's frame events, the
live view, the recording's annotations and ``eif-exec perceive --json`` all carry this one
typed model, built once by ``Measurement.report``.

Units: image pixels (u right, v down) for points and radii, mm at the knob tops for the
offset and the measured height, degrees for yaw and tilt, milliseconds for timings.
Values are rounded (3 decimals for pixels, 5 for mm, 4 for degrees): enough for any
display, and stable in JSON.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[Finite, Finite]


class KnobCircle(BaseModel):
    """A fitted knob top: centre (u, v) and radius r, px."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    u: Finite
    v: Finite
    r: Annotated[float, Field(gt=0, allow_inf_nan=False)]


class MeasurementReport(BaseModel):
    """One frame's measurement (see the module docstring for units).

    ``error`` says why a part is missing (no pair in view, a blocked view); ``reference_px``
    is the calibrated pair midpoint the offset is measured from (the tool centre), and
    ``reflection_reference_px`` the flat-top reflection the tilt is measured from.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    image: str
    knobs: tuple[KnobCircle, ...] = ()
    pair_midpoint: Point | None = None
    yaw_deg: Finite | None = None
    offset_mm: Point | None = None
    reflection: Point | None = None
    tilt_deg: Point | None = None
    timings_ms: dict[str, float] = Field(default_factory=dict)
    error: str | None = None
    reference_px: Point | None = None
    reflection_reference_px: Point | None = None
    height_mm: Finite | None = None
    """The camera's height above the pair's knob tops, measured from the pair."""
    confidence: Annotated[float, Field(ge=0, le=1)] | None = None
    """How far the pair reading can be trusted (``perception.quality``)."""
    quality: dict[str, float] = Field(default_factory=dict)
    """The confidence's parts: residual, completeness, radius_error."""
    accepted: bool | None = None
    """The reading is confident enough for the servo to move and press on (the camera
    config's threshold, ``Perception.min_confidence``); None: no reading."""

    def cli_json(self) -> dict[str, object]:
        """The object ``eif-exec perceive --json`` prints per image (no references)."""
        return self.model_dump(mode="json", exclude={"reference_px", "reflection_reference_px"})
