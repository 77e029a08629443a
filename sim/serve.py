"""``eif-exec sim serve``: the simulated cell in the foreground until SIGINT or SIGTERM.

The first line on stdout is one JSON object with the bound ports and the path of the cell
config written for them, e.g. ``{"dashboard": 29999, "secondary": 30002, "rtde": 30004,
"modbus": 5020, "camera_http": 8080, "cell_config": "sim-cell.yaml"}``, so a script can
start it with ports 0 and read where everything is.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
from pathlib import Path
from types import FrameType
from typing import TextIO

from eif_exec.cell.config import dump_cell_config
from sim.cell import SimCell
from sim.config import SimConfig, load_sim_config


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--config", help="simulated cell YAML config (default: built-in defaults)")
    sp.add_argument("--plan", help="stage this plan's stock and existing structure")
    sp.add_argument("--calibration-error", type=float, metavar="MM", help="injected error (mm)")
    sp.add_argument("--seed", type=int, help="seed of the physics and the error direction")
    sp.add_argument("--time-scale", type=float, help="simulated seconds per wall second")
    sp.add_argument("--host", help="address to bind (default 127.0.0.1)")
    sp.add_argument(
        "--cell-out",
        default="sim-cell.yaml",
        metavar="FILE",
        help="where to write the cell config that drives this cell (default: sim-cell.yaml)",
    )


def config_from_args(args: argparse.Namespace) -> SimConfig:
    config = load_sim_config(args.config) if args.config else SimConfig()
    update: dict[str, object] = {}
    for field, value in (
        ("plan", args.plan),
        ("calibration_error_mm", args.calibration_error),
        ("seed", args.seed),
        ("time_scale", args.time_scale),
        ("host", args.host),
    ):
        if value is not None:
            update[field] = value
    return SimConfig.model_validate({**config.model_dump(), **update}) if update else config


def serve(args: argparse.Namespace, out: TextIO, stop: threading.Event | None = None) -> int:
    """Run until SIGINT/SIGTERM (or ``stop`` is set, for tests)."""
    config = config_from_args(args)
    stop = stop or threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = (
        {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        if threading.current_thread() is threading.main_thread()
        else {}
    )
    try:
        with SimCell(config) as cell:
            path = Path(args.cell_out)
            dump_cell_config(cell.cell_config(), path)
            out.write(json.dumps({**cell.ports, "cell_config": str(path)}) + "\n")
            out.flush()
            stop.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
