"""A stall of the simulator (its process not run for longer than ``MAX_CATCH_UP_WALL_S``, as
on a loaded machine) in the middle of a guarded move: the cycles beyond the catch-up are
dropped, so the stall is not counted against the client's watchdog, and the TCP goes no
further along its path than the cycles that ran (it had moved on by the whole stall with no
cycle watching it, past the watchdog period's travel: the blended-path test saw 63 mm in a
60 mm period at load 14). The controller runs on a clock the test steps, so the stall is
exact."""

from __future__ import annotations

import math

from drivers.ur.script import Registers, guarded_move_program, pose_to_ur
from drivers.ur.states import RuntimeState
from eif_exec.core.geometry import Pose
from sim.ur.controller import MAX_CATCH_UP_WALL_S, STEP_S, Controller
from tests.conftest import ForceWorld

from .test_speed_slider import TICK_S, Clock, controller

REGS = Registers(done=24, result=25, watchdog=24, epoch=25, watchdog_s=0.1)
START = Pose(x_mm=300.0, y_mm=100.0, z_mm=200.0)
END = Pose(x_mm=300.0, y_mm=400.0, z_mm=200.0)  # 300 mm at 100 mm/s: a 3 s move
SPEED_M_S, ACCEL_M_S2 = 0.1, 1.0
STALL_S = 0.5  # 250 cycles of the controller's, 50 mm of travel
PROGRAM_ID = 7


def tick(ctl: Controller, clock: Clock, seconds: float, feed: int) -> None:
    """The driver's feed (a new watchdog value, the program's epoch), then ``seconds``."""
    ctl.write_inputs(
        {
            f"input_int_register_{REGS.watchdog}": feed,
            f"input_int_register_{REGS.epoch}": PROGRAM_ID,
        }
    )
    clock.t += seconds
    ctl.step()


def test_a_stall_mid_move_drops_its_cycles_and_moves_the_tcp_no_further_than_they_run() -> None:
    world = ForceWorld()
    world.set_tcp(START)
    ctl, clock = controller(world, 1.0)
    tick(ctl, clock, TICK_S, 0)
    text = guarded_move_program(PROGRAM_ID, pose_to_ur(END), ACCEL_M_S2, SPEED_M_S, REGS)
    assert ctl.accept_program(text) is None
    feed = 0
    while world.tcp().y_mm < START.y_mm + 50.0:  # at full speed, well before the end
        feed += 1
        tick(ctl, clock, TICK_S, feed)
    record = ctl.moves[-1]
    before, cycles = world.tcp(), record.cycles
    feed += 1
    tick(ctl, clock, STALL_S, feed)  # one tick, STALL_S late
    ran = record.cycles - cycles
    assert ran == math.ceil(MAX_CATCH_UP_WALL_S / STEP_S)  # the catch-up's, the rest dropped
    after = world.tcp()
    moved_mm = math.dist(
        (before.x_mm, before.y_mm, before.z_mm), (after.x_mm, after.y_mm, after.z_mm)
    )
    assert moved_mm <= SPEED_M_S * 1000.0 * ran * STEP_S + 1e-6, f"moved {moved_mm} mm"
    assert record.reason is None  # the watchdog was not charged with the stall
    while ctl.runtime == RuntimeState.PLAYING:  # fed on: the move goes on to its end
        feed += 1
        tick(ctl, clock, TICK_S, feed)
        assert clock.t < 10.0, "the move did not end"
    assert record.reason is None
    assert ctl.int_registers[REGS.done] == PROGRAM_ID
    end = world.tcp()
    assert math.dist((end.x_mm, end.y_mm, end.z_mm), (END.x_mm, END.y_mm, END.z_mm)) < 1e-6
