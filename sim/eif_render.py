"""A fast synthetic EiF camera: renders a scene as the endoscope sees it, with ground truth.

Frames and the projection are those of ``sim.eif_scene`` (yaw 0: image +u = board +x,
image +v = board -y). The renderer is a painter's rasteriser on top of OpenCV polygon fills:

1. Deferred buffers: every surface (plate, brick walls, brick tops, knob side walls, knob tops)
   is projected exactly (3-D corners and 32-point circles through the pinhole) and filled,
   lowest layer first, into an albedo image, a camera-frame normal image and an owner map
   (``0`` walls and background, ``1..K`` knob tops, ``SURFACE_CODE + s`` flat tops, s = 0 the
   plate, s = i + 1 brick i). Later fills occlude earlier ones.
2. Shading: the LED ring sits at the camera, so a pixel's brightness is its albedo times
   ``AMBIENT + DIFFUSE * (n . l)`` with l the ray back to the camera, times a cached beam and
   distance fall-off; vertical walls face the rays at grazing angles and come out dark. Knob
   tops carry an embossed "LEGO" relief; knobs cast soft shadows on the surface around them.
3. LED reflection: the ring of LEDs mirrored in each flat top gives a ring of bright dots
   centred where that top's normal points at the camera (``f * tan(theta)`` from the principal
   point for a top tilted by theta, the paper's eq. 2), drawn only where that top is visible.
4. The tool: a lit grey-white bore and interface parts (a rib, a tooth between the knobs,
   four corner bumps) occlude the periphery; then the LED colour (``sim.eif_look.Look``),
   lens blur, vignetting, exposure gain and
   seeded sensor noise.

The ground truth masks are of knob tops as the owner map has them after the tool occlusion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray

from eif_exec.core.bricks import Cell
from eif_exec.core.geometry import KNOB_DIAMETER_MM, KNOB_HEIGHT_MM, STUD_PITCH_MM
from perception.camera import CameraConfig, Intrinsics
from sim.eif_look import Look
from sim.eif_scene import (
    CameraPose,
    EifScene,
    FloatArray,
    SceneBrick,
    ToolView,
    camera_pose,
    image_angle_deg,
)

F32 = NDArray[np.float32]
Mask = NDArray[np.bool_]
Px = tuple[float, float]

SURFACE_CODE = 1_000_000
KNOB_RADIUS_MM = KNOB_DIAMETER_MM / 2
CIRCLE_POINTS = 32
SUBPIXEL_SHIFT = 4
MIN_VISIBLE_PX = 20

AMBIENT = 0.10
DIFFUSE = 0.95
REFERENCE_DEPTH_MM = 26.7
DEPTH_FALLOFF_EXP = 2.0
TABLE_BGR = (25.0, 25.0, 28.0)

KNOB_EDGE_DARKEN = 0.6
KNOB_EDGE_PX = 3
LOGO_RELIEF = 0.22
LOGO_HALF_MM = 1.7
LOGO_SPRITE_PX = 96
SHADOW_STRENGTH = 0.45
SHADOW_GROW = 1.12
SHADOW_SHIFT_MM = 0.25
SHADOW_BOX_PX = 9

LED_COUNT = 8
LED_RING_RADIUS_MM = 2.6
LED_DOT_RADIUS_MM = 0.4
LED_GAIN = 330.0
LED_DOT_SIGMA_PX = 2.0
GLARE_GAIN = 70.0
GLARE_SIGMA_SCALE = 1.3
SPECULAR_BGR = np.array([1.0, 0.97, 1.0], dtype=np.float32)

BORE_RADII = (0.4, 0.46)
"""Radii (u, v) of the bore's elliptic opening, and the interface parts' placement below, as
fractions of the image height: the opening is a slot along v, the aligned pair's axis."""
RIB_RADII = (0.36, 0.41)
RIB_HALF_ANGLE_DEG = 38.0
TOOTH_TIP = 0.12
TOOTH_TIP_HALF = 0.03
TOOTH_SLOPE = 0.7
TOOTH_KNOB_CLEARANCE = 0.19
TOOTH_KNOB_OFFSET = 0.277
BUMP_OFFSET = (0.25, 0.29)
BUMP_RADIUS = 0.045
PART_SHADE = 0.9
PART_SHADE_RAMP = 0.25
RIM_WIDTH_PX = 4.0
BORE_DARK = 120.0
BORE_BRIGHT = 290.0
BORE_RAMP = 0.3
RIM_GAIN = 35.0
PART_GREY = 215.0
TOOL_TINT = np.array([1.0, 0.95, 0.9], dtype=np.float32)
TOOL_EDGE_SIGMA_PX = 2.0

