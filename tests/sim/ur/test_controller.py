"""The simulated controller's safety: a load over the limit protective-stops, and the stop
unlocks only after its delay."""

from __future__ import annotations

import select
import socket
import time

import pytest

from .support import TIME_SCALE, Lines, Sim, wait_for


def test_protective_stop_and_unlock_delay(running: Sim) -> None:
    d = Lines(running.ports["dashboard"])
    try:
        d.read()
        running.world.force = running.server.force_limit_n + 1.0  # pressing too hard
        wait_for(lambda: d.ask("safetystatus") == "Safetystatus: PROTECTIVE_STOP")
        running.world.force = 0.0
        assert d.ask("unlock protective stop").startswith("Cannot unlock protective stop")
        time.sleep(6.0 / TIME_SCALE)  # 5 s of sim time, with margin
        assert d.ask("unlock protective stop") == "Protective stop releasing"
        assert d.ask("safetystatus") == "Safetystatus: NORMAL"
        assert d.ask("robotmode") == "Robotmode: RUNNING"
    finally:
        d.close()


def test_a_frozen_controller_answers_and_moves_nothing_until_it_thaws(running: Sim) -> None:
    d = Lines(running.ports["dashboard"])
    s = socket.create_connection(("127.0.0.1", running.ports["secondary"]), timeout=2.0)
    try:
        d.read()
        running.server.freeze(0.5)
        t0 = running.server.sim_time()
        s.sendall(b"movel(p[0.1, 0.05, 0.15, 3.141592653589793, 0.0, 0.0], a=0.5, v=0.1)\n")
        d.sock.sendall(b"robotmode\n")
        assert select.select([d.sock], [], [], 0.2)[0] == []  # no answer while frozen
        assert running.world.tcp().z_mm == 200.0  # the move waits in the socket
        assert running.server.sim_time() == t0  # the clock stands still
        assert d.read() == "Robotmode: RUNNING"  # answered once thawed
        wait_for(lambda: running.world.tcp().z_mm == pytest.approx(150.0))
    finally:
        s.close()
        d.close()
