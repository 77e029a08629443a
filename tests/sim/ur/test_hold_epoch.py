"""The watching hold (``HOLD_LINES``, a support arm's pusher under a brick: ``UrArm.stand``)
started before its epoch arrives is not revoked by the old one.

The driver writes a program's epoch over RTDE just before it sends the program on another
connection, so the controller may start the hold while its epoch register still holds the
program before's id. Taken for a revoke, that ended the hold at once and left the pusher
standing under the brick with nothing to lower it should the client go: the support-fault
test's silent link failed so on a loaded machine (``test_support_faults.py``, the pusher
not lowered, its hold REVOKED 2 ms after it started). The controller runs on a clock the
test steps, so no machine's timing is involved."""

from __future__ import annotations

from drivers.ur.script import Registers, StopReason, hold_program
from drivers.ur.states import RobotMode
from sim.ur.controller import Controller
from tests.conftest import ForceWorld

TICK_S = 0.002
REGS = Registers(done=24, result=25, watchdog=24, epoch=25, watchdog_s=0.1)
WD, EPOCH = f"input_int_register_{REGS.watchdog}", f"input_int_register_{REGS.epoch}"


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def ticks(ctl: Controller, clock: Clock, n: int) -> None:
    for _ in range(n):
        clock.t += TICK_S
        ctl.step()


def standing(pid: int) -> tuple[Controller, Clock]:
    """A controller on the hold ``pid`` (a pusher's: 5 mm down once stale), started while
    the epoch register still holds the program before's id."""
    clock = Clock()
    ctl = Controller(ForceWorld(), robot_mode=RobotMode.RUNNING, clock=clock)
    ctl.write_inputs({WD: 10, EPOCH: pid - 1})
    text = hold_program(pid, accel_m_s2=0.8, speed_m_s=0.01, backoff_m=-0.005, regs=REGS)
    assert ctl.accept_program(text) is None
    return ctl, clock


def test_a_hold_waits_for_its_epoch_then_lowers_once_its_watchdog_lapses() -> None:
    ctl, clock = standing(6)
    ticks(ctl, clock, 10)  # its epoch is still on its way: the old one is no revoke
    hold = ctl.holds[-1]
    assert hold.ended_at is None, hold
    assert ctl.int_registers[REGS.done] == 6
    ctl.write_inputs({WD: 11, EPOCH: 6})  # the driver's packages arrive, the epoch first
    ticks(ctl, clock, 10)
    assert hold.ended_at is None, hold
    z0 = ctl.world.tcp().z_mm
    ticks(ctl, clock, 60)  # fed no more (the client gone): stale for its 0.1 s period
    assert hold.reason == StopReason.WATCHDOG, hold
    assert hold.lifted
    assert ctl.int_registers[REGS.result] == int(StopReason.WATCHDOG)
    ticks(ctl, clock, 1000)
    assert ctl.world.tcp().z_mm < z0 - 4.9  # the pusher lowered off the brick


def test_a_hold_that_has_seen_its_watchdog_change_is_revoked_by_another_epoch() -> None:
    ctl, clock = standing(6)
    ctl.write_inputs({WD: 11, EPOCH: 6})
    ticks(ctl, clock, 5)
    hold = ctl.holds[-1]
    assert hold.ended_at is None
    ctl.write_inputs({WD: 12, EPOCH: 0})  # abort: the epoch 0, with the watchdog fed
    ticks(ctl, clock, 5)
    assert hold.reason == StopReason.REVOKED, hold
    assert not hold.lifted
    z = ctl.world.tcp().z_mm
    ticks(ctl, clock, 200)
    assert ctl.world.tcp().z_mm == z  # a revoke ends it without moving


def test_a_hold_never_fed_again_still_lowers_the_pusher() -> None:
    # the client gone between sending the hold and its epoch: the old epoch stays, the
    # watchdog never changes; the hold is not revoked by it but lapses and lowers
    ctl, clock = standing(6)
    z0 = ctl.world.tcp().z_mm
    ticks(ctl, clock, 1100)
    hold = ctl.holds[-1]
    assert hold.reason == StopReason.WATCHDOG, hold
    assert ctl.world.tcp().z_mm < z0 - 4.9