LENS_SIGMA_PX = 2.8
VIGNETTE = 0.25
SIDE_LIGHT = 0.12
NOISE_DN = 2.5
NOISE_BANK_SEED = 20250115
_NEGATIVE_SUM = np.full((1, 3), -1.0, np.float32)


@dataclass(frozen=True)
class KnobTruth:
    """One visible knob: its top circle in the image and what it belongs to."""

    brick: int | None
    """Index into ``scene.bricks``; None for a knob of the plate."""
    stud: Cell
    centre_px: Px
    radius_px: float
    mask: Mask
    visible_fraction: float
    """Visible mask area over the whole projected top's area (1: unoccluded)."""


@dataclass(frozen=True)
class TargetPair:
    """The knob pair nearest the principal point (both knobs visible, same brick)."""

    brick: int
    studs: tuple[Cell, Cell]
    knobs: tuple[int, int]
    """Indices into ``RenderedFrame.knobs``."""
    midpoint_px: Px
    angle_deg: float


@dataclass(frozen=True)
class Reflection:
    centre_px: Px
    brick: int | None
    """The brick whose top mirrors the LED ring; None for the plate."""


@dataclass(frozen=True)
class RenderedFrame:
    image: NDArray[np.uint8]
    knobs: tuple[KnobTruth, ...]
    target: TargetPair | None
    reflection: Reflection | None
    opening: Mask
    """Pixels not occluded by the tool."""


@dataclass(frozen=True)
class _Optics:
    """Per-camera constants: unit pixel rays, light fall-off, the tool layer, a noise bank."""

    rays: F32
    illumination: F32
    """Beam fall-off times vignetting times the opening's (soft) transparency."""
    tool_bgr: F32
    """The tool's lit colour, premultiplied by its coverage and the vignetting."""
    opening: Mask
    noise: NDArray[np.int16]
    """Sensor noise twice the frame's size; a seed picks a window of it."""


class _Canvas:
    """The deferred buffers and the painter's fill."""

    def __init__(self, intr: Intrinsics) -> None:
        h, w = intr.height, intr.width
        self.albedo = np.empty((h, w, 3), np.float32)
        self.albedo[:] = TABLE_BGR
        self.normal = np.zeros((h, w, 3), np.float32)
        self.normal[..., 2] = -1.0
        self.owner = np.zeros((h, w), np.int32)
        self.shadow = np.zeros((h, w), np.float32)
        self.shape = (h, w)

    def fill(
        self, poly_px: FloatArray, bgr: FloatArray, normal: FloatArray, code: int, shade: float
    ) -> None:
        pts = np.round(poly_px * (1 << SUBPIXEL_SHIFT)).astype(np.int32)
        args = {"lineType": cv2.LINE_8, "shift": SUBPIXEL_SHIFT}
        cv2.fillConvexPoly(self.albedo, pts, bgr.tolist(), **args)
        cv2.fillConvexPoly(self.normal, pts, normal.tolist(), **args)
        cv2.fillConvexPoly(self.owner, pts, code, **args)
        cv2.fillConvexPoly(self.shadow, pts, shade, **args)

    def outline(self, poly_px: FloatArray, bgr: FloatArray) -> None:
        pts = np.round(poly_px * (1 << SUBPIXEL_SHIFT)).astype(np.int32)
        cv2.polylines(self.albedo, [pts], True, bgr.tolist(), KNOB_EDGE_PX, cv2.LINE_8, 4)


