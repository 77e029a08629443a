"""``open_cell``: one way to bring a cell up, for the CLI, the service and the experiments."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from drivers.errors import DeviceError
from eif_exec.cell.config import CellConfig, dump_cell_config
from eif_exec.cell.open import LocalCell, open_cell
from sim.cell import SimCell
from sim.config import SimConfig

FAST = SimConfig(time_scale=50.0)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def unreachable_cell() -> CellConfig:
    port = _closed_port()
    return CellConfig.model_validate(
        {
            "name": "nowhere",
            "arm": {"type": "ur", "dashboard_port": port, "timeout_s": 0.5},
            "tool": {"type": "modbus", "port": port, "timeout_s": 0.5, "retries": 0},
            "camera": {"type": "http", "url": f"http://127.0.0.1:{port}/snapshot.jpg"},
        }
    )


def test_a_simulated_cell_is_started_connected_and_stopped_in_order() -> None:
    sim = SimCell(FAST)
    assert isinstance(sim, LocalCell)
    with open_cell(sim) as opened:
        assert opened.local is sim
        assert opened.cell.is_connected
        assert opened.fault is None
        assert opened.cell.name == opened.config.name == "simulated cell"
        assert opened.cell.board == sim.world.plates["board"].nominal
        assert dict(opened.cell.device_types) == {"arm": "ur", "tool": "modbus", "camera": "http"}
        opened.cell.tool.set_led(True, 40)
        assert sim.world.tool.led_brightness_pct == 40
        cell = opened.cell
    assert not cell.is_connected
    with pytest.raises(ConnectionRefusedError):  # the simulated controller is gone
        socket.create_connection(("127.0.0.1", sim.ports["dashboard"]), timeout=1).close()


def test_a_cell_that_cannot_connect_raises_and_leaves_nothing_open(tmp_path: Path) -> None:
    path = tmp_path / "cell.yaml"
    dump_cell_config(unreachable_cell(), path)
    with pytest.raises(DeviceError), open_cell(path):
        pytest.fail("open_cell returned a cell that did not connect")


def test_a_service_may_take_a_cell_that_did_not_connect() -> None:
    with open_cell(unreachable_cell(), require_connected=False) as opened:
        assert not opened.cell.is_connected
        assert opened.fault


def test_a_failing_local_cell_is_stopped_again() -> None:
    class Local:
        def __init__(self) -> None:
            self.calls: list[str] = []

        def start(self) -> dict[str, int]:
            self.calls.append("start")
            return {}

        def stop(self) -> None:
            self.calls.append("stop")

        def cell_config(self) -> CellConfig:
            self.calls.append("config")
            return unreachable_cell()

    local = Local()
    with pytest.raises(DeviceError), open_cell(local):
        pass
    assert local.calls == ["start", "config", "stop"]
