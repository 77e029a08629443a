"""The speed slider scales the simulated motion by time, as a controller's does: a movel at
0.5 takes twice the simulated time it takes at 1.0, on the same path, and a slowed press
still stops at its force. The controller runs on a clock the test steps (2 ms a tick), so
the times compared are the controller's own, not the machine's."""

from __future__ import annotations

import pytest

from drivers.ur.script import Registers, StopReason, press_program, stop_program
from drivers.ur.states import RobotMode, RuntimeState
from eif_exec.core.geometry import Pose
from sim.ur.controller import Controller
from sim.world import World
from tests.conftest import ForceWorld

TICK_S = 0.002
MOVE = "movel(p[0.3, 0.1, 0.05, 3.141592653589793, 0.0, 0.0], a=1.2, v=0.25)\n"
REGS = Registers(done=24, result=25, watchdog=24, epoch=25, watchdog_s=0.1)
CONTACT_Z_MM = 40.0
STIFFNESS_N_PER_MM = 200.0


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class SpringWorld(World):
    """A load cell that reads a stiff contact below ``CONTACT_Z_MM``."""

    def force_n(self) -> float:
        with self.lock:
            return max(0.0, CONTACT_Z_MM - self.tcp().z_mm) * STIFFNESS_N_PER_MM


def controller(world: World, fraction: float) -> tuple[Controller, Clock]:
    clock = Clock()
    ctl = Controller(world, robot_mode=RobotMode.RUNNING, clock=clock)
    ctl.write_inputs({"speed_slider_mask": 1, "speed_slider_fraction": fraction})
    return ctl, clock


def run_until(ctl: Controller, clock: Clock, done: object, limit_s: float = 60.0) -> float:
    """Tick the controller until ``done()``; the sim time it took."""
    start = ctl.sim_time()
    while not done():  # type: ignore[operator]
        assert ctl.sim_time() - start < limit_s
        clock.t += TICK_S
        ctl.step()
    return ctl.sim_time() - start


def movel_time(fraction: float) -> tuple[float, float, Pose]:
    ctl, clock = controller(ForceWorld(), fraction)
    assert ctl.accept_program(MOVE) is None
    peak = 0.0

    def done() -> bool:
        nonlocal peak
        peak = max(peak, abs(ctl.speed[0]) + abs(ctl.speed[1]) + abs(ctl.speed[2]))
        return ctl.runtime == RuntimeState.STOPPED

    return run_until(ctl, clock, done), peak, ctl.world.tcp()


def test_a_movel_at_half_speed_takes_twice_the_time_on_the_same_path() -> None:
    full, peak_full, end_full = movel_time(1.0)
    half, peak_half, end_half = movel_time(0.5)
    assert half / full == pytest.approx(2.0, rel=0.01)
    assert peak_half / peak_full == pytest.approx(0.5, rel=0.01)
    assert end_half == end_full  # the same target, exactly


def test_the_slider_changed_mid_move_slows_the_rest() -> None:
    ctl, clock = controller(ForceWorld(), 1.0)
    assert ctl.accept_program(MOVE) is None
    run_until(ctl, clock, lambda: ctl.sim_time() >= 0.5)
    ctl.write_inputs({"speed_slider_mask": 1, "speed_slider_fraction": 0.25})
    rest = run_until(ctl, clock, lambda: ctl.runtime == RuntimeState.STOPPED)
    full, _, _ = movel_time(1.0)
    assert rest == pytest.approx((full - 0.5) * 4, rel=0.02)
    ctl.write_inputs({"speed_slider_mask": 0, "speed_slider_fraction": 1.0})  # mask off
    assert ctl.speed_fraction == 0.25


def press(fraction: float) -> tuple[float, float, StopReason | None]:
    """A press from 10 mm above the contact, the watchdog fed every tick: sim time to its
    stop, the highest force, the reason."""
    world = SpringWorld()
    world.set_tcp(Pose(x_mm=300.0, y_mm=100.0, z_mm=CONTACT_Z_MM + 10.0))
    ctl, clock = controller(world, fraction)
    text = press_program(
        7,
        bottom_z_m=0.0,
        force_n=20.0,
        speed_m_s=0.01,
        accel_m_s2=0.5,
        backoff_m=0.002,
        regs=REGS,
    )
    feed = 0

    def fed() -> bool:
        nonlocal feed
        feed += 1
        ctl.write_inputs({"input_int_register_24": feed, "input_int_register_25": 7})
        return ctl.int_registers[REGS.done] == 7

    ctl.write_inputs({"input_int_register_24": feed, "input_int_register_25": 7})
    assert ctl.accept_program(text) is None
    took = run_until(ctl, clock, fed)
    record = ctl.presses[-1]
    return took, record.max_force_n, record.reason


def test_a_slowed_press_still_stops_at_its_force() -> None:
    full, force_full, why_full = press(1.0)
    half, force_half, why_half = press(0.5)
    assert why_full == why_half == StopReason.FORCE
    assert half / full == pytest.approx(2.0, rel=0.1)  # 10 mm at half the speed
    assert 20.0 <= force_half <= force_full  # slower: no more overshoot than at full speed
    # stopl at 0.5 m/s^2 from 10 mm/s runs on 0.1 mm (the same path at any slider), plus
    # at most one cycle's 0.02 mm before the force is read
    assert force_full <= 20.0 + STIFFNESS_N_PER_MM * (0.1 + 0.02) + 1.0


def test_a_press_replaced_by_a_stop_leaves_the_arm_still() -> None:
    """The client stops a descending press (its own load cell reached the force first):
    the press's speedl ends with its program, so the stop completes with the TCP still
    (the reported speed stayed the press's, and the driver's stop timed out)."""
    world = SpringWorld()
    world.set_tcp(Pose(x_mm=300.0, y_mm=100.0, z_mm=CONTACT_Z_MM + 10.0))
    ctl, clock = controller(world, 1.0)
    feed = 0
    ctl.write_inputs({"input_int_register_24": feed, "input_int_register_25": 7})
    text = press_program(
        7, bottom_z_m=0.0, force_n=200.0, speed_m_s=0.01, accel_m_s2=0.5, backoff_m=0.002, regs=REGS
    )
    assert ctl.accept_program(text) is None

    def fed() -> bool:
        nonlocal feed
        feed += 1
        ctl.write_inputs({"input_int_register_24": feed})
        return world.force_n() > 5.0  # in contact, descending

    run_until(ctl, clock, fed)
    assert ctl.speed[2] < 0.0
    assert ctl.accept_program(stop_program(8, 0.5, REGS.done)) is None
    run_until(ctl, clock, lambda: ctl.int_registers[REGS.done] == 8)
    assert ctl.speed == (0.0,) * 6
    z = world.tcp().z_mm
    run_until(ctl, clock, lambda: ctl.sim_time() > 1.0)
    assert world.tcp().z_mm == z
