"""The pre-job checks over real sockets: each state the simulator's pendant puts the
controller in before a job gives the job its message (what the operator must do) and no
motion; a job runs once the state is cleared."""

from __future__ import annotations

import re

import pytest

from drivers.ur.arm import UrArm
from eif_exec.executor.runner import Job
from sim.ur.pendant import send
from tests.eif_exec.executor.conftest import Rig, rig


def pendant(r: Rig, action: str) -> None:
    reply = send("127.0.0.1", r.sim.ports["pendant"], action)
    assert reply.startswith("ok "), reply


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ("local", "switch it to Remote Control on the pendant"),
        ("protective-stop", "inspect the cause of the protective stop"),
        ("safeguard-stop", "clear the safeguard's cause"),
        ("estop", "release the emergency stop, then power the arm on"),
        ("power-off", "power the arm on and release its brakes"),
        ("speed 0", "the speed slider is at 0 %"),
        (
            "disable-service rtde",
            "RTDE 127.0.0.1:\\d+ refused the connection .*Settings > Security > Services",
        ),
        ("disable-service dashboard", "Dashboard 127.0.0.1:\\d+ refused the connection .*Services"),
        ("disable-service primary", "primary 127.0.0.1:\\d+ refused the connection .*Services"),
    ],
)
def test_a_pendant_action_before_a_job_gives_its_message_and_no_motion(
    action: str, message: str
) -> None:
    with rig() as r:
        start = r.world.tcp()
        pendant(r, action)
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state == "interrupted"
        assert result.error is not None
        assert re.search(message, result.error), result.error
        assert r.sim.ur.moves == [], "a move was sent"
        assert r.world.tcp() == start, "the arm moved"


def test_the_checks_pass_on_a_ready_cell_and_the_payload_is_read_back() -> None:
    with rig() as r:
        arm = r.cell.arm
        assert isinstance(arm, UrArm)
        arm.config = arm.config.model_copy(update={"payload_kg": 1.25})
        checks = {c.name: c for c in arm.preflight()}
        assert all(c.ok for c in checks.values()), checks
        assert set(checks) == {
            "dashboard", "primary", "rtde", "controller version", "remote control",
            "robot mode", "safety status", "speed slider", "payload",
        }  # fmt: skip
        assert checks["payload"].detail.startswith("the controller has 1.250 kg")
        assert r.sim.ur.controller.payload_kg == 1.25


def test_back_in_remote_control_the_job_runs() -> None:
    """The Dashboard connection opened before the switch keeps being refused on a real
    controller: the checks reconnect it, and the job runs."""
    with rig() as r:
        pendant(r, "local")
        assert Job("j", r.program, r.cell, r.bus).run().state == "interrupted"
        pendant(r, "remote")
        result = Job("j2", r.program, r.cell, r.bus).run()
        assert result.state == "completed", result.error
        assert r.sim.ur.moves
