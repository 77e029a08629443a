"""The one drawing of a measurement: shapes in image pixels from a ``MeasurementReport``,
and an OpenCV renderer for them.

``eif-exec perceive --annotate``, the service's live camera overlay and the recording's
``foxglove.ImageAnnotations`` all draw ``overlay(report)``, so a frame looks the same in
each: the fitted knob circles, the pair midpoint, the tool-centre crosshair and the line
from it to the midpoint, the LED reflection and its flat-top reference, and a text with the
offset and yaw (or the error, in red). Colours are RGBA in 0..1 (Foxglove's convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.report import MeasurementReport
from perception.segment.base import Image

Rgba = tuple[float, float, float, float]
Px = tuple[float, float]

KNOB: Rgba = (0.10, 0.95, 0.25, 1.0)
PAIR: Rgba = (1.0, 0.85, 0.10, 1.0)
REFERENCE: Rgba = (0.10, 0.85, 1.0, 1.0)
REFLECTION: Rgba = (1.0, 0.25, 0.95, 1.0)
ERROR: Rgba = (1.0, 0.25, 0.25, 1.0)
TEXT: Rgba = (1.0, 1.0, 1.0, 1.0)
TEXT_BACKGROUND: Rgba = (0.0, 0.0, 0.0, 0.55)


@dataclass(frozen=True, slots=True)
class Circle:
    centre: Px
    radius: float
    colour: Rgba
    thickness: float = 2.0
    fill: Rgba | None = None


@dataclass(frozen=True, slots=True)
class Dot:
    centre: Px
    diameter: float
    colour: Rgba


@dataclass(frozen=True, slots=True)
class Cross:
    centre: Px
    half: float
    colour: Rgba


@dataclass(frozen=True, slots=True)
class Polyline:
    points: tuple[Px, ...]
    colour: Rgba
    thickness: float = 1.0


@dataclass(frozen=True, slots=True)
class Text:
    at: Px
    text: str
    colour: Rgba
    size_px: float = 16.0
    background: Rgba = TEXT_BACKGROUND


Shape = Circle | Dot | Cross | Polyline | Text


def overlay(report: MeasurementReport) -> list[Shape]:
    """The drawing of ``report``, in drawing order (see the module docstring)."""
    shapes: list[Shape] = [Circle((k.u, k.v), k.r, KNOB) for k in report.knobs]
    mid, ref = report.pair_midpoint, report.reference_px
    if mid is not None:
        shapes.append(Dot(mid, 8.0, PAIR))
    if ref is not None:
        shapes.append(Cross(ref, 12.0, REFERENCE))
        if mid is not None:
            shapes.append(Polyline((ref, mid), PAIR))
    if report.reflection is not None:
        shapes.append(Circle(report.reflection, 5.0, REFLECTION, fill=(*REFLECTION[:3], 0.3)))
    if report.reflection_reference_px is not None:
        shapes.append(Cross(report.reflection_reference_px, 6.0, REFLECTION))
    if report.error:
        shapes.append(Text((8.0, 24.0), report.error, ERROR))
    elif report.offset_mm is not None:
        dx, dy = report.offset_mm
        text = f"dx {dx:+.3f} mm  dy {dy:+.3f} mm"
        if report.yaw_deg is not None:
            text += f"  yaw {report.yaw_deg:+.2f} deg"
        shapes.append(Text((8.0, 24.0), text, TEXT))
    return shapes


def _bgr(c: Rgba) -> tuple[int, int, int]:
    return (round(c[2] * 255), round(c[1] * 255), round(c[0] * 255))


def _px(p: Px) -> tuple[int, int]:
    return (round(p[0]), round(p[1]))


def _blend(image: Image, drawn: Image, alpha: float) -> None:
    cv2.addWeighted(drawn, alpha, image, 1.0 - alpha, 0.0, dst=image)


def draw(image: Image, shapes: list[Shape]) -> Image:
    """``image`` (BGR) with ``shapes`` drawn on a copy; shapes off the image are clipped."""
    out = image.copy()
    for s in shapes:
        if isinstance(s, Circle):
            if s.fill is not None:
                layer = out.copy()
                cv2.circle(layer, _px(s.centre), round(s.radius), _bgr(s.fill), -1, cv2.LINE_AA)
                _blend(out, layer, s.fill[3])
            thickness = max(1, round(s.thickness))
            cv2.circle(out, _px(s.centre), round(s.radius), _bgr(s.colour), thickness, cv2.LINE_AA)
        elif isinstance(s, Dot):
            cv2.circle(out, _px(s.centre), round(s.diameter / 2), _bgr(s.colour), -1, cv2.LINE_AA)
        elif isinstance(s, Cross):
            u, v = s.centre
            for a, b in (((u - s.half, v), (u + s.half, v)), ((u, v - s.half), (u, v + s.half))):
                cv2.line(out, _px(a), _px(b), _bgr(s.colour), 1, cv2.LINE_AA)
        elif isinstance(s, Polyline):
            pts = np.array([_px(p) for p in s.points], np.int32).reshape(-1, 1, 2)
            thickness = max(1, round(s.thickness))
            cv2.polylines(out, [pts], False, _bgr(s.colour), thickness, cv2.LINE_AA)
        else:
            scale = s.size_px / 32.0
            (w, h), base = cv2.getTextSize(s.text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
            x, y = _px(s.at)
            layer = out.copy()
            corners = (x - 4, y - h - 4), (x + w + 4, y + base + 2)
            cv2.rectangle(layer, *corners, _bgr(s.background), -1)
            _blend(out, layer, s.background[3])
            cv2.putText(
                out, s.text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, _bgr(s.colour), 1, cv2.LINE_AA
            )
    return out
