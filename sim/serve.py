"""``eif-exec sim serve``: the simulated cell in the foreground until SIGINT or SIGTERM.

The first line on stdout is one JSON object with the bound ports and the path of the cell
config written for them, e.g. ``{"dashboard": 29999, "secondary": 30002, "rtde": 30004,
"modbus": 5020, "camera_http": 8080, "pendant": 40123, "cell_config": "sim-cell.yaml"}``,
so a script can start it with ports 0 and read where everything is. The pendant's address
also goes next to the cell config (``sim-cell.yaml.pendant.json``), where ``eif-exec sim
pendant --cell sim-cell.yaml ACTION`` finds it (``sim.ur.pendant``).

With ``--presses`` every press the world saw follows as a line of its own, once it ended
(the load cell back to 0), and the one still going on when the cell stops:
``{"press": 3, "peak_n": 27.9, "x_mm": 301.2, "y_mm": 12.0, "z_mm": 21.5, "t": 1766...,
"ongoing": false}`` (``sim.world.PressPeak``: newtons, robot frame mm, Unix seconds). It is
the simulator's truth, read-only, for benchmarks that judge presses from outside
(``benchmarks/bench_faults.py``); the lines appear within ``PRESS_POLL_S``.
"""

from __future__ import annotations

import argparse
import json
import threading
from pathlib import Path
from typing import TextIO

from eif_exec.cell.config import dump_cell_config
from eif_exec.core.signals import StopSignals
from sim.cell import SimCell
from sim.config import SimConfig, load_sim_config
from sim.ur.pendant import write_address
from sim.world import PressPeak, World

PRESS_POLL_S = 0.1


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--config", help="simulated cell YAML config (default: built-in defaults)")
    sp.add_argument("--plan", help="stage this plan's stock and existing structure")
    sp.add_argument("--calibration-error", type=float, metavar="MM", help="injected error (mm)")
    sp.add_argument(
        "--calibration-z", type=float, metavar="MM", help="the plates this much higher (mm)"
    )
    sp.add_argument(
        "--calibration-yaw-deg",
        type=float,
        metavar="DEG",
        help="the plates turned this much about their origins (deg)",
    )
    sp.add_argument("--seed", type=int, help="seed of the physics and the error direction")
    sp.add_argument("--time-scale", type=float, help="simulated seconds per wall second")
    sp.add_argument("--host", help="address to bind (default 127.0.0.1)")
    sp.add_argument(
        "--cell-out",
        default="sim-cell.yaml",
        metavar="FILE",
        help="where to write the cell config that drives this cell (default: sim-cell.yaml)",
    )
    sp.add_argument(
        "--watchdog-s",
        type=float,
        metavar="S",
        help="the watchdog period the cell config asks for, in wall seconds (default 2: a "
        "simulator sharing a loaded machine; 0.1: the real cell's)",
    )
    sp.add_argument(
        "--presses",
        action="store_true",
        help="print a JSON line per press with its peak force (the simulator's truth)",
    )


def config_from_args(args: argparse.Namespace) -> SimConfig:
    config = load_sim_config(args.config) if args.config else SimConfig()
    update: dict[str, object] = {}
    for field, value in (
        ("plan", args.plan),
        ("calibration_error_mm", args.calibration_error),
        ("calibration_z_mm", args.calibration_z),
        ("calibration_yaw_deg", args.calibration_yaw_deg),
        ("seed", args.seed),
        ("time_scale", args.time_scale),
        ("host", args.host),
        ("watchdog_wall_s", getattr(args, "watchdog_s", None)),
    ):
        if value is not None:
            update[field] = value
    return SimConfig.model_validate({**config.model_dump(), **update}) if update else config


def serve(args: argparse.Namespace, out: TextIO, stop: threading.Event | None = None) -> int:
    """Run until SIGINT/SIGTERM (or ``stop`` is set, for tests)."""
    config = config_from_args(args)
    stop = stop or threading.Event()
    with StopSignals().install() as signals, SimCell(config) as cell:
        path = Path(args.cell_out)
        dump_cell_config(cell.cell_config(), path)
        write_address(path, config.host, cell.ports["pendant"])  # for 'eif-exec sim pendant'
        out.write(json.dumps({**cell.ports, "cell_config": str(path)}) + "\n")
        out.flush()
        if getattr(args, "presses", False):
            _print_presses(cell.world, out, stop, signals)
        else:
            signals.wait(stop)
    return 0


def _press_line(p: PressPeak, ongoing: bool) -> str:
    return json.dumps({
        "press": p.index, "peak_n": round(p.peak_n, 3), "x_mm": round(p.x_mm, 3),
        "y_mm": round(p.y_mm, 3), "z_mm": round(p.z_mm, 3), "t": p.t, "ongoing": ongoing,
    })  # fmt: skip


def _print_presses(
    world: World, out: TextIO, stop: threading.Event, signals: StopSignals | None = None
) -> None:
    """Until ``stop``: a line per finished press, every ``PRESS_POLL_S``; at the end the
    press going on, if any (a press held when the cell stops is the worst case)."""
    signals = signals or StopSignals()
    printed = 0
    while True:
        stopping = signals.wait(stop, PRESS_POLL_S)
        with world.lock:
            done, ongoing = list(world.presses[printed:]), world.pressing
        for p in done:
            out.write(_press_line(p, False) + "\n")
        printed += len(done)
        if stopping and ongoing is not None:
            out.write(_press_line(ongoing, True) + "\n")
        out.flush()
        if stopping:
            return
