"""The simulated controller's pendant over real sockets: each action puts the controller in
the state a UR controller is in, and the controller behaves as UR's does there (local
control refuses Dashboard commands with UR's reply and ignores scripts; a disabled service
refuses connections; a protective stop unlocks no sooner than 5 s after it; a safeguard
stop pauses the program and its clearing resumes it; an emergency stop powers off)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.asyncloop import LoopThread
from drivers.ur import dashboard as dash
from drivers.ur.states import RobotMode, RuntimeState, SafetyStatus
from sim.ur import UrServer
from sim.ur.pendant import PendantServer, send
from tests.conftest import REPO, ForceWorld

TIME_SCALE = 10.0
HANG_S = 30.0


class Rig:
    def __init__(self, loop: LoopThread, server: UrServer, ports: dict[str, int]) -> None:
        self.loop, self.server, self.ports = loop, server, ports

    def pendant(self, action: str) -> dict[str, object]:
        reply = send("127.0.0.1", self.ports["pendant"], action)
        verdict, _, rest = reply.partition(" ")
        assert verdict == "ok", reply
        state: dict[str, object] = json.loads(rest)
        return state

    def dashboard(self, *commands: str) -> list[str]:
        """One connection: the replies to ``commands``, in order."""
        with socket.create_connection(("127.0.0.1", self.ports["dashboard"]), timeout=5) as s:
            f = s.makefile("rw", encoding="utf-8", newline="\n")
            assert f.readline().strip() == dash.GREETING
            replies = []
            for c in commands:
                f.write(c + "\n")
                f.flush()
                replies.append(f.readline().strip())
            return replies


@pytest.fixture
def rig() -> Iterator[Rig]:
    world = ForceWorld()
    with LoopThread("ur-sim") as loop:
        server = UrServer(world, time_scale=TIME_SCALE, robot_mode=RobotMode.RUNNING)
        ports = loop.run(server.start())
        pendant = PendantServer(server)
        ports["pendant"] = loop.run(pendant.start())
        try:
            yield Rig(loop, server, ports)
        finally:
            loop.run(pendant.stop())
            loop.run(server.stop())


def wait_until(predicate: object, timeout_s: float = HANG_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_local_control_refuses_dashboard_commands_with_urs_reply(rig: Rig) -> None:
    assert rig.dashboard("is in remote control") == ["true"]
    state = rig.pendant("local")
    assert state["remote_control"] is False
    replies = rig.dashboard("is in remote control", "power off", "robotmode", "play", "stop")
    assert replies[0] == "false"
    assert replies[1] == dash.REPLY_NOT_REMOTE
    assert replies[2] == "Robotmode: RUNNING"  # reading is allowed, and nothing changed
    assert replies[3:] == [dash.REPLY_NOT_REMOTE] * 2
    assert rig.server.robot_mode == RobotMode.RUNNING


def test_a_connection_opened_in_local_control_refuses_until_it_reconnects(rig: Rig) -> None:
    rig.pendant("local")
    with socket.create_connection(("127.0.0.1", rig.ports["dashboard"]), timeout=5) as s:
        f = s.makefile("rw", encoding="utf-8", newline="\n")
        f.readline()
        rig.pendant("remote")
        f.write("power off\n")
        f.flush()
        assert f.readline().strip() == dash.REPLY_NOT_REMOTE  # "... and reconnect"
    assert rig.dashboard("power off") == [dash.REPLY_POWERING_OFF]


def test_local_control_ignores_scripts_on_the_primary_port(rig: Rig) -> None:
    rig.pendant("local")
    with socket.create_connection(("127.0.0.1", rig.ports["primary"]), timeout=5) as s:
        s.sendall(b"write_output_integer_register(30, 7)\n")
        wait_until(lambda: rig.server.controller.ignored_programs == 1)
    assert rig.server.output_int_register(30) == 0  # not run
    assert rig.server.rejected == []  # and no runtime exception
    assert "Program ignored: the robot is in local control" in rig.server.controller.log


def _closed(sock: socket.socket) -> bool:
    """Read to the end: True once the peer closed or reset the connection."""
    try:
        while sock.recv(4096):
            pass
    except ConnectionResetError:
        pass
    return True


@pytest.mark.parametrize("service", ["dashboard", "primary", "secondary", "rtde", "realtime"])
def test_a_disabled_service_refuses_connections(rig: Rig, service: str) -> None:
    port = rig.ports[service]
    open_one = socket.create_connection(("127.0.0.1", port), timeout=5)
    state = rig.pendant(f"disable-service {service}")
    assert state["disabled_services"] == [service]
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=5)
    open_one.settimeout(5)
    assert _closed(open_one)  # the open connection was dropped
    open_one.close()
    assert rig.pendant(f"enable-service {service}")["disabled_services"] == []
    socket.create_connection(("127.0.0.1", port), timeout=5).close()


def test_a_protective_stop_unlocks_no_sooner_than_5_s_after_it(rig: Rig) -> None:
    state = rig.pendant("protective-stop")
    at = rig.server.sim_time()
    assert state["safety_status"] == "PROTECTIVE_STOP"
    assert rig.dashboard("unlock protective stop") == [dash.REPLY_UNLOCK_TOO_SOON]
    wait_until(lambda: rig.server.sim_time() - at > 5.0)
    assert rig.dashboard("unlock protective stop") == [dash.REPLY_UNLOCKING]
    assert rig.server.safety_status == SafetyStatus.NORMAL


def test_a_safeguard_stop_pauses_the_program_and_its_clearing_resumes_it(rig: Rig) -> None:
    with socket.create_connection(("127.0.0.1", rig.ports["primary"]), timeout=5) as s:
        s.sendall(b"movel(p[0.3, 0, 0.2, 3.14159, 0, 0], a=0.5, v=0.05)\n")
        wait_until(lambda: rig.server.world.tcp().x_mm > 5.0)
    state = rig.pendant("safeguard-stop")
    assert state["safety_status"] == "SAFEGUARD_STOP"
    assert state["runtime_state"] == "PAUSED"
    here = rig.server.world.tcp()
    time.sleep(0.2)
    assert rig.server.world.tcp() == here  # halted
    state = rig.pendant("safeguard-clear")
    assert (state["safety_status"], state["runtime_state"]) == ("NORMAL", "PLAYING")
    wait_until(lambda: rig.server.runtime_state == RuntimeState.STOPPED)
    assert rig.server.world.tcp().x_mm == pytest.approx(300.0)  # went on to its target


def test_an_emergency_stop_powers_off_until_released_and_powered_on(rig: Rig) -> None:
    state = rig.pendant("estop")
    assert (state["safety_status"], state["robot_mode"]) == ("ROBOT_EMERGENCY_STOP", "POWER_OFF")
    rig.dashboard("power on", "brake release")
    time.sleep(0.3)  # 3 s of sim time: it would be running by now
    assert rig.server.robot_mode == RobotMode.POWER_OFF  # e-stopped: no power
    state = rig.pendant("estop-release")
    assert (state["safety_status"], state["robot_mode"]) == ("NORMAL", "POWER_OFF")
    rig.dashboard("brake release")
    wait_until(lambda: rig.server.robot_mode.name == "RUNNING")


def test_power_off_and_the_speed_slider(rig: Rig) -> None:
    assert rig.pendant("speed 0")["speed_fraction"] == 0.0
    assert rig.pendant("speed 0.25")["speed_fraction"] == 0.25
    assert rig.pendant("power-off")["robot_mode"] == "POWER_OFF"


@pytest.mark.parametrize(
    ("line", "why"),
    [
        ("dance", "unknown action 'dance'"),
        ("speed", "usage: speed FRACTION"),
        ("speed 1.5", "speed: 1.5 is not between 0 and 1"),
        ("speed fast", "speed: not a number: 'fast'"),
        ("disable-service modbus", "unknown service 'modbus'"),
        ("local now", "usage: local"),
    ],
)
def test_a_bad_action_says_what_is_wrong(rig: Rig, line: str, why: str) -> None:
    reply = send("127.0.0.1", rig.ports["pendant"], line)
    assert reply.startswith(f"error {why}"), reply


def test_eif_exec_sim_pendant_acts_on_a_separate_sim_serve(tmp_path: Path) -> None:
    """``eif-exec sim pendant --cell CELL.yaml ACTION`` against ``eif-exec sim serve`` in a
    process of its own: the action's state printed, the controller in it."""
    cell = tmp_path / "cell.yaml"
    serve = subprocess.Popen(
        [sys.executable, "-m", "eif_exec", "sim", "serve", "--cell-out", str(cell)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert serve.stdout is not None
        ports = json.loads(serve.stdout.readline())

        def pendant(*action: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run(
                [sys.executable, "-m", "eif_exec", "sim", "pendant", "--cell", str(cell), *action],
                cwd=REPO, capture_output=True, text=True, timeout=HANG_S, check=False,
            )  # fmt: skip

        done = pendant("local")
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["remote_control"] is False
        with socket.create_connection(("127.0.0.1", ports["dashboard"]), timeout=5) as s:
            f = s.makefile("rw", encoding="utf-8", newline="\n")
            f.readline()
            f.write("is in remote control\n")
            f.flush()
            assert f.readline().strip() == "false"
        refused = pendant("speed", "2")
        assert refused.returncode == 1
        assert "speed: 2 is not between 0 and 1" in refused.stderr
    finally:
        serve.send_signal(signal.SIGTERM)
        serve.wait(HANG_S)
        if serve.stdout is not None:
            serve.stdout.close()
    gone = subprocess.run(
        [sys.executable, "-m", "eif_exec", "sim", "pendant", "--cell", str(cell), "state"],
        cwd=REPO, capture_output=True, text=True, timeout=HANG_S, check=False,
    )  # fmt: skip
    assert gone.returncode == 1
    assert "the simulator's pendant at 127.0.0.1:" in gone.stderr  # not running: says where
