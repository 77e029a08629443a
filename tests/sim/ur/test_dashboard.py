"""The simulated Dashboard server: power, brakes, status and program commands, quit."""

from __future__ import annotations

from .support import GREETING, Lines, Sim, wait_for


def test_dashboard_commands(sim: Sim) -> None:
    d = Lines(sim.ports["dashboard"])
    try:
        assert d.file.readline() == GREETING
        assert d.ask("robotmode") == "Robotmode: POWER_OFF"
        assert d.ask("power on") == "Powering on"
        wait_for(lambda: d.ask("robotmode") == "Robotmode: IDLE")
        assert d.ask("brake release") == "Brake releasing"
        wait_for(lambda: d.ask("robotmode") == "Robotmode: RUNNING")
        assert d.ask("safetystatus") == "Safetystatus: NORMAL"
        assert d.ask("SafetyMode") == "Safetymode: NORMAL"
        assert d.ask("running") == "Program running: false"
        assert d.ask("play") == "Failed to execute: play"
        assert d.ask("stop") == "Failed to execute: stop"
        assert d.ask("close safety popup") == "closing safety popup"
        assert d.ask("is in remote control") == "true"
        assert d.ask("make coffee") == "could not understand: 'make coffee'"
        assert d.ask("quit") == "Disconnected"
        assert d.file.readline() == b""  # closed by the server
    finally:
        d.close()
