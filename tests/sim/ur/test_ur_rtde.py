"""ur_rtde (SDU Robotics' client library, a dev dependency) against the simulated cell on
the controller's standard ports: the dashboard, receive and IO interfaces as its users
call them, and the control interface refused without a hang.

ur_rtde's calls hold the GIL while they block on their sockets, so each client runs in a
child Python process (``run_client``) while the cell runs here: an in-process client would
starve the simulator's event loop. The child prints one JSON line, the test compares it
with the world.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.ur.script import pose_to_ur, rotvec_to_matrix
from eif_exec.core.geometry import Pose
from sim.cell import SimCell
from sim.config import SimArmPorts, SimConfig, SimPorts, SimSupportArm
from sim.ur import kinematics

pytest.importorskip("rtde_receive", reason="ur_rtde is not installed (pip install -e .[dev])")

PORTS = {
    "dashboard": 29999,
    "primary": 30001,
    "secondary": 30002,
    "realtime": 30003,
    "rtde": 30004,
}
CLIENT_TIMEOUT_S = 60.0  # a child that has not answered by then is hung (generous: loaded CI)
REACHABLE = Pose(x_mm=300.0, y_mm=100.0, z_mm=50.0)  # over the board, the tool down


def _ports_free() -> bool:
    for port in PORTS.values():
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


PICK = (  # a program file the simulator plays: URScript of its subset, 50 mm down
    "def pick():\n  movel(p[0.0, 0.0, 0.15, 3.141592653589793, 0.0, 0.0], a=0.5, v=0.05)\nend\n"
)


@pytest.fixture
def cell(tmp_path: Path) -> Iterator[SimCell]:
    if not _ports_free():
        pytest.skip("the UR standard ports (29999, 30001-30004) are taken on this machine")
    (tmp_path / "pick.urp").write_text(PICK)
    config = SimConfig(ports=SimPorts(**PORTS), time_scale=1.0, programs_dir=str(tmp_path))
    with SimCell(config) as sim:
        yield sim


def run_client(code: str) -> Any:
    """Run ``code`` (which ends by printing one JSON line) in a child Python process."""
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=CLIENT_TIMEOUT_S,
        check=False,
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith(("{", "["))]
    assert lines, f"client printed no result (rc {done.returncode}): {done.stderr[-2000:]}"
    return json.loads(lines[-1])


def test_receive_interface_reads_the_world(cell: SimCell) -> None:
    cell.world.set_tcp(REACHABLE)
    got = run_client(
        """
import json, time, rtde_receive
r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
t0 = r.getTimestamp()
time.sleep(0.5)
print(json.dumps({"pose": r.getActualTCPPose(), "q": r.getActualQ(),
                  "t0": t0, "t1": r.getTimestamp(), "mode": r.getRobotMode(),
                  "safety": r.getSafetyMode(), "scaling": r.getSpeedScaling()}))
"""
    )
    want = pose_to_ur(REACHABLE)
    assert np.allclose(got["pose"], want, atol=1e-9)
    # the joints are a UR5e's whose forward kinematics is the reported pose
    fk = kinematics.forward(tuple(got["q"]))
    assert np.allclose(fk[:3], want[:3], atol=1e-6)
    angle = np.linalg.norm(
        (rotvec_to_matrix(np.array(fk[3:])) @ rotvec_to_matrix(np.array(want[3:])).T) - np.eye(3)
    )
    assert angle < 1e-6
    assert got["t1"] > got["t0"]
    assert (got["mode"], got["safety"], got["scaling"]) == (3, 1, 1.0)  # POWER_OFF, NORMAL


def test_several_receive_clients_at_once(cell: SimCell) -> None:
    got = run_client(
        """
import json, rtde_receive
a = rtde_receive.RTDEReceiveInterface("127.0.0.1", 125.0)
b = rtde_receive.RTDEReceiveInterface("127.0.0.1", 50.0, ["timestamp", "actual_TCP_pose",
    "actual_digital_output_bits", "joint_temperatures"])
print(json.dumps([a.getActualTCPPose(), b.getActualTCPPose(), b.getJointTemperatures()]))
"""
    )
    want = pose_to_ur(cell.world.tcp())
    assert np.allclose(got[0], want)
    assert np.allclose(got[1], want)
    assert got[2] == [30.0] * 6  # a documented constant


def test_dashboard_client_every_command(cell: SimCell) -> None:
    got = run_client(
        """
import json, time, dashboard_client
d = dashboard_client.DashboardClient("127.0.0.1")
d.connect()
out = {"connected": d.isConnected(), "serial": d.getSerialNumber(),
       "model": d.getRobotModel(), "version": d.polyscopeVersion(),
       "remote": d.isInRemoteControl(), "state0": d.programState(),
       "loaded0": d.getLoadedProgram(), "saved0": d.isProgramSaved()}
