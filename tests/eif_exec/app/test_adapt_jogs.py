"""``eif-exec adapt --from-jogs --cell``'s protocol on a cell's own arm
(``eif_exec.app.adapt_jogs``), here the simulated cell through the real drivers: the arm
jogs from the taught pose over a knob pair, a frame at each jog and LED level, and is back
where the operator left it afterwards, after a failure too; the frames label through
``perception.jog_labels`` (no torch)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.base import Frame
from drivers.errors import DeviceTimeoutError
from eif_exec.app.adapt_jogs import FULL_LED_PCT, led_pct, record_jogs
from eif_exec.core.geometry import Pose
from eif_exec.executor.motion import target_pose
from perception.jog_labels import JOG_PLAN, label_jog_frames
from sim.populate import apply_progress
from tests.eif_exec.executor.conftest import Rig, rig

PLAN = JOG_PLAN[25:50:2]
"""13 jogs at the peek height (every LED level), not the protocol's 75."""


def _taught(r: Rig) -> Pose:
    """The tool over the base brick's pair at the peek height (the top brick's peek)."""
    apply_progress(r.world, r.plan, {"base/pick", "base/place"})
    peek = next(s for s in r.program.steps if s.kind == "peek" and s.id.startswith("top"))
    pose = target_pose(peek.target.robot, r.cell.perception.config.peek_height_mm)
    r.cell.arm.move_linear(pose)
    return pose


def _distance(a: Pose, b: Pose) -> float:
    return math.dist((a.x_mm, a.y_mm, a.z_mm), (b.x_mm, b.y_mm, b.z_mm))


def test_the_arm_jogs_and_is_back_where_it_was_taught() -> None:
    with rig() as r:
        taught = _taught(r)
        seen: list[tuple[int, int]] = []
        images = record_jogs(r.cell, PLAN, lambda done, total: seen.append((done, total)))
        assert len(images) == len(PLAN) == seen[-1][0] == seen[-1][1]
        assert _distance(r.cell.arm.tcp_pose(), taught) < 0.05
        assert r.world.tool.led_on
        assert r.world.tool.led_brightness_pct == FULL_LED_PCT
        intr = r.cell.perception.config.intrinsics
        assert all(im.shape == (intr.height, intr.width, 3) for im in images)
        # the LED levels show in the frames' brightness
        dim = [float(im.mean()) for im, j in zip(images, PLAN, strict=True) if led_pct(j) < 60]
        full = [float(im.mean()) for im, j in zip(images, PLAN, strict=True) if led_pct(j) == 100]
        assert max(dim) < min(full)
        frames, pose = label_jog_frames(images, PLAN, r.cell.perception)
    assert len(frames) == len(PLAN)
    assert len(pose.inliers) >= 0.8 * len(PLAN)  # the shipped model knows this look
    assert pose.residual_px < 2.0
    # the solved axes are orthogonal: a jog of 1 mm moves the pair f/z px in the image
    m = np.asarray(pose.axes)
    assert np.allclose(m @ m.T, np.eye(2), atol=1e-6)


def test_a_camera_failing_mid_protocol_leaves_the_arm_where_it_was_taught() -> None:
    with rig() as r:
        taught = _taught(r)
        camera = r.cell.camera
        real = camera.capture_after
        calls = []

        def failing(t_ns: int, *, timeout_s: float | None = None) -> Frame:
            calls.append(t_ns)
            if len(calls) == 3:
                raise DeviceTimeoutError("camera", "no frame within 2 s")
            return real(t_ns, timeout_s=timeout_s)

        camera.capture_after = failing  # type: ignore[method-assign]
        with pytest.raises(DeviceTimeoutError):
            record_jogs(r.cell, PLAN)
        assert _distance(r.cell.arm.tcp_pose(), taught) < 0.05
        assert r.world.tool.led_brightness_pct == FULL_LED_PCT
