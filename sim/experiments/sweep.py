"""The paper's measurement-accuracy sweep on rendered frames (``eif-exec eval perception
--sweep``): the protocol of ``sim.experiments.accuracy`` without the drivers, with a
ground-truth oracle segmenter that separates the fitting error from the segmentation error.
(Not the calibration sweep of ``sim.experiments.calibration``.)

A 2x4 brick at rot 90 (its knob pairs vertical in the image, as the default calibration
expects) lies under the camera (``sim.eif_render``), which peeks at the brick's pair 1. One
aligned reading calibrates the tool (``ToolCalibration.pair_midpoint_px``, ``yaw_deg`` and
``reflection_px`` from it, as the paper does); then

* x, y: the camera is jogged by 0.5 mm steps, three each way on both axes (7 x 7 = 49);
* yaw: the camera is turned by 2 degree steps, four each way (9);
* pitch, roll: the brick is tilted by 2 degree steps, three each way on both (7 x 7 = 49),
  with the camera over the brick's top centre, the paper's reflection target for bricks
  two or more studs wide (between four knobs, so the reflection stays on the flat top).

Errors are measured - commanded, per axis, with the renderer's conventions (camera yaw 0:
image +u = board +x, image +v = board -y):

* x (mm): ``-offset_u - dx`` (a camera move of +dx shifts the target by -dx along u);
* y (mm): ``offset_v - dy`` (a camera move of +dy shifts the target by +dy along v);
* yaw (deg): ``pair yaw - camera yaw`` (``pair_pose`` measures the pair's angle from +u
  towards +v, i.e. clockwise as seen in the image, and a camera turn by +a turns the
  scene by +a clockwise);
* pitch (deg): ``-theta_u - pitch``, and roll (deg): ``-atan(tan(theta_v) cos(pitch)) -
  roll``, with ``(theta_u, theta_v) = tilt_deg(reflection, reference)``: a brick pitched
  by p puts the reflection at ``u = cx - fx tan p``, rolled by r at
  ``v = cy - fy tan r / cos p`` (``brick_tilt_deg``).

Each axis reports the sample standard deviation, the mean and the largest absolute error
over the frames that measured, and how many frames failed to measure (no pair, or no
reflection for pitch/roll): ``perception.evaluate.axis_report``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.evaluate import AXES, AxisReport, axis_report
from perception.pipeline import Perception
from perception.segment.base import Image, Mask, Segmenter

XY_STEP_MM = 0.5
XY_STEPS = 3
YAW_STEP_DEG = 2.0
YAW_STEPS = 4
TILT_STEP_DEG = 2.0
TILT_STEPS = 3
SWEEP_BRICK = "2x4"
SWEEP_BRICK_AT = (10, 10)
PEEK_PAIR = 1
"""The knob pair of the brick the camera peeks at (rot 90: a vertical pair)."""


class OracleSegmenter:
    """A segmenter that returns the renderer's ground-truth knob masks of the current frame.

    ``rendered_sweep`` sets ``masks`` before each measurement; passing an ``OracleSegmenter``
    to it separates the fitting error from the segmentation error.
    """

    def __init__(self) -> None:
        self.masks: list[Mask] = []

    def segment(self, image: Image) -> list[Mask]:
        """The masks set for this frame (``image`` is not looked at)."""
        return list(self.masks)


@dataclass(frozen=True)
class SweepReport:
    """``rendered_sweep``'s result: one ``AxisReport`` per axis, and how the sweep ran."""

    segmenter: str
    colours: tuple[str, ...]
    seed: int
    axes: dict[str, AxisReport]
    calibration: dict[str, Any]
    """The references the aligned reading set (per colour, px and deg)."""
    seconds: float

    def as_json(self, *, errors: bool = False) -> dict[str, Any]:
        out = asdict(self)
        if not errors:
            for axis in out["axes"].values():
                del axis["errors"]
        return out


def protocol_steps(step: float, count: int) -> list[float]:
    """The jogs of one axis of the paper's protocol: ``count`` steps each side of 0."""
    return [k * step for k in range(-count, count + 1)]


def brick_tilt_deg(theta: tuple[float, float]) -> tuple[float, float]:
    """(pitch, roll) in degrees of a brick under a camera at yaw 0, from the image-axis tilts
    ``(theta_u, theta_v)`` of ``perception.tilt.tilt_deg``: the renderer puts the reflection
    of a brick pitched by p (about board y) at ``u = cx - fx tan p`` and rolled by r (about
    board x) at ``v = cy - fy tan r / cos p``, so ``p = -theta_u`` and
    ``tan r = -tan(theta_v) cos p``."""
    pitch = -theta[0]
    roll = -math.degrees(
        math.atan(math.tan(math.radians(theta[1])) * math.cos(math.radians(pitch)))
    )
    return pitch, roll


