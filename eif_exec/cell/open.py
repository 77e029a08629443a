"""``open_cell``: a cell config (or a cell running in this process) to a connected cell.

The command line (``eif-exec run``), the service and the experiments all bring a cell up
this way: a ``LocalCell`` (the simulated cell: anything that starts, stops and says which
cell config drives it) is started first, then the devices are built from the config and
connected; leaving the context disconnects them and stops the local cell, in that order,
whatever happened.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

from drivers.errors import DeviceError
from eif_exec.cell.config import CellConfig, load_cell_config
from eif_exec.cell.devices import build_cell
from eif_exec.executor.cell import Cell

log = logging.getLogger(__name__)


@runtime_checkable
class LocalCell(Protocol):
    """A cell whose peers run in this process (``sim.cell.SimCell``)."""

    def start(self) -> dict[str, int]:
        """Start the peers; the ports they bound."""
        ...

    def stop(self) -> None:
        """Stop every peer (idempotent)."""
        ...

    def cell_config(self) -> CellConfig:
        """The config that drives the started cell through the real drivers."""
        ...


@dataclass
class OpenCell:
    """A cell brought up by ``open_cell``: the executor's ``cell``, the ``config`` it was
    built from, the ``local`` cell behind it (None for a cell elsewhere) and, when
    connecting was allowed to fail, why it did (``fault``)."""

    cell: Cell
    config: CellConfig
    local: LocalCell | None = None
    fault: str | None = None


@contextlib.contextmanager
def open_cell(
    source: CellConfig | LocalCell | str | Path, *, require_connected: bool = True
) -> Iterator[OpenCell]:
    """The cell ``source`` describes (a config, a config file or a local cell), connected.

    With ``require_connected`` a device that cannot connect raises its ``DeviceError``
    (after undoing what was started); without, the cell is returned with that error in
    ``fault`` (a service still serves a cell whose arm is off, and says so).
    Config errors are ``ConfigError`` with positions.
    """
    with contextlib.ExitStack() as undo:
        local: LocalCell | None = None
        if isinstance(source, CellConfig):
            config = source
        elif isinstance(source, str | Path):
            config = load_cell_config(source)
        else:
            local = source
            local.start()
            undo.callback(local.stop)
            config = local.cell_config()
        cell = build_cell(config)
        if local is not None:
            cell.time_scale = getattr(local, "time_scale", 1.0)
        fault = None
        try:
            cell.connect()
        except DeviceError as exc:
            if require_connected:
                raise
            log.warning("cell %s: %s", config.name, exc)
            fault = str(exc)
        undo.callback(cell.disconnect)
        yield OpenCell(cell, config, local, fault)
