"""The contact model breaks a joint that a press loads beyond its studs' capacity
(``sim.contact``, by ``eif_exec.plan.stability``): an unsupported press on an overhang pulls
the studs below it out; a stronger stud, or a press over the supports, holds."""

from __future__ import annotations

import pytest

from eif_exec.core.bricks import brick_type
from eif_exec.core.geometry import BRICK_HEIGHT_MM, KNOB_HEIGHT_MM, STUD_PITCH_MM, Pose
from sim.physics import PhysicsConfig
from sim.world import Plate, SupportHold, World, WorldBrick
from tests.sim.test_world import _over, press_twist_lift

P = STUD_PITCH_MM


def _world(capacity: float | None) -> World:
    board, stock = Pose(x_mm=300.0), Pose(y_mm=-300.0)
    plates = {
        "board": Plate("board", (16, 16), board, board),
        "stock": Plate("stock", (16, 16), stock, stock),
    }
    t = brick_type("1x4")
    bricks = [
        # base covers x 4, y 4..7 on the plate; mid covers y 6..9 on layer 2: two studs out
        WorldBrick("base", t, "board", 4.5 * P, 6 * P, 0.0, 1),
        WorldBrick("mid", t, "board", 4.5 * P, 8 * P, 0.0, 2),
        WorldBrick("top", t, "stock", 2.5 * P, 4 * P, 0.0, 1),  # stock: x 2, y 2..5
    ]
    physics = PhysicsConfig(repeatability_mm=0.0, loose_base=0.0, stud_capacity_n=capacity)
    return World(plates=plates, bricks=bricks, physics=physics, seed=1)


def _press_top_onto_mid_overhang(world: World, pair_y_mm: float) -> None:
    stock, board = world.plates["stock"].nominal, world.plates["board"].nominal
    pick_z = BRICK_HEIGHT_MM + KNOB_HEIGHT_MM + 0.5
    press_twist_lift(world, _over(stock, 4.5 * P - 16, 3 * P, pick_z, yaw=90.0))  # pair y 2, 3
    assert world.held is not None
    assert world.held.brick.id == "top"
    # top goes on layer 3 at x 4, y 8..11, its engaged pair (its first) at pair_y_mm
    place_z = 3 * BRICK_HEIGHT_MM + KNOB_HEIGHT_MM + 0.5
    press_twist_lift(world, _over(board, 4.5 * P, pair_y_mm, place_z, yaw=90.0))


def test_an_unsupported_press_on_an_overhang_breaks_the_joint_below() -> None:
    # top's first pair (y 8, 9) lies on mid's overhang: the 15 N press tips mid about y 8,
    # lever 1 stud, against base's two studs at arms 1.5 and 0.5: 7.5 N each, over 6.5 N.
    # The joint breaks at 15 * 6.5 / 7.5 = 13 N
    world = _world(capacity=6.5)
    _press_top_onto_mid_overhang(world, 9 * P)
    kinds = [e.kind for e in world.events]
    assert "joint_broken" in kinds
    broken = next(e for e in world.events if e.kind == "joint_broken")
    assert broken.brick == "mid"
    # the first load cell reading at or past 13 N (the test presses 2 N a step)
    assert 13.0 <= broken.misalignment_mm < 15.0
    mid = world.brick("mid")
    assert mid.loose
    assert not mid.seated
    assert mid.tilt_deg() >= 4.0
    assert world.brick("base").seated


@pytest.mark.parametrize("capacity", [10.0, None])
def test_the_same_press_holds_on_stronger_studs_or_without_breaking(
    capacity: float | None,
) -> None:
    world = _world(capacity=capacity)
    _press_top_onto_mid_overhang(world, 9 * P)
    assert "joint_broken" not in [e.kind for e in world.events]
    assert world.brick("mid").seated
    assert world.brick("top").seated


def test_the_same_press_held_from_below_does_not_break() -> None:
    # a support arm's pusher under mid's overhang (stud x 4, y 8: the one under the press)
    world = _world(capacity=6.5)
    world.support = SupportHold("board", 4.5 * P, 8.5 * P, layer=2)
    _press_top_onto_mid_overhang(world, 9 * P)
    assert "joint_broken" not in [e.kind for e in world.events]
    assert world.brick("mid").seated
    assert world.brick("top").seated
