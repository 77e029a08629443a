"""A process that drives a simulated cell killed mid-press: what the tests of
``eif-exec worker`` and of the embedded service's worker check the controller did."""

from __future__ import annotations

import signal
import subprocess
import time

from drivers.ur.script import StopReason
from drivers.ur.states import RuntimeState
from sim.cell import SimCell
from sim.ur.controller import PressRecord
from sim.world import World


def kill_mid_press(
    process: subprocess.Popen[bytes] | subprocess.Popen[str],
    sim: SimCell,
    world: World,
    timeout_s: float = 120.0,
) -> PressRecord:
    """SIGKILL ``process`` once the tool touches a brick; then wait until the controller's
    press program has ended and the controller runs nothing, and check that the arm holds
    still for a second. The press, which the watchdog stopped and backed off."""
    deadline = time.monotonic() + timeout_s
    while world.force_n() <= 0.0:  # until the tool touches the brick
        assert process.poll() is None, "the process driving the cell stopped"
        assert time.monotonic() < deadline, "the cell never pressed"
        time.sleep(0.001)
    process.send_signal(signal.SIGKILL)
    process.wait(10.0)
    while sim.ur.presses[-1].ended_at is None:
        assert time.monotonic() < deadline, "the press program did not end"
        time.sleep(0.01)
    while sim.ur.runtime_state != RuntimeState.STOPPED:
        assert time.monotonic() < deadline, "the controller still runs a program"
        time.sleep(0.01)
    tcp = world.tcp()
    time.sleep(1.0)  # nothing queued on the controller moves the arm later
    assert world.tcp() == tcp, "the arm moved after the process had died"
    press = sim.ur.presses[-1]
    assert press.reason == StopReason.WATCHDOG
    assert press.backed_off
    assert world.force_n() < press.max_force_n  # eased off, not pressing on
    return press
