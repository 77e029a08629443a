"""Labels from the robot's own jogs (``perception.jog_labels``): one pose of the pair solved
over every frame's reading outvotes the misread frames, recovers the camera's axes
against the arm's (mirrored or turned) and an error in the taught pose, and refuses a
model whose readings do not follow the jogs. numpy only: no torch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.jog_labels import (
    INLIER_PX,
    JOG_PLAN,
    JogPose,
    JogReading,
    jog_masks,
    solve_jogs,
)


def _truth(camera: CameraConfig, m: np.ndarray, t: tuple[float, float], axis: float) -> JogPose:
    return JogPose(t, ((m[0, 0], m[0, 1]), (m[1, 0], m[1, 1])), axis, (), 0.0)


def _readings(
    camera: CameraConfig, truth: JogPose, noise_px: float, wrong: float, seed: int
) -> list[JogReading | None]:
    rng = np.random.default_rng(seed)
    out: list[JogReading | None] = []
    for jog in JOG_PLAN:
        u, v = truth.midpoint_px(jog, camera)
        r = rng.random()
        if r < 0.1:
            out.append(None)  # nothing read
        elif r < 0.1 + wrong:  # another pair read, or a knob cut by the bore
            du, dv = rng.uniform(15, 60, 2) * rng.choice([-1, 1], 2)
            out.append(JogReading((u + du, v + dv), truth.axis_rad + rng.normal(0, 0.3)))
        else:
            du, dv = rng.normal(0, noise_px, 2)
            out.append(JogReading((u + du, v + dv), truth.axis_rad + rng.normal(0, 0.02)))
    return out


@pytest.mark.parametrize(
    ("axes", "t"),
    [
        (np.array([[1.0, 0.0], [0.0, -1.0]]), (0.08, -0.39)),  # the simulator's: mirrored
        (np.array([[0.0, -1.0], [-1.0, 0.0]]), (-0.3, 0.2)),  # a tool at yaw 90: u=-y, v=-x
        (
            np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]]),
            (0.0, 0.5),
        ),
    ],
)
def test_the_pose_is_solved_over_the_frames_despite_misreadings(
    axes: np.ndarray, t: tuple[float, float]
) -> None:
    camera = CameraConfig(peek_height_mm=21.0)
    truth = _truth(camera, axes, t, math.pi / 2)
    readings = _readings(camera, truth, noise_px=1.0, wrong=0.35, seed=3)
    pose = solve_jogs(JOG_PLAN, readings, camera)
    assert np.allclose(pose.axes, axes, atol=0.02)
    assert math.hypot(pose.t_mm[0] - t[0], pose.t_mm[1] - t[1]) < 0.02  # mm: < 1 px
    for jog in JOG_PLAN:
        got, want = pose.midpoint_px(jog, camera), truth.midpoint_px(jog, camera)
        assert math.hypot(got[0] - want[0], got[1] - want[1]) < 1.0
    assert abs(math.remainder(pose.axis_rad - truth.axis_rad, math.pi)) < 0.02
    # every misread frame is outvoted, every good one counted
    good = {i for i, r in enumerate(readings) if r is not None}
    far = {
        i
        for i in good
        if math.dist(readings[i].midpoint_px, truth.midpoint_px(JOG_PLAN[i], camera))  # type: ignore[union-attr]
        > 3 * INLIER_PX
    }
    assert set(pose.inliers) <= good - far
    assert len(pose.inliers) >= 0.9 * (len(good) - len(far)) - 3


def test_readings_that_do_not_follow_the_jogs_are_refused() -> None:
    camera = CameraConfig()
    rng = np.random.default_rng(0)
    readings: list[JogReading | None] = [
        JogReading((float(rng.uniform(100, 500)), float(rng.uniform(100, 400))), 0.0)
        for _ in JOG_PLAN
    ]
    with pytest.raises(PerceptionError, match=r"agree with the jogs.*label a few frames"):
        solve_jogs(JOG_PLAN, readings, camera)


def test_a_model_that_reads_almost_nothing_is_refused() -> None:
    camera = CameraConfig()
    truth = _truth(camera, np.eye(2), (0.0, 0.0), 0.0)
    readings: list[JogReading | None] = [None] * len(JOG_PLAN)
    readings[0] = JogReading(truth.midpoint_px(JOG_PLAN[0], camera), 0.0)
    with pytest.raises(PerceptionError, match=f"read a pair in 1 of {len(JOG_PLAN)} jog frames"):
        solve_jogs(JOG_PLAN, readings, camera)


def test_the_labels_are_two_knob_tops_one_pitch_apart_along_the_axis() -> None:
    camera = CameraConfig(peek_height_mm=25.0)
    pose = _truth(camera, np.eye(2), (0.0, 0.0), math.pi / 2)
    masks, region, (u, v) = jog_masks(pose, JOG_PLAN[37], camera)  # dz 0
    intr = camera.intrinsics
    centres = [np.argwhere(m).mean(0)[::-1] for m in masks]  # (u, v)
    assert (u, v) == pytest.approx(pose.midpoint_px(JOG_PLAN[37], camera))
    assert centres[0][0] == pytest.approx(u, abs=0.5) == centres[1][0]
    assert abs(centres[1][1] - centres[0][1]) == pytest.approx(intr.fy * 8.0 / 25.0, abs=0.5)
    r = intr.fx * 2.4 / 25.0
    assert masks[0].sum() == pytest.approx(math.pi * r * r, rel=0.03)
    assert all(region[m].all() for m in masks)
    opening = np.zeros_like(masks[0])
    opening[:, : round(u)] = True
    clipped, _, _ = jog_masks(pose, JOG_PLAN[37], camera, opening)
    assert all(0.4 < c.sum() / m.sum() < 0.6 for c, m in zip(clipped, masks, strict=True))