d.powerOn()
d.brakeRelease()
deadline = time.monotonic() + 30  # 1 s of the controller's: generous for a loaded machine
while d.robotmode() != "Robotmode: RUNNING" and time.monotonic() < deadline:
    time.sleep(0.05)
out["mode"] = d.robotmode()
out["safety"] = d.safetystatus()
out["safetymode"] = d.safetymode()
out["running"] = d.running()
try:
    d.loadURP("missing.urp")
except RuntimeError as e:
    out["missing"] = str(e)
d.loadURP("pick.urp")
out["loaded"] = d.getLoadedProgram()
out["state"] = d.programState()
d.play()
out["playing"] = d.programState()
deadline = time.monotonic() + 30
while d.programState() != "STOPPED pick.urp" and time.monotonic() < deadline:
    time.sleep(0.05)
out["played"] = d.programState()
d.isProgramSaved()  # ur_rtde 1.6.5 answers False to the documented "true <name>" reply
d.send("isProgramSaved\\n")
out["saved"] = d.receive()
d.addToLog("hello from ur_rtde")
d.closeSafetyPopup()
d.closePopup()
d.popup("a popup")
d.unlockProtectiveStop()
d.powerOff()
out["off"] = d.robotmode()
d.disconnect()
print(json.dumps(out))
"""
    )
    assert got["connected"] is True
    assert got["serial"].startswith("20")
    assert got["serial"].isdigit()
    assert got["model"] == "UR5"
    assert got["version"] == "5.11.0.108249"  # parsed out of "URSoftware 5.11.0.108249 (...)"
    assert got["remote"] is True
    assert got["state0"] == "STOPPED <unnamed>"
    assert got["loaded0"] == "No program loaded"
    assert got["saved0"] is False
    assert got["mode"] == "Robotmode: RUNNING"
    assert got["safety"] == "Safetystatus: NORMAL"
    assert got["safetymode"] == "Safetymode: NORMAL"
    assert got["running"] is False
    assert got["loaded"] == "Loaded program: /programs/pick.urp"
    assert got["state"] == "STOPPED pick.urp"
    assert "File not found: /programs/missing.urp" in got["missing"]
    assert got["playing"] == "PLAYING pick.urp"
    assert got["played"] == "STOPPED pick.urp"
    assert cell.world.tcp().z_mm == pytest.approx(150.0)  # the program moved the arm
    assert got["saved"].strip() == "true pick.urp"  # UR's "true|false <program name>"
    assert got["off"] == "Robotmode: POWER_OFF"
    assert "hello from ur_rtde" in cell.ur.controller.log


def test_io_interface_sets_a_digital_output(cell: SimCell) -> None:
    got = run_client(
        """
import json, time, rtde_io, rtde_receive
io = rtde_io.RTDEIOInterface("127.0.0.1")
r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
before = r.getDigitalOutState(3)
ok = io.setStandardDigitalOut(3, True) and io.setConfigurableDigitalOut(1, True)
io.setSpeedSlider(0.25)
deadline = time.monotonic() + 30  # each write is a package of its own: until all are in
while time.monotonic() < deadline and not (
    r.getActualDigitalOutputBits() == (1 << 3) | (1 << 9)
    and abs(r.getTargetSpeedFraction() - 0.25) < 1e-9
    and abs(r.getSpeedScaling() - 0.25) < 1e-9
):
    time.sleep(0.02)
print(json.dumps({"ok": ok, "before": before, "after": r.getDigitalOutState(3),
                  "bits": r.getActualDigitalOutputBits(),
                  "fraction": r.getTargetSpeedFraction(),
                  "scaling": r.getSpeedScaling()}))
