"""The simulated controller's safety: a load over the limit protective-stops, and the stop
unlocks only after its delay."""

from __future__ import annotations

import time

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
