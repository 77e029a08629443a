"""Labels from the robot's own motion: the jog protocol of ``eif-exec adapt --from-jogs``.

The arm holds the tool over a knob pair (the taught pose: the servo's or the operator's,
known only roughly) and moves it by known jogs (``JOG_PLAN``: x and y in the tool's plane,
the height about the peek height) under a few LED levels, a frame at each. No frame is
labelled by the model's reading of it: one pose of the pair is solved jointly over all
the frames, and every frame's labels follow from it and the frame's known jog.

The pose (``solve_jogs``): the pinhole camera puts the pair midpoint of frame ``i`` at
``m_i = c + f (t - M d_i) / z_i``: ``d_i`` the jog (mm, the arm's frame), ``z_i`` the
camera's height above the knob tops (the peek height plus the height jog), ``t`` the pair
at the taught pose (mm, camera axes) and ``M`` the camera's axes against the arm's (an
orthogonal 2x2 matrix: a rotation, or a reflection where the image is mirrored against
the arm's frame). Both are fitted robustly (RANSAC over three frames, then a least-squares
Procrustes fit on the frames that agree within ``INLIER_PX``) on the readings of whatever
model the cell has: readings that disagree with the jogs (another pair read, a knob cut
by the bore) are outvoted, and a model that reads nothing consistent is refused
(``PerceptionError``). The pair's axis in the image is the readings' median (a jog turns
nothing).

A frame's labels (``jog_masks``): the two knob tops as discs ``fx * 2.4 / z`` in radius one
pitch (``f * 8 / z``) apart along that axis, the pair midpoint, and the region around
them where the labels speak (as a pose label's). numpy and OpenCV only: no torch.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from eif_exec.core.errors import PerceptionError
from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM
from perception.adapt import CellFrame
from perception.camera import CameraConfig
from perception.pipeline import Perception
from perception.segment.base import Image, Mask

JOGS_MM = (-1.0, -0.5, 0.0, 0.5, 1.0)
"""The x and y jogs about the taught pose (mm)."""
HEIGHTS_MM = (-1.0, 0.0, 1.0)
"""The height jogs about the peek height (mm)."""
LED_LEVELS = (0.7, 1.0, 1.4)
"""LED brightness the frames cycle through (a share of the cell's level)."""
INLIER_PX = 5.0
"""A reading this close to the solved pose's prediction agrees with the jogs."""
MIN_INLIER_SHARE = 0.3
"""The share of the frames (and at least ``MIN_INLIERS``) whose readings must agree."""
MIN_INLIERS = 6
RANSAC_TRIES = 300


@dataclass(frozen=True)
class Jog:
    """One frame of the protocol: the jog from the taught pose and the LED level."""

    dx_mm: float
    dy_mm: float
    dz_mm: float
    led: float


WIDE_MM = 2.0
"""The radius of the ring of wider jogs at the peek height (8 directions): where the
servo's first peek sees the pair with a calibration error of that size, the far knob cut
by the bore and other knobs nearer the centre; what the threshold must learn to refuse."""
_GRID = itertools.product(HEIGHTS_MM, JOGS_MM, JOGS_MM)
_RING = (
    (0.0, round(WIDE_MM * math.cos(a), 3), round(WIDE_MM * math.sin(a), 3))
    for a in (k * math.pi / 4 for k in range(8))
)
JOG_PLAN = tuple(
    Jog(dx, dy, dz, LED_LEVELS[i % len(LED_LEVELS)])
    for i, (dz, dx, dy) in enumerate(itertools.chain(_GRID, _RING))
)
"""The protocol's 83 frames (5 x 5 jogs at 3 heights, then the ring of 8 at ``WIDE_MM``;
the LED cycling)."""


@dataclass(frozen=True)
class JogReading:
    """What a model read in one jog frame: the pair midpoint (px) and its axis (rad)."""

    midpoint_px: tuple[float, float]
    axis_rad: float


@dataclass(frozen=True)
class JogPose:
    """The pair's pose solved over the protocol's frames (see the module)."""

    t_mm: tuple[float, float]
    """The pair at the taught pose, in camera axes (mm at the knob tops)."""
    axes: tuple[tuple[float, float], tuple[float, float]]
    """``M``: the camera's axes against the arm's."""
    axis_rad: float
    """The pair's axis in the image (from +u towards +v)."""
    inliers: tuple[int, ...]
    """The frames whose readings agree with the jogs."""
    residual_px: float
    """The inliers' median distance from the prediction."""

    def midpoint_px(self, jog: Jog, camera: CameraConfig) -> tuple[float, float]:
        """Where the pair midpoint is in the frame taken at ``jog``."""
        intr = camera.intrinsics
        z = camera.peek_height_mm + jog.dz_mm
        m = np.asarray(self.axes)
        w = np.asarray(self.t_mm) - m @ np.array([jog.dx_mm, jog.dy_mm])
        cx, cy = intr.centre
        return (cx + intr.fx * float(w[0]) / z, cy + intr.fy * float(w[1]) / z)


def _camera_mm(
    jogs: Sequence[Jog], points: NDArray[np.float64], camera: CameraConfig
) -> NDArray[np.float64]:
    intr = camera.intrinsics
    cx, cy = intr.centre
    z = np.array([camera.peek_height_mm + j.dz_mm for j in jogs])
    return np.stack([(points[:, 0] - cx) * z / intr.fx, (points[:, 1] - cy) * z / intr.fy], 1)


def _procrustes(
    w: NDArray[np.float64], d: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The orthogonal ``M`` and ``t`` that best give ``w = t - M d`` (least squares)."""
    wc, dc = w - w.mean(0), d - d.mean(0)
    u, _, vt = np.linalg.svd(-wc.T @ dc)
    m = u @ vt
    return m, (w + d @ m.T).mean(0)


def solve_jogs(
    jogs: Sequence[Jog],
    readings: Sequence[JogReading | None],
    camera: CameraConfig,
    *,
    seed: int = 0,
) -> JogPose:
    """The pair's pose over the protocol's frames (see the module) from a model's
    ``readings`` of them (None: nothing read); ``PerceptionError`` when too few readings
    agree with the jogs."""
    if len(jogs) != len(readings):
        raise ValueError(f"{len(jogs)} jogs, {len(readings)} readings")
    index = [i for i, r in enumerate(readings) if r is not None]
    need = max(MIN_INLIERS, math.ceil(MIN_INLIER_SHARE * len(jogs)))
    if len(index) < need:
        raise PerceptionError(
            f"the model read a pair in {len(index)} of {len(jogs)} jog frames (at least "
            f"{need} needed): it does not see this cell's pair; label a few frames instead "
            "(eif-exec adapt --frames DIR --labels DIR)"
        )
    js = [jogs[i] for i in index]
    px = np.array([readings[i].midpoint_px for i in index], np.float64)  # type: ignore[union-attr]
    w = _camera_mm(js, px, camera)
    d = np.array([(j.dx_mm, j.dy_mm) for j in js], np.float64)
    intr = camera.intrinsics
    z = np.array([camera.peek_height_mm + j.dz_mm for j in js])
    scale = np.stack([intr.fx / z, intr.fy / z], 1)

    def errors(m: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(np.hypot(*((t - d @ m.T - w) * scale).T), np.float64)

    rng = np.random.default_rng(seed)
    best: NDArray[np.bool_] = np.zeros(len(index), bool)
    for _ in range(RANSAC_TRIES):
        pick = rng.choice(len(index), 3, replace=False)
        if np.linalg.matrix_rank(d[pick] - d[pick].mean(0)) < 2:
            continue
        m, t = _procrustes(w[pick], d[pick])
        inl = errors(m, t) < INLIER_PX
        if inl.sum() > best.sum():
            best = inl
    for _ in range(3):  # refit on the inliers, then take who agrees with the refit
        if best.sum() < 3:
            break
        m, t = _procrustes(w[best], d[best])
        best = errors(m, t) < INLIER_PX
    if best.sum() < need:
        raise PerceptionError(
            f"the model's readings of {best.sum()} of {len(jogs)} jog frames agree with the "
            f"jogs within {INLIER_PX:g} px (at least {need} needed): it does not see this "
            "cell's pair; label a few frames instead (eif-exec adapt --frames DIR --labels DIR)"
        )
    res = errors(m, t)
    axes = np.array([readings[index[k]].axis_rad for k in np.flatnonzero(best)])  # type: ignore[union-attr]
    axis = 0.5 * math.atan2(float(np.median(np.sin(2 * axes))), float(np.median(np.cos(2 * axes))))
    return JogPose(
        (float(t[0]), float(t[1])),
        ((float(m[0, 0]), float(m[0, 1])), (float(m[1, 0]), float(m[1, 1]))),
        axis,
        tuple(index[k] for k in np.flatnonzero(best)),
        float(np.median(res[best])),
    )


def jog_masks(
    pose: JogPose, jog: Jog, camera: CameraConfig, opening: Mask | None = None
) -> tuple[list[Mask], Mask, tuple[float, float]]:
    """The frame at ``jog``'s labels: its two knob tops (clipped to the tool's ``opening``
    where given), the region around them the labels speak for, the pair midpoint (px)."""
    intr = camera.intrinsics
    z = camera.peek_height_mm + jog.dz_mm
    u, v = pose.midpoint_px(jog, camera)
    cu, su = math.cos(pose.axis_rad), math.sin(pose.axis_rad)
    half_u = intr.fx * (STUD_PITCH_MM / 2) / z * cu
    half_v = intr.fy * (STUD_PITCH_MM / 2) / z * su
    r = intr.fx * (KNOB_DIAMETER_MM / 2) / z
    h, w = intr.height, intr.width
    masks: list[Mask] = []
    region = np.zeros((h, w), np.uint8)
    for sign in (-1.0, 1.0):
        ku, kv = u + sign * half_u, v + sign * half_v
        disc = np.zeros((h, w), np.uint8)
        centre = (round(ku * 16), round(kv * 16))
        cv2.circle(disc, centre, round(r * 16), 1, -1, cv2.LINE_8, 4)
        cv2.circle(region, centre, round(2 * r * 16), 1, -1, cv2.LINE_8, 4)
        mask = disc.astype(bool)
        masks.append(mask if opening is None else mask & opening)
    return masks, region.astype(bool), (u, v)


def read_jog(perception: Perception, image: Image, name: str) -> JogReading | None:
    """``perception``'s reading of one jog frame (None: no pair): every reading counts,
    accepted or not (``solve_jogs`` outvotes the wrong ones)."""
    m = perception.measure(image, name, tilt=False)
    if m.pair is None:
        return None
    a, b = m.pair.knobs
    return JogReading(m.pair.midpoint_px, math.atan2(b.v - a.v, b.u - a.u))


def label_jog_frames(
    images: Sequence[Image],
    jogs: Sequence[Jog],
    perception: Perception,
    *,
    seed: int = 0,
) -> tuple[list[CellFrame], JogPose]:
    """The protocol's frames labelled from geometry (every frame, those the model misread
    too), each its own source frame ``jog-NNN``, the labels clipped to the camera's
    calibrated opening; and the pose they come from. ``perception`` reads the frames for
    the joint solve only."""
    from perception.opening import blocked

    camera = perception.config
    names = [f"jog-{i:03d}" for i in range(len(images))]
    readings = [read_jog(perception, im, n) for im, n in zip(images, names, strict=True)]
    pose = solve_jogs(jogs, readings, camera, seed=seed)
    intr = camera.intrinsics
    open_ = ~blocked(camera, (intr.height, intr.width))
    frames = []
    for name, image, jog in zip(names, images, jogs, strict=True):
        masks, region, truth = jog_masks(pose, jog, camera, open_)
        frames.append(CellFrame(name, name, image, masks, region, truth, "geometry"))
    return frames, pose