"""
    )
    assert got["ok"] is True
    assert got["before"] is False
    assert got["after"] is True
    assert got["bits"] == (1 << 3) | (1 << 9)  # standard 3, configurable 1 (bit 8 + 1)
    assert math.isclose(got["fraction"], 0.25)
    assert math.isclose(got["scaling"], 0.25)  # the slider applied to motion
    assert cell.ur.controller.digital_outputs == (1 << 3) | (1 << 9)


def test_control_interface_is_refused_promptly_and_logged(cell: SimCell) -> None:
    """RTDEControlInterface uploads its own URScript (1175 lines) to port 30003: the
    simulator refuses it (a runtime exception, a line in the controller's log) and ur_rtde
    gives up after its own 5 s instead of hanging."""
    got = run_client(
        """
import json, rtde_control
try:
    rtde_control.RTDEControlInterface("127.0.0.1")
    print(json.dumps({"error": None}))
except RuntimeError as e:
    print(json.dumps({"error": str(e)}))
"""
    )
    assert "Failed to start control script" in got["error"]
    refused = [line for line in cell.ur.controller.log if line.startswith("Runtime exception")]
    assert len(refused) == 1  # the whole script, once
    assert "unsupported statement" in refused[0]
    assert cell.ur.runtime_state.name == "STOPPED"


def test_a_second_io_interface_gets_in_use(cell: SimCell) -> None:
    """Two RTDEIOInterfaces want the same inputs: the controller answers IN_USE to the
    second, which ur_rtde reports; once the first disconnects, a third gets them."""
    got = run_client(
        """
import json, rtde_io
first = rtde_io.RTDEIOInterface("127.0.0.1")
try:
    rtde_io.RTDEIOInterface("127.0.0.1")
    second = None
except RuntimeError as e:
    second = str(e)
first.disconnect()
third = rtde_io.RTDEIOInterface("127.0.0.1")
ok = third.setStandardDigitalOut(2, True)
print(json.dumps({"second": second, "third": ok}))
"""
    )
    assert got["second"] is not None
    assert "input registers are already in use" in got["second"]
    assert got["third"] is True


SUPPORT_HOST = "127.0.0.2"
"""The support arm's controller: a second UR at an address of its own, on the same standard
ports (ur_rtde reaches RTDE on 30004 only)."""


def _ports_free_at(host: str) -> bool:
    for port in PORTS.values():
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


@pytest.fixture
def two_arms() -> Iterator[SimCell]:
    if not (_ports_free() and _ports_free_at(SUPPORT_HOST)):
        pytest.skip(f"the UR standard ports are taken on 127.0.0.1 or {SUPPORT_HOST}")
    support = SimSupportArm(enabled=True, host=SUPPORT_HOST, ports=SimArmPorts(**PORTS))
    config = SimConfig(ports=SimPorts(**PORTS), time_scale=1.0, support_arm=support)
    with SimCell(config) as sim:
        yield sim


def test_both_controllers_answer_ur_rtde_at_once(two_arms: SimCell) -> None:
    """The main arm's controller and the support arm's, served at once on the standard
    ports of two addresses: ur_rtde's receive, IO and dashboard clients of each, connected
    together, read each its own arm (the tool's TCP, the pusher's) and act on it alone."""
    sim = two_arms
    assert sim.support is not None
    assert sim.pusher is not None
    sim.world.set_tcp(REACHABLE)
    assert sim.ports["support_rtde"] == PORTS["rtde"]
    got = run_client(
        f"""
import json, time, dashboard_client, rtde_io, rtde_receive
hosts = {{"main": "127.0.0.1", "support": "{SUPPORT_HOST}"}}
recv = {{k: rtde_receive.RTDEReceiveInterface(h) for k, h in hosts.items()}}
dash = {{k: dashboard_client.DashboardClient(h) for k, h in hosts.items()}}
for d in dash.values():
    d.connect()
io = {{k: rtde_io.RTDEIOInterface(h) for k, h in hosts.items()}}
out = {{"pose": {{k: r.getActualTCPPose() for k, r in recv.items()}},
        "mode0": {{k: d.robotmode() for k, d in dash.items()}}}}
dash["support"].powerOn()
dash["support"].brakeRelease()
deadline = time.monotonic() + 30
while dash["support"].robotmode() != "Robotmode: RUNNING" and time.monotonic() < deadline:
    time.sleep(0.05)
out["mode"] = {{k: d.robotmode() for k, d in dash.items()}}
while recv["support"].getRobotMode() != 7 and time.monotonic() < deadline:
    time.sleep(0.02)  # RTDE's next package after the dashboard's answer: not at once
out["rtde_mode"] = {{k: r.getRobotMode() for k, r in recv.items()}}
out["io"] = io["support"].setStandardDigitalOut(5, True)
deadline = time.monotonic() + 30
while not recv["support"].getDigitalOutState(5) and time.monotonic() < deadline:
    time.sleep(0.02)
out["bits"] = {{k: r.getActualDigitalOutputBits() for k, r in recv.items()}}
for d in dash.values():
    d.disconnect()
print(json.dumps(out))
"""
    )
    assert np.allclose(got["pose"]["main"], pose_to_ur(REACHABLE), atol=1e-9)
    assert np.allclose(got["pose"]["support"], pose_to_ur(sim.pusher.tcp()), atol=1e-9)
    assert not np.allclose(got["pose"]["main"], got["pose"]["support"], atol=1e-3)
    assert got["mode0"] == {"main": "Robotmode: POWER_OFF", "support": "Robotmode: POWER_OFF"}
    # powered on and released through the support arm's Dashboard: that arm alone
    assert got["mode"] == {"main": "Robotmode: POWER_OFF", "support": "Robotmode: RUNNING"}
    assert got["rtde_mode"] == {"main": 3, "support": 7}  # POWER_OFF, RUNNING
    assert got["io"] is True
    assert got["bits"] == {"main": 0, "support": 1 << 5}
    assert sim.support.controller.digital_outputs == 1 << 5
    assert sim.ur.controller.digital_outputs == 0