def rendered_sweep(
    segmenter: Segmenter,
    config: CameraConfig,
    seed: int = 0,
    *,
    colours: Sequence[str] = ("red",),
    xy_steps: int = XY_STEPS,
    yaw_steps: int = YAW_STEPS,
    tilt_steps: int = TILT_STEPS,
) -> SweepReport:
    """The paper's measurement-accuracy sweep on rendered frames (see the module docstring).

    ``config`` gives the camera (intrinsics and peek height) the frames are rendered with;
    its calibration is replaced by the aligned reading's. Every frame gets its own render
    seed (``seed``, ``seed + 1``, ...: independent sensor noise). ``colours`` (names of
    ``sim.eif_scene.BRICK_COLOURS``) repeats the whole sweep per brick colour; the step
    counts per side can be reduced for quick checks. Raises ``PerceptionError`` when the
    aligned frame gives no pair or no reflection (nothing to calibrate against).
    """
    # imported on use: ``eif-exec perceive`` imports this module (its CLI shares one with
    # ``eval perception``) and should not pay about 0.1 s for a renderer it does not use
    from sim.eif_render import RenderedFrame, render
    from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

    oracle = segmenter if isinstance(segmenter, OracleSegmenter) else None
    start = time.perf_counter()
    errors: dict[str, list[float]] = {a: [] for a in AXES}
    commanded = dict.fromkeys(AXES, 0)
    calibrations: dict[str, Any] = {}
    counter = itertools.count(seed)

    def shoot(brick: SceneBrick, x: float, y: float, yaw: float) -> RenderedFrame:
        frame = render(EifScene((brick,)), ToolView(x, y, yaw_deg=yaw, seed=next(counter)), config)
        if oracle is not None:
            oracle.masks = [k.mask for k in frame.knobs]
        return frame

    for colour in colours:
        flat = SceneBrick(SWEEP_BRICK, *SWEEP_BRICK_AT, rot=90, colour=BRICK_COLOURS[colour])
        px, py = flat.pair_midpoint_mm(PEEK_PAIR)
        aligned = shoot(flat, px, py, 0.0)
        ref = Perception(config, segmenter).measure(aligned.image, "aligned")
        if ref.pair is None or ref.reflection is None:
            raise PerceptionError(f"{colour}: the aligned frame gives no pair or no reflection")
        (au, av), (bu, bv) = ((k.u, k.v) for k in ref.pair.knobs)
        yaw_ref = math.degrees(math.atan2(bv - av, bu - au))
        calibration = config.calibration.model_copy(
            update={
                "pair_midpoint_px": ref.pair.midpoint_px,
                "yaw_deg": yaw_ref,
                "reflection_px": ref.reflection,
            }
        )
        calibrations[colour] = calibration.model_dump()
        perception = Perception(config.model_copy(update={"calibration": calibration}), segmenter)

        for dx in protocol_steps(XY_STEP_MM, xy_steps):
            for dy in protocol_steps(XY_STEP_MM, xy_steps):
                m = perception.measure(shoot(flat, px + dx, py + dy, 0.0).image, tilt=False)
                commanded["x"] += 1
                commanded["y"] += 1
                if m.pair is not None:
                    errors["x"].append(-m.pair.offset_mm[0] - dx)
                    errors["y"].append(m.pair.offset_mm[1] - dy)
        for yaw in protocol_steps(YAW_STEP_DEG, yaw_steps):
            m = perception.measure(shoot(flat, px, py, yaw).image, tilt=False)
            commanded["yaw"] += 1
            if m.pair is not None:
                errors["yaw"].append(m.pair.yaw_deg - yaw)
        cx, cy = flat.pivot_mm()[:2]
        for pitch in protocol_steps(TILT_STEP_DEG, tilt_steps):
            for roll in protocol_steps(TILT_STEP_DEG, tilt_steps):
                tilted = SceneBrick(
                    SWEEP_BRICK, *SWEEP_BRICK_AT, rot=90, colour=BRICK_COLOURS[colour],
                    pitch_deg=pitch, roll_deg=roll,
                )  # fmt: skip
                m = perception.measure(shoot(tilted, float(cx), float(cy), 0.0).image)
                commanded["pitch"] += 1
                commanded["roll"] += 1
                if m.tilt_deg is not None:
                    mp, mr = brick_tilt_deg(m.tilt_deg)
                    errors["pitch"].append(mp - pitch)
                    errors["roll"].append(mr - roll)
    return SweepReport(
        segmenter="oracle" if oracle is not None else type(segmenter).__name__,
        colours=tuple(colours),
        seed=seed,
        axes={a: axis_report(a, commanded[a], errors[a]) for a in AXES},
        calibration=calibrations,
        seconds=time.perf_counter() - start,
    )
