"""The EiF camera and tool calibration, and the pixel <-> millimetre conversions.

Image frame: u to the right, v down, origin at the top-left pixel, in px. The camera looks
straight down the tool axis; at peek its optical centre is ``peek_height_mm`` above the
knob tops, so one pixel at the image centre spans ``peek_height_mm / fx`` mm there.

The tool calibration is the paper's: one reading with the tool aligned by hand gives the
pixel where an aligned target pair's midpoint appears, the yaw of that pair in the image,
and the pixel of the LED ring's reflection on a flat brick top. Offsets and tilts are
measured against those references, which removes fabrication error of the tool.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from eif_exec.core.geometry import KNOB_DIAMETER_MM
from eif_exec.core.loading import StrictModel, load_model_file
from eif_exec.core.view import TOOL_BORE_RADII, PeekView

SHIPPED_OPENING = "shipped"
"""``CameraConfig.opening_mask``'s default: the shipped tool's opening
(``perception/models/opening-640x480.png``, the simulated tool's: ``sim.eif_render``)."""

FramePolicy = Literal["resize", "stretch", "refuse"]
"""What a frame of another size than the intrinsics' gets (``perception.frames``)."""

Px = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(gt=0, le=1)]


class Intrinsics(StrictModel):
    """Pinhole intrinsics of the endoscope camera (px)."""

    width: Annotated[int, Field(ge=16, le=8192)] = 640
    height: Annotated[int, Field(ge=16, le=8192)] = 480
    fx: Positive = 830.0
    fy: Positive = 830.0
    cx: Px | None = Field(default=None, description="principal point; default: image centre")
    cy: Px | None = None

    @property
    def centre(self) -> tuple[float, float]:
        """The principal point (cx, cy)."""
        return (
            self.cx if self.cx is not None else self.width / 2,
            self.cy if self.cy is not None else self.height / 2,
        )


class ToolCalibration(StrictModel):
    """References from one hand-aligned reading (defaults: the image centre, a vertical pair)."""

    pair_midpoint_px: tuple[Px, Px] | None = Field(
        default=None, description="where an aligned target pair's midpoint appears"
    )
    yaw_deg: Annotated[float, Field(ge=-180, le=180)] = Field(
        default=90.0, description="image angle of the aligned pair's axis (90: vertical)"
    )
    reflection_px: tuple[Px, Px] | None = Field(
        default=None, description="where the LED reflection appears on a flat brick top"
    )
    bore_radii: tuple[Fraction, Fraction] = Field(
        default=TOOL_BORE_RADII,
        description="radii (u, v) of the tool bore's elliptic opening about the principal "
        "point, fractions of the image height (what the compiler counts as in view at a peek)",
    )


class KnobFit(StrictModel):
    """Weights of the paper's cost C(r) = alpha (1 - |M n C| / |M|) + beta |E_area - pi r^2|."""

    alpha: Positive = 3.5e4
    beta: Positive = 1.0
    same_side_pairs: bool = Field(
        default=True,
        description="refit a pair whose knobs took opposite sides across it from one side, "
        "so the fitted radius drops out of their difference (pair_pose with masks; off: "
        "the paper's rule, each knob from the sides facing the tool centre)",
    )
    across: Literal["chords", "near_side"] = Field(
        default="chords",
        description="a pair knob's coordinate across the pair: the middle of its chords "
        "where both their ends are the knob's own edge (perception/chords.py; the radius, "
        "and so the height, drops out), else the near side; near_side: the paper's, the "
        "trusted line plus the fitted radius",
    )


class Segmentation(StrictModel):
    """Which knob segmenter to use and its settings."""

    backend: Literal["onnx", "yolo", "classical"] = "onnx"
    model: str | None = Field(
        default=None, description="ONNX model file (default for onnx: the shipped model)"
    )
    confidence: Annotated[float, Field(gt=0, lt=1)] = 0.25
    iou: Annotated[float, Field(gt=0, lt=1)] = 0.5
    min_confidence: Annotated[float, Field(ge=0, le=1)] | None = Field(
        default=None,
        description="a pair reading is accepted (moved and pressed on) at or above this "
        "confidence (perception.quality); null: the model's own calibrated threshold (the "
        "ONNX metadata eif.min_confidence an adapted model carries), else "
        "perception.quality.DEFAULT_MIN_CONFIDENCE",
    )


class CameraConfig(StrictModel):
    """Everything perception needs to turn a frame into a measurement."""

    intrinsics: Intrinsics = Field(default_factory=Intrinsics)
    peek_height_mm: Positive = Field(default=25.0, description="camera above the knob tops at peek")
    calibration: ToolCalibration = Field(default_factory=ToolCalibration)
    knob_fit: KnobFit = Field(default_factory=KnobFit)
    segmentation: Segmentation = Field(default_factory=Segmentation)
    pitch_range: Annotated[float, Field(ge=0, lt=0.6)] = Field(
        default=0.5,
        description="a pair's stud pitch in px may differ from the peek height's by this "
        "fraction (the camera nearer or farther: z calibration, seating); its height is "
        "measured and the knobs fitted again there (0: the peek height only)",
    )
    opening_mask: str | None = Field(
        default=SHIPPED_OPENING,
        description="image file of the tool's opening at the intrinsics' size (non-zero: "
        "seen through the tool); a knob's bounding lines and chords are read only away from "
        "the tool (perception/opening.py). 'shipped': the shipped tool's opening for frames "
        "of its size (640x480, principal point at the centre), none for another camera; "
        "null: none, only the frame's border",
    )
    frames: FramePolicy = Field(
        default="resize",
        description="a frame of another size than the intrinsics': resize (same aspect only),"
        " stretch (any size), refuse (perception/frames.py)",
    )

    @property
    def pair_reference_px(self) -> tuple[float, float]:
        return self.calibration.pair_midpoint_px or self.intrinsics.centre

    @property
    def reflection_reference_px(self) -> tuple[float, float]:
        return self.calibration.reflection_px or self.intrinsics.centre

    def peek_view(self) -> PeekView:
        """What the camera sees at a peek (the frame and the bore at the knob tops), for the
        compiler's choice of the knobs a peek measures."""
        intr = self.intrinsics
        return PeekView.of_camera(
            (intr.width, intr.height),
            (intr.fx, intr.fy),
            intr.centre,
            self.peek_height_mm,
            self.calibration.bore_radii,
        )

    def mm_per_px(self, height_mm: float | None = None) -> tuple[float, float]:
        """Size of one pixel (u, v) on a plane ``height_mm`` below the camera."""
        z = self.peek_height_mm if height_mm is None else height_mm
        return (z / self.intrinsics.fx, z / self.intrinsics.fy)

    def knob_radius_px(self, height_mm: float | None = None) -> float:
        """The radius a knob top appears with at ``height_mm`` (default: the peek height)."""
        z = self.peek_height_mm if height_mm is None else height_mm
        return self.intrinsics.fx * (KNOB_DIAMETER_MM / 2) / z

    def expected_knob_area_px(self, height_mm: float | None = None) -> float:
        """E_area(z) of the paper's cost: the area of a knob top's image."""
        return math.pi * self.knob_radius_px(height_mm) ** 2


def load_camera_config(path: str | Path) -> CameraConfig:
    """Read a camera/tool YAML config; ``ConfigError`` with file:line:col on bad input."""
    return load_model_file(path, CameraConfig)