@dataclass
class _Knob:
    brick: int | None
    stud: Cell
    centre_px: Px
    radius_px: float
    bbox: tuple[int, int, int, int]
    area_px: float


@dataclass(frozen=True)
class _Surface:
    """A flat top that mirrors the LED ring."""

    index: int
    point_mm: FloatArray
    normal: FloatArray


class _Renderer:
    def __init__(self, scene: EifScene, view: ToolView, camera: CameraConfig) -> None:
        self.scene = scene
        self.intr = camera.intrinsics
        self.pose: CameraPose = camera_pose(scene, view)
        self.canvas = _Canvas(self.intr)
        self.knobs: list[_Knob] = []
        self.circle = np.stack(
            [np.cos(a := np.linspace(0, 2 * np.pi, CIRCLE_POINTS, endpoint=False)), np.sin(a)], 1
        )

    def project(self, points_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixels (N x 2) and depths (N) of board points (N x 3)."""
        cam = self.pose.to_camera(points_mm)
        cx, cy = self.intr.centre
        depth = cam[:, 2]
        uv = np.stack(
            [cx + self.intr.fx * cam[:, 0] / depth, cy + self.intr.fy * cam[:, 1] / depth]
        )
        return uv.T, depth

    def face_colour(self, bgr: tuple[int, int, int], depth_mm: float) -> FloatArray:
        gain = float((REFERENCE_DEPTH_MM / depth_mm) ** DEPTH_FALLOFF_EXP)
        colour: FloatArray = np.array(bgr, float) * gain
        return colour

    def wall_normal(self, centre_mm: FloatArray) -> FloatArray:
        """Camera-frame normal of a vertical wall facing the optical axis."""
        d = self.pose.centre_mm[:2] - centre_mm[:2]
        n = np.array([*(d / max(float(np.linalg.norm(d)), 1e-9)), 0.0])
        normal: FloatArray = self.pose.direction_to_camera(n[None])[0]
        return normal

    def draw_plate(self) -> None:
        cols, rows = self.scene.plate_studs
        corners = np.array(
            [(0, 0, 0), (cols, 0, 0), (cols, rows, 0), (0, rows, 0)], float
        ) * np.array([STUD_PITCH_MM, STUD_PITCH_MM, 1.0])
        depth = float(self.pose.centre_mm[2])
        up = self.pose.direction_to_camera(np.array([[0.0, 0.0, 1.0]]))[0]
        uv, _ = self.project(corners)
        self.canvas.fill(uv, self.face_colour(self.scene.plate_colour, depth), up, SURFACE_CODE, 0)
        reach = self.view_reach_mm(depth)
        i0, j0 = (math.floor((c - reach) / STUD_PITCH_MM) for c in self.pose.centre_mm[:2])
        i1, j1 = (math.ceil((c + reach) / STUD_PITCH_MM) for c in self.pose.centre_mm[:2])
        studs = [
            (i, j)
            for i in range(max(i0, 0), min(i1, cols))
            for j in range(max(j0, 0), min(j1, rows))
            if not self.scene.covered(1, (i, j))
        ]
        if studs:
            centres = (np.array(studs, float) + 0.5) * STUD_PITCH_MM
            base = np.column_stack([centres, np.zeros(len(studs))])
            self.draw_knobs(None, studs, base, np.eye(3), self.scene.plate_colour)

    def view_reach_mm(self, depth_mm: float) -> float:
        half_diag = math.hypot(self.intr.width, self.intr.height) / 2
        return half_diag / self.intr.fx * depth_mm + STUD_PITCH_MM

    def draw_brick(self, index: int, brick: SceneBrick) -> None:
        corners = brick.corners_mm()
        uv, depth = self.project(corners)
        if np.any(depth <= 0):
            return
        colour = self.face_colour(brick.colour, float(depth[:4].mean()))
        hull = cv2.convexHull(uv.astype(np.float32))[:, 0, :].astype(float)
        self.canvas.fill(hull, colour, self.wall_normal(brick.pivot_mm()), 0, 0)
        top_normal = self.pose.direction_to_camera(brick.normal()[None])[0]
        self.canvas.fill(uv[:4], colour, top_normal, SURFACE_CODE + index + 1, 0)
        studs = brick.footprint()
        offsets = brick.stud_offsets_mm()
        keep = [k for k, s in enumerate(studs) if not self.scene.covered(brick.layer + 1, s)]
        if keep:
            local = np.column_stack([offsets[keep], np.zeros(len(keep))])
            base = brick.to_board(local)
            chosen = [studs[k] for k in keep]
            self.draw_knobs(index, chosen, base, brick.rotation(), brick.colour)

    def draw_knobs(
        self,
        brick: int | None,
        studs: list[Cell],
        base_mm: FloatArray,
        rotation: FloatArray,
        bgr: tuple[int, int, int],
    ) -> None:
        """Shadows, then side walls and tops of knobs standing at ``base_mm`` (N x 3)."""
        ring = np.column_stack([self.circle * KNOB_RADIUS_MM, np.zeros(CIRCLE_POINTS)])
        ring_board = ring @ rotation.T
        lift = rotation[:, 2] * KNOB_HEIGHT_MM
        top_normal = self.pose.direction_to_camera(rotation[:, 2][None])[0]
        logo_axis = rotation[:, 0] if brick is None else self.logo_axis(brick, rotation)
        drawn: list[tuple[Cell, FloatArray, FloatArray, FloatArray]] = []
        for stud, base in zip(studs, base_mm, strict=True):
            top_uv, top_depth = self.project(base + lift + ring_board)
            if np.all(top_depth > 0) and self.in_opening(top_uv):
                drawn.append((stud, base, top_uv, top_depth))
                self.draw_shadow(base, ring_board)
        for stud, base, top_uv, top_depth in drawn:
            base_uv, _ = self.project(base + ring_board)
            self.knobs.append(self.knob_record(brick, stud, base + lift, top_uv))
            code = len(self.knobs)
            colour = self.face_colour(bgr, float(top_depth.mean()))
            side = cv2.convexHull(np.vstack([top_uv, base_uv]).astype(np.float32))[:, 0, :]
            self.canvas.fill(side.astype(float), colour, self.wall_normal(base), 0, 0)
            self.canvas.fill(top_uv, colour, top_normal, code, 0)
            self.draw_logo(code, base + lift, logo_axis, rotation[:, 2])
            self.canvas.outline(top_uv, colour * KNOB_EDGE_DARKEN)

    def logo_axis(self, brick: int, rotation: FloatArray) -> FloatArray:
        """The logo reads along the brick's short side (board x at rot 0)."""
        axis = 0 if self.scene.bricks[brick].rot == 0 else 1
        return rotation[:, axis]

    def in_opening(self, uv: FloatArray) -> bool:
        """Whether a projected outline may show through the tool's bore at all."""
        cx, cy = self.intr.centre
        near = np.hypot(uv[:, 0] - cx, uv[:, 1] - cy).min()
        return bool(near < max(BORE_RADII) * self.intr.height)

    def draw_shadow(self, base: FloatArray, ring_board: FloatArray) -> None:
        """A knob's soft shadow: its base circle grown and pushed away from the optical axis."""
        away = base[:2] - self.pose.centre_mm[:2]
        shift = away / max(float(np.linalg.norm(away)), 1e-9) * SHADOW_SHIFT_MM
        uv, _ = self.project(base + ring_board * SHADOW_GROW + np.array([*shift, 0.0]))
        pts = np.round(uv * (1 << SUBPIXEL_SHIFT)).astype(np.int32)
        cv2.fillConvexPoly(self.canvas.shadow, pts, 1.0, cv2.LINE_8, SUBPIXEL_SHIFT)

    def knob_record(
        self, brick: int | None, stud: Cell, top_mm: FloatArray, top_uv: FloatArray
    ) -> _Knob:
        centre_uv, depth = self.project(top_mm[None])
        h, w = self.canvas.shape
        lo = np.clip(np.floor(top_uv.min(0)).astype(int) - 1, 0, [w, h])
        hi = np.clip(np.ceil(top_uv.max(0)).astype(int) + 2, 0, [w, h])
        return _Knob(
            brick=brick,
            stud=stud,
            centre_px=(float(centre_uv[0, 0]), float(centre_uv[0, 1])),
            radius_px=self.intr.fx * KNOB_RADIUS_MM / float(depth[0]),
            bbox=(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])),
            area_px=float(cv2.contourArea(top_uv.astype(np.float32))),
        )

    def draw_logo(self, code: int, centre: FloatArray, axis: FloatArray, up: FloatArray) -> None:
        """Emboss the logo sprite onto the knob top just drawn (where it is still visible)."""
        knob = self.knobs[code - 1]
        x0, y0, x1, y1 = knob.bbox
        if x1 <= x0 or y1 <= y0:
            return
        across = np.cross(up, axis)
        half = LOGO_SPRITE_PX / 2
        src = np.array([[0, half], [LOGO_SPRITE_PX, half], [half, 0]], np.float32)
        pts = np.array([centre - axis * LOGO_HALF_MM, centre + axis * LOGO_HALF_MM])
        pts = np.vstack([pts, centre + across * LOGO_HALF_MM])
        dst, _ = self.project(pts)
        m = cv2.getAffineTransform(src, (dst - [x0, y0]).astype(np.float32))
        relief = cv2.warpAffine(_logo_sprite(), m, (x1 - x0, y1 - y0))
        mine = self.canvas.owner[y0:y1, x0:x1] == code
        self.canvas.albedo[y0:y1, x0:x1] *= (1.0 + LOGO_RELIEF * relief * mine)[..., None]

    def surfaces(self) -> list[_Surface]:
        """Flat tops, highest first, then the plate."""
        order = sorted(range(len(self.scene.bricks)), key=lambda i: -self.scene.bricks[i].layer)
        tops = [
            _Surface(i + 1, self.scene.bricks[i].pivot_mm(), self.scene.bricks[i].normal())
            for i in order
        ]
        return [*tops, _Surface(0, np.zeros(3), np.array([0.0, 0.0, 1.0]))]

    def mirrored(self, points: FloatArray, surface: _Surface) -> FloatArray:
        dist = (points - surface.point_mm) @ surface.normal
        return points - 2 * dist[:, None] * surface.normal

    def reflections(
        self, opening: Mask
    ) -> tuple[list[tuple[_Surface, FloatArray]], Reflection | None]:
        """Per flat top, the ring's image (centre first); the first visible centre is the truth."""
        angles = np.arange(LED_COUNT) * (2 * np.pi / LED_COUNT)
        axes = self.pose.axes
        leds = self.pose.centre_mm + LED_RING_RADIUS_MM * (
            np.cos(angles)[:, None] * axes[0] + np.sin(angles)[:, None] * axes[1]
        )
        points = np.vstack([self.pose.centre_mm[None], leds])
        rings: list[tuple[_Surface, FloatArray]] = []
        truth: Reflection | None = None
        h, w = self.canvas.shape
        for surface in self.surfaces():
            images = self.mirrored(points, surface)
            uv, depth = self.project(images)
            if np.any(depth <= 0):
                continue
            rings.append((surface, np.column_stack([uv, depth])))
            u, v = (round(float(c)) for c in uv[0])
            seen = truth is None and 0 <= u < w and 0 <= v < h and opening[v, u]
            if seen and self.canvas.owner[v, u] == SURFACE_CODE + surface.index:
                brick = None if surface.index == 0 else surface.index - 1
                truth = Reflection((float(uv[0, 0]), float(uv[0, 1])), brick)
        return rings, truth


