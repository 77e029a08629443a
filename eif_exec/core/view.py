"""What the EiF camera sees at a peek, as the compiler needs it: the region of the knob-top
plane inside the frame and the tool's bore, and whether a pair of knobs n studs apart,
centred on the tool's axis along its knob-pair axis, lies whole in it with margin.

Plain numbers, no camera model: the plan domain knows no perception. ``perception.camera``
gives a cell's view (``CameraConfig.peek_view``); ``SHIPPED_VIEW`` is the shipped camera's.
The camera looks down the tool's axis with the tool's knob-pair axis along image v (the
default calibration); the bore's opening is an ellipse about the principal point, its radii
fractions of the image height (as ``sim.eif_render`` draws it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM

TOOL_BORE_RADII = (0.4, 0.46)
"""The shipped tool's bore opening, radii (u, v) as fractions of the image height."""
SPAN_MARGIN_MM = 2.0
"""How far inside the view a pair's knobs must stay: the servo's first frame of a peek is
the cell's calibration error off (1.5 mm in the paper's experiments, up to half the servo's
4 mm step), and the knobs must still be whole in it. (The adjacent pair at the shipped
camera has 0.25 mm, aligned: its servo lives with a knob cut by the bore, which its
reading's completeness weighs; a spanning pair is offered only where it need not.)"""
_RING_POINTS = 32


@dataclass(frozen=True, slots=True)
class PeekView:
    """The view at a peek, in mm on the knob tops' plane, about the tool's axis: ``u`` across
    the tool's knob-pair axis, ``v`` along it."""

    frame_u_mm: tuple[float, float]
    """The frame's extent along u: from the axis to the left edge, and to the right one."""
    frame_v_mm: tuple[float, float]
    """The frame's extent along v: to the top edge, and to the bottom one."""
    bore_mm: tuple[float, float]
    """The radii (u, v) of the bore's elliptic opening."""

    @classmethod
    def of_camera(
        cls,
        size_px: tuple[int, int],
        focal_px: tuple[float, float],
        centre_px: tuple[float, float],
        peek_height_mm: float,
        bore_radii: tuple[float, float] = TOOL_BORE_RADII,
    ) -> PeekView:
        """The view of a pinhole camera (``size_px`` width, height; focal lengths fx, fy;
        principal point) ``peek_height_mm`` above the knob tops, through a bore of
        ``bore_radii`` (fractions of the image height)."""
        (w, h), (fx, fy), (cx, cy) = size_px, focal_px, centre_px
        su, sv = peek_height_mm / fx, peek_height_mm / fy
        return cls(
            frame_u_mm=(cx * su, (w - cx) * su),
            frame_v_mm=(cy * sv, (h - cy) * sv),
            bore_mm=(bore_radii[0] * h * su, bore_radii[1] * h * sv),
        )

    def sees(self, u_mm: float, v_mm: float, margin_mm: float = 0.0) -> bool:
        """Whether the point lies in the frame and the bore, ``margin_mm`` inside both."""
        (left, right), (top, bottom) = self.frame_u_mm, self.frame_v_mm
        if not (-left + margin_mm <= u_mm <= right - margin_mm):
            return False
        if not (-top + margin_mm <= v_mm <= bottom - margin_mm):
            return False
        a, b = self.bore_mm[0] - margin_mm, self.bore_mm[1] - margin_mm
        return a > 0 and b > 0 and (u_mm / a) ** 2 + (v_mm / b) ** 2 <= 1.0

    def fits_pair(self, spacing_studs: int, margin_mm: float = SPAN_MARGIN_MM) -> bool:
        """Whether two knobs ``spacing_studs`` apart, their midpoint on the tool's axis and
        their line along its knob-pair axis (v), are whole in view ``margin_mm`` inside its
        edges (each knob top's rim, sampled round)."""
        half = spacing_studs * STUD_PITCH_MM / 2
        r = KNOB_DIAMETER_MM / 2
        for sign in (-1.0, 1.0):
            for i in range(_RING_POINTS):
                t = 2 * math.pi * i / _RING_POINTS
                if not self.sees(r * math.cos(t), sign * half + r * math.sin(t), margin_mm):
                    return False
        return True


SHIPPED_VIEW = PeekView.of_camera((640, 480), (830.0, 830.0), (320.0, 240.0), 25.0)
"""The shipped camera's view (``perception.camera.CameraConfig()``): 19.3 x 14.5 mm at the
25 mm peek height, the bore's opening 0.4 and 0.46 of the frame's height (5.8 x 6.7 mm). A
pair one stud apart fits; two studs apart (knob rims 10.4 mm from the axis) does not."""
