"""``eif-exec adapt --from-jogs --cell CELL.yaml``: the jog protocol on a cell's own arm.

Before it, the operator puts the tool over a knob pair at the peek height (the pendant,
``POST /api/v1/cell/jog`` or the dashboard): that pose is the taught one, known only
roughly (``perception.jog_labels`` solves where the pair really is). ``record_jogs`` then
moves the TCP linearly by each jog of the plan from the taught pose (the orientation kept;
at most 2 mm sideways and 1 mm in height: nothing is pressed), sets the LED to the jog's
level, and keeps the first frame captured after the move ended. The arm goes back to the
taught pose and the LED to full at the end, and after any failure (the arm is stopped
first): it never stays away from where the operator left it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from eif_exec.core.geometry import Pose
from eif_exec.executor.cell import Cell
from perception.camera import CameraConfig
from perception.frames import conform
from perception.jog_labels import LED_LEVELS, Jog
from perception.segment.base import Image

FULL_LED_PCT = 100
"""The LED level of a job (``eif_exec.executor.service``): the brightest jog's."""
JOG_SPEED_MM_S = 10.0


def led_pct(jog: Jog) -> int:
    """The LED brightness (%) of ``jog``'s level: the brightest level at full."""
    return max(1, min(FULL_LED_PCT, round(FULL_LED_PCT * jog.led / max(LED_LEVELS))))


def jogged(taught: Pose, jog: Jog) -> Pose:
    """``taught`` moved by ``jog`` in the arm's base frame, its orientation kept."""
    return taught.model_copy(
        update={
            "x_mm": taught.x_mm + jog.dx_mm,
            "y_mm": taught.y_mm + jog.dy_mm,
            "z_mm": taught.z_mm + jog.dz_mm,
        }
    )


def record_jogs(
    cell: Cell,
    plan: Sequence[Jog],
    progress: Callable[[int, int], None] | None = None,
    *,
    camera: CameraConfig | None = None,
) -> list[Image]:
    """The plan's frames on ``cell`` (connected), at the size of ``camera`` (default: the
    cell's camera config) by its ``frames`` policy (see the module); ``progress(done,
    total)`` after each."""
    arm, tool = cell.arm, cell.tool
    config = camera if camera is not None else cell.perception.config
    intr = config.intrinsics
    size = (intr.width, intr.height)
    taught = arm.tcp_pose()
    images: list[Image] = []
    ok = False
    try:
        for i, jog in enumerate(plan):
            tool.set_led(True, led_pct(jog))
            arm.move_linear(jogged(taught, jog), speed_mm_s=JOG_SPEED_MM_S)
            frame = cell.camera.capture_after(time.time_ns())
            images.append(conform(frame.image, size, config.frames))
            if progress is not None:
                progress(i + 1, len(plan))
        ok = True
    finally:
        if not ok:
            arm.stop()
        arm.move_linear(taught, speed_mm_s=JOG_SPEED_MM_S)
        tool.set_led(True, FULL_LED_PCT)
    return images