@cache
def _logo_sprite() -> F32:
    """A signed emboss of the word LEGO: +1 lit edges, -1 shaded edges, 0 elsewhere."""
    size = LOGO_SPRITE_PX
    glyphs = np.zeros((size, size), np.uint8)
    font = cv2.FONT_HERSHEY_TRIPLEX
    scale = 1.05
    (tw, th), _ = cv2.getTextSize("LEGO", font, scale, 3)
    org = ((size - tw) // 2, (size + th) // 2)
    cv2.putText(glyphs, "LEGO", org, font, scale, 255, 3, cv2.LINE_AA)
    shear = np.array([[1, -0.25, 0.12 * size], [0, 1, 0]], np.float32)
    text = np.asarray(cv2.warpAffine(glyphs.astype(np.float32) / 255, shear, (size, size)))
    relief: F32 = np.roll(text, (-2, -2), (0, 1)) - np.roll(text, (2, 2), (0, 1))
    return relief


def _tool_shapes(h: int, w: int, cx: float, cy: float) -> tuple[Mask, Mask, F32]:
    """The bore (outside the opening), the interface parts, and the distance past the bore."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    du, dv = (u - cx) / h, (v - cy) / h
    r = np.hypot(du, dv)
    ellipse = np.hypot(du / BORE_RADII[0], dv / BORE_RADII[1])
    bore = ellipse > 1.0
    ang = np.degrees(np.arctan2(dv, -du))
    rib = (r > RIB_RADII[0]) & (r < RIB_RADII[1]) & (np.abs(ang) < RIB_HALF_ANGLE_DEG)
    off = TOOTH_KNOB_OFFSET
    clear = (np.hypot(du, dv - off) > TOOTH_KNOB_CLEARANCE) & (
        np.hypot(du, dv + off) > TOOTH_KNOB_CLEARANCE
    )
    wedge = np.abs(dv) < TOOTH_TIP_HALF + (du - TOOTH_TIP) * TOOTH_SLOPE
    tooth = (du > TOOTH_TIP) & wedge & clear
    bx, by = BUMP_OFFSET
    bumps = np.zeros_like(bore)
    for sx in (-1, 1):
        for sy in (-1, 1):
            bumps |= np.hypot(du - sx * bx, dv - sy * by) < BUMP_RADIUS
    return bore, rib | tooth | bumps, (ellipse - 1.0) * min(BORE_RADII) * h


@cache
def _optics(intr: Intrinsics) -> _Optics:
    h, w = intr.height, intr.width
    cx, cy = intr.centre
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    rays = np.dstack([(u - cx) / intr.fx, (v - cy) / intr.fy, np.ones_like(u)])
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    rn = np.hypot(u - cx, v - cy) / math.hypot(w / 2, h / 2)
    vignette = 1.0 - VIGNETTE * rn**2
    bore, parts, past = _tool_shapes(h, w, cx, cy)
    ramp = np.clip(past / (BORE_RAMP * h), 0, 1)
    bore_grey = BORE_DARK + (BORE_BRIGHT - BORE_DARK) * np.sqrt(ramp)
    bore_grey += RIM_GAIN * np.exp(-((past / RIM_WIDTH_PX) ** 2))
    grey = np.where(parts & ~bore, PART_GREY * (PART_SHADE + PART_SHADE_RAMP * rn), bore_grey)
    alpha = cv2.GaussianBlur((bore | parts).astype(np.float32), (0, 0), TOOL_EDGE_SIGMA_PX)
    tool_bgr = (grey * alpha * vignette)[..., None] * TOOL_TINT
    beam = rays[..., 2] ** 2 * (1.0 + SIDE_LIGHT * (cx - u) / w)
    noise = np.random.default_rng(NOISE_BANK_SEED).standard_normal((2 * h, 2 * w)) * NOISE_DN
    return _Optics(
        rays=rays,
        illumination=(beam * vignette * (1.0 - alpha)).astype(np.float32),
        tool_bgr=tool_bgr.astype(np.float32),
        opening=alpha < 0.5,
        noise=np.round(noise).astype(np.int16),
    )


def _shade(canvas: _Canvas, optics: _Optics, look: Look) -> F32:
    """Lit colour of the deferred buffers, vignetted and faded under the tool."""
    n_dot_l = cv2.transform(cv2.multiply(canvas.normal, optics.rays), _NEGATIVE_SUM)
    np.clip(n_dot_l, 0.0, 1.0, out=n_dot_l)
    ambient = AMBIENT if look.ambient == 1.0 else AMBIENT * look.ambient
    light = (ambient + DIFFUSE * n_dot_l) * optics.illumination
    size = (SHADOW_BOX_PX, SHADOW_BOX_PX)
    shadow = cv2.blur(cv2.blur(canvas.shadow, size), size)
    light *= 1.0 - SHADOW_STRENGTH * shadow
    lit: F32 = np.asarray(cv2.multiply(canvas.albedo, cv2.merge([light, light, light])))
    if look.saturation != 1.0:
        grey = lit.mean(axis=2, keepdims=True)
        lit = np.maximum(grey + (lit - grey) * np.float32(look.saturation), 0).astype(np.float32)
    return lit


def _add_rings(
    image: F32,
    owner: NDArray[np.int32],
    rings: list[tuple[_Surface, FloatArray]],
    optics: _Optics,
    fx: float,
    gloss: float = 1.0,
    dot_gain: float = 1.0,
) -> None:
    """Bright LED dots and a soft glare, each only on the surface that mirrors them
    (their gains times ``gloss``)."""
    h, w = owner.shape
    for surface, ring in rings:
        centre, leds = ring[0], ring[1:]
        spread = float(np.abs(leds[:, :2] - centre[:2]).max())
        sigma = max(spread * GLARE_SIGMA_SCALE, 1.0)
        margin = 3 * sigma
        x0, y0 = (max(int(c - margin), 0) for c in centre[:2])
        x1, y1 = min(int(centre[0] + margin) + 1, w), min(int(centre[1] + margin) + 1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        dots = np.zeros((y1 - y0, x1 - x0), np.float32)
        for u, v, depth in leds:
            r = fx * LED_DOT_RADIUS_MM / depth
            centre_q = (round((u - x0) * 16), round((v - y0) * 16))
            cv2.circle(dots, centre_q, round(r * 16), 1.0, -1, cv2.LINE_AA, 4)
        dots = cv2.GaussianBlur(dots, (0, 0), LED_DOT_SIGMA_PX)
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        glare = np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * sigma**2))
        mine = owner[y0:y1, x0:x1] == SURFACE_CODE + surface.index
        led = LED_GAIN if dot_gain == 1.0 else LED_GAIN * dot_gain
        spec = (led * dots + GLARE_GAIN * glare) * mine * optics.illumination[y0:y1, x0:x1]
        if gloss != 1.0:
            spec *= gloss
        image[y0:y1, x0:x1] += spec[..., None] * SPECULAR_BGR


def _finish(lit: F32, optics: _Optics, view: ToolView, look: Look) -> NDArray[np.uint8]:
    """Tool composite, the LED's colour, exposure gain, lens blur and sensor noise (a
    seeded window of the bank)."""
    lit += optics.tool_bgr if look.bore == 1.0 else optics.tool_bgr * np.float32(look.bore)
    if look.led_bgr != (1.0, 1.0, 1.0):
        lit *= np.array(look.led_bgr, np.float32)
    exposed = cv2.convertScaleAbs(lit, alpha=view.exposure)
    blurred = cv2.GaussianBlur(exposed, (0, 0), LENS_SIGMA_PX)
    h, w = blurred.shape[:2]
    rng = np.random.default_rng(view.seed)
    dy, dx = int(rng.integers(h)), int(rng.integers(w))
    noise = optics.noise[dy : dy + h, dx : dx + w]
    noisy = cv2.add(blurred, cv2.merge([noise, noise, noise]), dtype=cv2.CV_8U)
    return np.asarray(noisy, np.uint8)


def _truth_knobs(knobs: list[_Knob], owner: NDArray[np.int32]) -> tuple[KnobTruth, ...]:
    h, w = owner.shape
    out: list[KnobTruth] = []
    for code, k in enumerate(knobs, start=1):
        x0, y0, x1, y1 = k.bbox
        roi = owner[y0:y1, x0:x1] == code
        count = int(roi.sum())
        if count < MIN_VISIBLE_PX:
            continue
        mask = np.zeros((h, w), bool)
        mask[y0:y1, x0:x1] = roi
        fraction = min(count / max(k.area_px, 1.0), 1.0)
        out.append(KnobTruth(k.brick, k.stud, k.centre_px, k.radius_px, mask, fraction))
    return tuple(out)


def _target(scene: EifScene, knobs: tuple[KnobTruth, ...], centre: Px) -> TargetPair | None:
    index = {(k.brick, k.stud): i for i, k in enumerate(knobs)}
    best: tuple[float, TargetPair] | None = None
    for b, brick in enumerate(scene.bricks):
        for s1, s2 in brick.knob_pairs():
            i1, i2 = index.get((b, s1)), index.get((b, s2))
            if i1 is None or i2 is None:
                continue
            p1, p2 = knobs[i1].centre_px, knobs[i2].centre_px
            mid = ((p1[0] + p2[0]) / 2, (p1[1] + p2[1]) / 2)
            dist = math.hypot(mid[0] - centre[0], mid[1] - centre[1])
            if best is None or dist < best[0]:
                pair = TargetPair(b, (s1, s2), (i1, i2), mid, image_angle_deg(p1, p2))
                best = (dist, pair)
    return None if best is None else best[1]


def simulated_opening(camera: CameraConfig) -> Mask:
    """The simulated tool's opening at ``camera``'s size (True: the scene shows through):
    what a cell's opening-mask calibration gives (``CameraConfig.opening_mask``)."""
    return _optics(camera.intrinsics).opening


def render(
    scene: EifScene, view: ToolView, camera: CameraConfig, look: Look | None = None
) -> RenderedFrame:
    """The EiF camera's frame of ``scene`` from ``view``, with its ground truth, in
    ``look`` (default ``Look()``, the renderer's own: bit-identical to rendering without
    one)."""
    look = Look() if look is None else look
    optics = _optics(camera.intrinsics)
    r = _Renderer(scene, view, camera)
    r.draw_plate()
    for i in sorted(range(len(scene.bricks)), key=lambda i: scene.bricks[i].layer):
        r.draw_brick(i, scene.bricks[i])
    owner = r.canvas.owner
    owner[~optics.opening] = 0
    rings, reflection = r.reflections(optics.opening)
    lit = _shade(r.canvas, optics, look)
    _add_rings(lit, owner, rings, optics, camera.intrinsics.fx, look.gloss, look.dots)
    knobs = _truth_knobs(r.knobs, owner)
    return RenderedFrame(
        image=_finish(lit, optics, view, look),
        knobs=knobs,
        target=_target(scene, knobs, camera.intrinsics.centre),
        reflection=reflection,
        opening=optics.opening,
    )
