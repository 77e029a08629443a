"""A brick bridging two single-knob supports two studs apart, built on a simulated cell
whose camera sees both supports at once: one spanning-pair peek (position and the 16 mm
baseline's yaw) instead of a peek at each support, with calibration error."""

from __future__ import annotations

import math

from eif_exec.events import StepFinished
from eif_exec.executor.runner import Job
from perception.camera import CameraConfig, Intrinsics
from tests.eif_exec.executor.conftest import misplaced_bricks, rig

SPAN = """
version: 1
name: span-two-studs
board: {studs: [16, 16], pose: {x_mm: 300.0}}
stock: {studs: [16, 16], pose: {y_mm: -200.0}}
bricks:
  - {id: left, type: 1x1, at: [4, 4, 1]}
  - {id: right, type: 1x1, at: [4, 6, 1]}
  - {id: span, type: 1x3, at: [4, 4, 2]}
"""
WIDE = CameraConfig(intrinsics=Intrinsics(fx=415.0, fy=415.0))
"""A camera with twice the shipped field of view (38.6 x 28.9 mm at 25 mm)."""


def test_a_bridge_over_two_studs_peeks_at_its_supports_as_one_spanning_pair() -> None:
    with rig(SPAN, error_mm=1.5, seed=6, camera=WIDE) as r:
        span = [s for s in r.program.steps if s.brick == "span"]
        assert [s.id for s in span] == ["span/peek", "span/pick", "span/place", "span/inspect"]
        peek = span[0]
        assert (peek.relation, peek.knobs, peek.spacing) == ("spanning_pair", 2, 2)
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state == "completed", result
        assert misplaced_bricks(r.plan, r.world) == []
        finished = {e.step_id: e for e in r.of(StepFinished)}
        offset = finished["span/peek"].site_offset
        assert offset is not None
        # a pure shift of the board by the calibration error, measured from the pair
        assert abs(math.hypot(offset.x_mm, offset.y_mm) - 1.5) < 0.1
        assert abs(offset.yaw_deg) < 0.6
        # the pair's height, from its 16 mm pitch: the camera 25 mm above the supports
        assert abs(finished["span/peek"].measured["height_mm"] - 25.0) < 1.0
        inspect = finished["span/inspect"].measured
        assert inspect["position_error_mm"] < 0.2
        # the spanning pair's height is no reference for the inspect's adjacent pair (their
        # biases differ by ~0.8 mm at this camera): no not-seated rule for this brick
        assert "sits_high_mm" not in inspect
