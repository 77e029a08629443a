"""The simulated controller's blended path (``sim.ur.motion.BlendedPath``) keeps to the
arm's limits: never faster than its lines' speeds, never accelerating harder than their
acceleration (along the path and across it together), never off the polyline by more than
a blend radius, from rest to rest; so never faster than the motion-limited bound
(``executor.estimate.blended_s``, whose corners are sharp), and faster than stopping at
every corner."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from drivers.ur.script import pose_rotation_ur
from eif_exec.core.geometry import Pose, tilted_about_tool_y
from eif_exec.executor.estimate import blended_s
from eif_exec.executor.motion import profile_s, rounded
from sim.ur.motion import BlendedPath

DOWN = pose_rotation_ur(Pose())
START = Pose(x_mm=300.0, z_mm=100.0)
LEGS = [  # lift, travel (turning the tool 90 deg), approach: mm, mm/s, mm/s2, blend mm
    (Pose(x_mm=300.0, z_mm=250.0), 250.0, 2500.0, 12.5),
    (Pose(x_mm=600.0, y_mm=200.0, z_mm=250.0, yaw_deg=90.0), 1000.0, 2500.0, 12.5),
    (Pose(x_mm=600.0, y_mm=200.0, z_mm=120.0, yaw_deg=90.0), 250.0, 2500.0, 0.0),
]
DT = 5e-4


def _path(legs: list[tuple[Pose, float, float, float]] = LEGS) -> BlendedPath:
    p0 = np.array([START.x_mm, START.y_mm, START.z_mm]) / 1000.0
    points = [
        (
            np.array([p.x_mm, p.y_mm, p.z_mm]) / 1000.0,
            pose_rotation_ur(p),
            v / 1e3,
            a / 1e3,
            r / 1e3,
        )
        for p, v, a, r in legs
    ]
    path = BlendedPath.through(p0, pose_rotation_ur(START), points, 0.0)
    assert path is not None
    return path


def _trace(path: BlendedPath) -> tuple[np.ndarray, np.ndarray]:
    ts = np.arange(0.0, path.duration + 2 * DT, DT)
    pos = np.array([path.sample(t)[0] for t in ts]) * 1000.0
    vel = np.array([path.sample(t)[2][:3] for t in ts]) * 1000.0
    return pos, vel


def _dist_to_polyline(p: np.ndarray, corners: list[np.ndarray]) -> float:
    best = math.inf
    for a, b in itertools.pairwise(corners):
        d = b - a
        f = float(np.clip((p - a) @ d / (d @ d), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + d * f))))
    return best


def test_a_blended_path_keeps_to_the_limits_and_the_polyline() -> None:
    path = _path()
    pos, vel = _trace(path)
    speed = np.linalg.norm(vel, axis=1)
    assert speed[0] == 0.0
    assert speed[-1] == 0.0
    assert speed.max() <= 1000.0 + 1e-6
    accel = np.linalg.norm(np.diff(vel, axis=0), axis=1) / DT
    assert accel.max() <= 2500.0 * 1.01  # the norm: along the path and across it
    corners = [np.array([START.x_mm, START.y_mm, START.z_mm])] + [
        np.array([p.x_mm, p.y_mm, p.z_mm]) for p, *_ in LEGS
    ]
    assert max(_dist_to_polyline(p, corners) for p in pos) <= 12.5 * (1 - 1 / math.sqrt(2)) + 0.05
    # it never stops on the way: the slowest point between the ends is at a corner's arc
    away = (np.linalg.norm(pos - corners[0], axis=1) > 10.0) & (
        np.linalg.norm(pos - corners[-1], axis=1) > 10.0
    )  # 10 mm from rest at 2500 mm/s2: 224 mm/s
    assert speed[away].min() > 150.0  # mm/s: sqrt(2500 mm/s2 x 12.5 mm) = 177 mm/s on the arcs
    end = path.sample(path.duration + 1.0)
    assert np.allclose(end[0] * 1000.0, corners[-1], atol=1e-9)
    assert np.allclose(end[1], pose_rotation_ur(LEGS[-1][0]), atol=1e-9)


def test_a_blended_path_is_between_the_bound_and_a_stop_at_every_corner() -> None:
    path = _path()
    bound = blended_s(START, [(p, v, a) for p, v, a, _ in LEGS])
    here, stops = START, 0.0
    for p, v, a, _ in LEGS:
        d = math.dist((here.x_mm, here.y_mm, here.z_mm), (p.x_mm, p.y_mm, p.z_mm))
        stops += profile_s(d, v, a)
        here = p
    assert bound < path.duration < stops
    sharp = _path([(p, v, a, 0.0) for p, v, a, _ in LEGS])  # no blend: stops at each corner
    assert sharp.duration == pytest.approx(stops, rel=2e-3)


def test_overlapping_blends_are_cut_to_half_a_line() -> None:
    path = _path([(p, v, a, 500.0 if r else 0.0) for p, v, a, r in LEGS])
    assert path.radii == pytest.approx([0.075, 0.065])  # half the 150 mm lift, 130 mm approach


def test_a_stop_mid_arc_decelerates_along_the_path() -> None:
    path = _path()
    t = 0.0
    while path.sample(t)[0][0] * 1000.0 < START.x_mm + 2.0:  # on the first arc
        t += DT
    s, v = path.progress(t)
    assert v > 0.1
    stop = path.stopping(t, 2.5, None)
    assert stop.duration == pytest.approx(v / 2.5)
    assert stop.length - s == pytest.approx(v * v / 5.0, rel=1e-6)
    rest = stop.sample(stop.duration + 1.0)
    assert rest[2] == (0.0,) * 6
    assert np.allclose(rest[0], stop.p1)


def test_the_executor_times_a_path_as_the_controller_rounds_it() -> None:
    """``executor.motion.rounded`` (the profile the executor sets a path's phases against)
    agrees with the simulated controller's rounded path to within 3 %, well apart from the
    sharp-cornered bound."""
    path = _path()
    legs = [(p, v, a) for p, v, a, _ in LEGS]
    timed = blended_s(START, rounded(START, legs, 12.5))
    assert timed == pytest.approx(path.duration, rel=0.03)
    assert blended_s(START, legs) < 0.97 * path.duration
    assert blended_s(START, rounded(START, legs, 0.0)) == blended_s(START, legs)


def test_the_rests_of_a_path_are_passed_on_however_coarse_the_ticks() -> None:
    """A path at rest at its waypoints (the twist: tilt, back, then the lift, none blended)
    sampled by two ticks only, at its start and its end (a controller's cycles at a high
    time scale): ``rests_passed`` gives every point it rested at on the way, in order, once,
    so the world sees the tool tilted as it sees a move's end."""
    here = START
    tilted = tilted_about_tool_y(here, 10.0)
    up = here.model_copy(update={"z_mm": here.z_mm + 20.0})
    path = _path(
        [(tilted, 200.0, 2500.0, 0.0), (here, 200.0, 2500.0, 0.0), (up, 250.0, 2500.0, 0.0)]
    )
    assert path.rests_passed(path.t0) == []
    rests = path.rests_passed(path.t0 + path.duration)
    assert len(rests) == 2  # tilted, then upright again (the end is the sample's own)
    tilt = np.degrees(np.arccos(np.clip((DOWN.T @ rests[0][1])[2, 2], -1.0, 1.0)))
    assert tilt == pytest.approx(10.0, abs=1e-6)
    assert np.allclose(rests[1][1], DOWN)
    assert np.allclose(rests[1][0] * 1000.0, [here.x_mm, here.y_mm, here.z_mm])
    assert path.rests_passed(path.t0 + path.duration) == []  # each once
    # sampled finely instead, the same rests (each as the path reaches it)
    fine = _path(
        [(tilted, 200.0, 2500.0, 0.0), (here, 200.0, 2500.0, 0.0), (up, 250.0, 2500.0, 0.0)]
    )
    seen = [
        r for t in np.arange(0.0, fine.duration + DT, DT) for r in fine.rests_passed(fine.t0 + t)
    ]
    assert len(seen) == 2
